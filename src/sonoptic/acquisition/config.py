"""The rig YAML file: sources, servo controllers, devices, calibration, sync, recording.

Loaded strictly, like the simulator's files (:mod:`sonoptic.sim.config`): unknown keys
(with a "did you mean" hint), values of the wrong type, unknown source / controller /
device types, bad camera URLs, missing serial ports, tilts beyond the soft limits and
references to undefined controllers raise :class:`~sonoptic.acquisition.errors.RigConfigError`
naming the file and the key path (``sources[1].url``). The schema is documented in
``docs/acquisition.md``; :data:`DEFAULT_RIG` is the simulated rig used when no file is
given.
"""

from __future__ import annotations

import copy
import dataclasses
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sonoptic.acquisition.camera import parse_camera_url
from sonoptic.acquisition.errors import RigConfigError
from sonoptic.acquisition.source import SOURCE_TYPES
from sonoptic.acquisition.sync import POLICIES
from sonoptic.sim.config import SceneConfigError, from_mapping, load_yaml

__all__ = [
    "BUILTIN_SOURCE_TYPES",
    "DEFAULT_RIG",
    "ENTRY_POINT_GROUP",
    "CameraOptions",
    "ControllerConfig",
    "PatternCameraOptions",
    "PatternSonarOptions",
    "DeviceConfig",
    "RecordingConfig",
    "RigConfig",
    "SimCameraOptions",
    "SimSonarOptions",
    "SimulatorConfig",
    "SonarFileOptions",
    "SourceConfig",
    "SyncConfig",
    "load_rig_config",
    "rig_config_from_mapping",
]


def _bad(key: str, message: str) -> SceneConfigError:
    return SceneConfigError(key, message)


@dataclass(frozen=True)
class CameraOptions:
    """``type: camera`` (OpenCV ``VideoCapture``)."""

    url: str
    width: int | None = None
    height: int | None = None
    fps: float | None = None
    loop: bool = False
    realtime: bool = True
    open_timeout_s: float = 5.0
    read_timeout_s: float = 5.0
    queue_size: int = 8

    def __post_init__(self) -> None:
        try:
            parse_camera_url(self.url)
        except ValueError as exc:
            raise _bad("url", str(exc)) from None
        for k in ("width", "height"):
            v = getattr(self, k)
            if v is not None and v <= 0:
                raise _bad(k, f"must be > 0, got {v!r}")
        if self.fps is not None and not self.fps > 0:
            raise _bad("fps", f"must be > 0, got {self.fps!r}")
        if self.queue_size < 1:
            raise _bad("queue_size", f"must be >= 1, got {self.queue_size!r}")


@dataclass(frozen=True)
class SimCameraOptions:
    """``type: simulated_camera`` (a camera of the simulator; default: the source name)."""

    camera: str | None = None
    queue_size: int = 8


@dataclass(frozen=True)
class SimSonarOptions:
    """``type: simulated_sonar``."""

    queue_size: int = 8


@dataclass(frozen=True)
class SonarFileOptions:
    """``type: sonar_file`` (ARIS, Oculus, ROS 2 bag or NPZ replayed as a live sonar)."""

    path: str
    speed: float = 1.0
    loop: bool = True
    fps: float = 10.0
    topic: str | None = None
    queue_size: int = 8

    def __post_init__(self) -> None:
        if not Path(self.path).exists():
            raise _bad("path", f"sonar recording {self.path!r} does not exist")
        if not self.speed > 0:
            raise _bad("speed", f"must be > 0, got {self.speed!r}")
        if not self.fps > 0:
            raise _bad("fps", f"must be > 0, got {self.fps!r}")


@dataclass(frozen=True)
class PatternCameraOptions:
    """``type: test_pattern_camera`` (a moving colour test card; no hardware)."""

    width: int = 640
    height: int = 480
    fps: float = 30.0
    queue_size: int = 8

    def __post_init__(self) -> None:
        if not (16 <= self.width <= 8192 and 16 <= self.height <= 8192):
            raise _bad("width", f"width and height must be in 16..8192, got {self.width!r} x "
                                f"{self.height!r}")
        if not 0 < self.fps <= 240:
            raise _bad("fps", f"must be in (0, 240], got {self.fps!r}")


@dataclass(frozen=True)
class PatternSonarOptions:
    """``type: test_pattern_sonar`` (pings of a fixed fan with a moving target)."""

    n_beams: int = 256
    n_ranges: int = 512
    rate_hz: float = 25.0
    fov_deg: float = 130.0
    range_max_m: float = 20.0
    queue_size: int = 8

    def __post_init__(self) -> None:
        if not (2 <= self.n_beams <= 4096 and 16 <= self.n_ranges <= 16384):
            raise _bad("n_beams", f"need 2 <= n_beams <= 4096 and 16 <= n_ranges <= 16384, "
                                  f"got {self.n_beams!r}, {self.n_ranges!r}")
        if not 0 < self.rate_hz <= 100:
            raise _bad("rate_hz", f"must be in (0, 100], got {self.rate_hz!r}")
        if not 0 < self.fov_deg < 360:
            raise _bad("fov_deg", f"must be in (0, 360), got {self.fov_deg!r}")
        if not self.range_max_m > 0.5:
            raise _bad("range_max_m", f"must be > 0.5, got {self.range_max_m!r}")


#: Built-in ``sources[i].type`` values and their option classes.
BUILTIN_SOURCE_TYPES: dict[str, type] = {
    "camera": CameraOptions,
    "simulated_camera": SimCameraOptions,
    "simulated_sonar": SimSonarOptions,
    "sonar_file": SonarFileOptions,
    "test_pattern_camera": PatternCameraOptions,
    "test_pattern_sonar": PatternSonarOptions,
}


@dataclass(frozen=True)
class SourceConfig:
    """One entry of ``sources``: ``name``, ``type`` and the type's options."""

    name: str
    type: str
    options: Any = None

    @property
    def kind(self) -> str:
        if self.type in ("camera", "simulated_camera", "test_pattern_camera"):
            return "camera"
        if self.type in ("simulated_sonar", "sonar_file", "test_pattern_sonar"):
            return "sonar"
        return str(getattr(self.options, "get", lambda k, d=None: d)("kind", "sonar"))


@dataclass(frozen=True)
class ControllerConfig:
    """One entry of ``controllers``: a servo controller."""

    name: str
    type: str = "maestro"
    port: str | None = None
    baudrate: int = 9600
    channels: int = 24
    timeout_s: float = 0.5

    def __post_init__(self) -> None:
        if self.type not in ("maestro", "simulated"):
            raise _bad("type", f"unknown controller type {self.type!r}; expected 'maestro' "
                               "(Pololu Maestro, serial) or 'simulated'")
        if self.type == "maestro":
            if not self.port:
                raise _bad("port", "required for a maestro controller (e.g. /dev/ttyACM0)")
            if self.port.startswith("/") and not os.path.exists(self.port):
                raise _bad("port", f"serial port {self.port!r} does not exist (is the "
                                   "controller plugged in?)")
        if self.channels not in (6, 12, 18, 24):
            raise _bad("channels", f"expected 6, 12, 18 or 24 (Maestro models), got "
                                   f"{self.channels!r}")
        if not self.timeout_s > 0:
            raise _bad("timeout_s", f"must be > 0, got {self.timeout_s!r}")


@dataclass(frozen=True)
class DeviceConfig:
    """One entry of ``devices``: a light or a tilt servo on a controller channel."""

    name: str
    type: str
    controller: str
    channel: int
    # lights
    off_us: float = 1100.0
    full_us: float = 1900.0
    level: float = 1.0
    switched_on: bool = False
    # tilt
    center_us: float = 1500.0
    us_per_deg: float = 2000.0 / 270.0
    limit_deg: float = 45.0
    rate_deg_s: float | None = 60.0
    sensor: str | None = None
    initial_deg: float = 0.0

    def __post_init__(self) -> None:
        if self.type not in ("light", "tilt"):
            raise _bad("type", f"unknown device type {self.type!r}; expected 'light' or 'tilt'")
        if not 0 <= self.channel < 24:
            raise _bad("channel", f"must be in 0..23, got {self.channel!r}")
        if self.type == "light":
            if not 500 <= self.off_us < self.full_us <= 2500:
                raise _bad("full_us", f"need 500 <= off_us < full_us <= 2500, got off_us "
                                      f"{self.off_us!r}, full_us {self.full_us!r}")
            if not 0 <= self.level <= 1:
                raise _bad("level", f"must be in 0..1, got {self.level!r}")
        else:
            if not 0 < self.limit_deg <= 45:
                raise _bad("limit_deg", f"soft limit must be in (0, 45] deg (the bracket "
                                        f"tilts ±45°), got {self.limit_deg!r}")
            if abs(self.initial_deg) > self.limit_deg:
                raise _bad("initial_deg", f"tilt {self.initial_deg!r} deg beyond the soft "
                                          f"limits ±{self.limit_deg:g} deg")
            if not self.us_per_deg:
                raise _bad("us_per_deg", "must not be 0")
            for end in (-1, 1):
                pulse = self.center_us + end * self.limit_deg * self.us_per_deg
                if not 400 <= pulse <= 2600:
                    raise _bad("us_per_deg", f"±{self.limit_deg:g} deg gives {pulse:g} µs, "
                                             "outside 400..2600 µs")
            if self.rate_deg_s is not None and not self.rate_deg_s > 0:
                raise _bad("rate_deg_s", f"must be > 0 (or null), got {self.rate_deg_s!r}")


@dataclass(frozen=True)
class SimulatorConfig:
    """``simulator``: the live simulator behind ``simulated_*`` sources and devices."""

    camera_size: tuple[int, int] = (640, 360)
    fps: float = 10.0
    seed: int = 0

    def __post_init__(self) -> None:
        if min(self.camera_size) < 16:
            raise _bad("camera_size", f"must be at least 16 x 16, got {list(self.camera_size)}")
        if not 0 < self.fps <= 60:
            raise _bad("fps", f"must be in (0, 60], got {self.fps!r}")


@dataclass(frozen=True)
class SyncConfig:
    """``sync``: pairing of camera and sonar frames (see :mod:`~.sync`)."""

    reference: str | None = None
    tolerance_s: float = 0.05
    policy: str = "nearest"
    max_wait_s: float = 0.5

    def __post_init__(self) -> None:
        if self.policy not in POLICIES:
            raise _bad("policy", f"expected one of {list(POLICIES)}, got {self.policy!r}")
        if not self.tolerance_s >= 0:
            raise _bad("tolerance_s", f"must be >= 0, got {self.tolerance_s!r}")


@dataclass(frozen=True)
class RecordingConfig:
    """``recording``: defaults of :class:`~sonoptic.acquisition.recorder.Recorder`."""

    images: str = "jpeg"
    jpeg_quality: int = 90
    split_size_mb: float | None = None
    split_duration_s: float | None = None
    flush_interval_s: float = 0.5
    queue_size: int = 64
    encode_threads: int = 2
    min_free_mb: float = 100.0

    def __post_init__(self) -> None:
        if self.images not in ("jpeg", "raw", "both"):
            raise _bad("images", f"expected 'jpeg', 'raw' or 'both', got {self.images!r}")
        if not 0 <= self.jpeg_quality <= 100:
            raise _bad("jpeg_quality", f"must be in 0..100, got {self.jpeg_quality!r}")


@dataclass(frozen=True)
class RigConfig:
    """A parsed rig file (see :func:`load_rig_config`)."""

    name: str = "rig"
    calibration: str | None = None
    sources: tuple[SourceConfig, ...] = ()
    controllers: tuple[ControllerConfig, ...] = ()
    devices: tuple[DeviceConfig, ...] = ()
    simulator: SimulatorConfig = field(default_factory=SimulatorConfig)
    sync: SyncConfig = field(default_factory=SyncConfig)
    recording: RecordingConfig = field(default_factory=RecordingConfig)
    device_poll_hz: float = 5.0
    source_file: str | None = None
    raw: Mapping[str, Any] = field(default_factory=dict)

    @property
    def simulated(self) -> bool:
        """Whether the simulator is needed (simulated sources or controllers)."""
        return any(s.type.startswith("simulated") for s in self.sources) or any(
            c.type == "simulated" for c in self.controllers)

    def source(self, name: str) -> SourceConfig:
        for s in self.sources:
            if s.name == name:
                return s
        raise KeyError(name)


#: The simulated rig: the simulator's two cameras and sonar, two lights and three tilts.
DEFAULT_RIG: dict[str, Any] = {
    "name": "simulated",
    "sources": [
        {"name": "camera1", "type": "simulated_camera"},
        {"name": "camera2", "type": "simulated_camera"},
        {"name": "sonar", "type": "simulated_sonar"},
    ],
    "controllers": [{"name": "servos", "type": "simulated"}],
    "devices": [
        {"name": "light1", "type": "light", "controller": "servos", "channel": 0,
         "level": 0.8, "switched_on": True},
        {"name": "light2", "type": "light", "controller": "servos", "channel": 1,
         "level": 0.8, "switched_on": True},
        {"name": "tilt_camera1", "type": "tilt", "controller": "servos", "channel": 2,
         "sensor": "camera1"},
        {"name": "tilt_camera2", "type": "tilt", "controller": "servos", "channel": 3,
         "sensor": "camera2"},
        {"name": "tilt_sonar", "type": "tilt", "controller": "servos", "channel": 4,
         "sensor": "sonar"},
    ],
    "sync": {"reference": "sonar", "tolerance_s": 0.05, "policy": "nearest"},
}

_TOP_KEYS = ("name", "calibration", "sources", "controllers", "devices", "simulator", "sync",
             "recording", "device_poll_hz")


def _unknown(key: str, allowed: list[str]) -> str:
    import difflib

    close = difflib.get_close_matches(key, allowed, n=1, cutoff=0.6)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return f"unknown key {key!r}{hint}; allowed keys: {', '.join(sorted(allowed))}"


def _list(data: Mapping[str, Any], key: str) -> list[Any]:
    value = data.get(key, [])
    if value is None:
        return []
    if not isinstance(value, list):
        raise SceneConfigError(key, f"expected a list, got {type(value).__name__} {value!r}")
    return value


def _resolve(base: Path | None, p: str) -> str:
    if base is None or os.path.isabs(p) or "://" in p:
        return p
    return str(base / p)


def _parse_source(i: int, item: Any, base: Path | None) -> SourceConfig:
    key = f"sources[{i}]"
    if not isinstance(item, Mapping):
        raise SceneConfigError(key, f"expected a mapping with name and type, got {item!r}")
    for req in ("name", "type"):
        if req not in item:
            raise SceneConfigError(f"{key}.{req}", "required")
    name, type_ = item["name"], item["type"]
    if not isinstance(name, str) or not name or "/" in name or " " in name:
        raise SceneConfigError(f"{key}.name", f"expected a name without '/' or spaces, got "
                                              f"{name!r}")
    opts = {k: v for k, v in item.items() if k not in ("name", "type")}
    if type_ in BUILTIN_SOURCE_TYPES:
        cls = BUILTIN_SOURCE_TYPES[type_]
        if type_ == "camera":
            if "url" not in opts:
                raise SceneConfigError(f"{key}.url", "required (device index, rtsp:// or "
                                                     "http:// URL, or video file)")
            if isinstance(opts["url"], int) and not isinstance(opts["url"], bool):
                opts["url"] = str(opts["url"])
            elif isinstance(opts["url"], str) and "://" not in opts["url"] \
                    and not opts["url"].isdigit() and not opts["url"].startswith("/dev/"):
                opts["url"] = _resolve(base, opts["url"])
        if type_ == "sonar_file" and isinstance(opts.get("path"), str):
            opts["path"] = _resolve(base, opts["path"])
        if type_ == "sonar_file" and "path" not in opts:
            raise SceneConfigError(f"{key}.path", "required (an ARIS, Oculus, bag or NPZ file)")
        return SourceConfig(name, type_, from_mapping(cls, opts, path=key))
    if type_ not in SOURCE_TYPES and isinstance(type_, str):
        _load_plugin(type_, f"{key}.type")
    if type_ in SOURCE_TYPES:
        return SourceConfig(name, type_, dict(opts))
    known = sorted(set(BUILTIN_SOURCE_TYPES) | set(SOURCE_TYPES))
    raise SceneConfigError(f"{key}.type", f"unknown source type {type_!r}; known types: "
                                          f"{', '.join(known)} (vendor SDK sources are added "
                                          "with register_source_type)")


#: Entry-point group through which installed packages add source types.
ENTRY_POINT_GROUP = "sonoptic.sources"


def _load_plugin(type_name: str, key: str) -> None:
    """Register source type ``type_name`` from an installed package's entry point, if any.

    A package declares ``[project.entry-points."sonoptic.sources"] blueview =
    "mypkg.sonar:make_source"``; the object is the factory of
    :func:`~sonoptic.acquisition.source.register_source_type`.
    """
    from importlib.metadata import entry_points

    from sonoptic.acquisition.source import register_source_type

    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name == type_name:
            try:
                factory = ep.load()
            except Exception as exc:  # noqa: BLE001 - a broken plugin is a config error
                raise SceneConfigError(key, f"source type {type_name!r} comes from "
                                            f"{ep.value!r}, which failed to load: {exc}"
                                       ) from None
            if type_name not in SOURCE_TYPES:
                register_source_type(type_name, factory)
            return


def rig_config_from_mapping(data: Any, *, source: str | None = None,
                            base_dir: str | os.PathLike[str] | None = None) -> RigConfig:
    """Validate a rig mapping (the parsed YAML) into a :class:`RigConfig`.

    Relative paths (video files, sonar files, the calibration file) are taken relative
    to ``base_dir`` (the YAML file's directory).

    Raises
    ------
    RigConfigError
        Naming the key path (and ``source``) of the first problem.
    """
    base = Path(base_dir) if base_dir is not None else None
    try:
        return _from_mapping(data, base, source)
    except SceneConfigError as exc:
        raise RigConfigError(exc.key, exc.reason, source=source) from None


def _from_mapping(data: Any, base: Path | None, source: str | None) -> RigConfig:
    if not isinstance(data, Mapping):
        raise SceneConfigError("", f"a rig file must be a mapping, got {type(data).__name__}")
    for k in data:
        if k not in _TOP_KEYS:
            raise SceneConfigError(str(k), _unknown(str(k), list(_TOP_KEYS)))
    sources = tuple(_parse_source(i, s, base) for i, s in enumerate(_list(data, "sources")))
    names = [s.name for s in sources]
    for i, n in enumerate(names):
        if n in names[:i]:
            raise SceneConfigError(f"sources[{i}].name", f"duplicate source name {n!r}")
    if not sources:
        raise SceneConfigError("sources", "at least one source is required")
    controllers = []
    for i, c in enumerate(_list(data, "controllers")):
        if not isinstance(c, Mapping) or "name" not in c:
            raise SceneConfigError(f"controllers[{i}].name", "required")
        controllers.append(from_mapping(ControllerConfig, c, path=f"controllers[{i}]"))
    cnames = [c.name for c in controllers]
    devices: list[DeviceConfig] = []
    for i, d in enumerate(_list(data, "devices")):
        key = f"devices[{i}]"
        if not isinstance(d, Mapping):
            raise SceneConfigError(key, f"expected a mapping, got {d!r}")
        for req in ("name", "type", "controller", "channel"):
            if req not in d:
                raise SceneConfigError(f"{key}.{req}", "required")
        if True in d or False in d:
            raise SceneConfigError(key, "a key reads as a boolean: YAML takes a bare on / off "
                                        "/ yes / no as true / false; write switched_on: true")
        dev = from_mapping(DeviceConfig, d, path=key)
        if dev.controller not in cnames:
            raise SceneConfigError(f"{key}.controller", f"no controller named "
                                                        f"{dev.controller!r}; controllers: "
                                                        f"{', '.join(cnames) or 'none'}")
        ctl = controllers[cnames.index(dev.controller)]
        if dev.channel >= ctl.channels:
            raise SceneConfigError(f"{key}.channel", f"controller {ctl.name!r} has "
                                                     f"{ctl.channels} channels, got "
                                                     f"{dev.channel}")
        for j, other in enumerate(devices):
            if other.name == dev.name:
                raise SceneConfigError(f"{key}.name", f"duplicate device name {dev.name!r}")
            if (other.controller, other.channel) == (dev.controller, dev.channel):
                raise SceneConfigError(f"{key}.channel", f"channel {dev.channel} of "
                                                         f"{dev.controller!r} is used by "
                                                         f"devices[{j}] ({other.name})")
        devices.append(dev)
    sim = from_mapping(SimulatorConfig, data.get("simulator") or {}, path="simulator")
    sync = from_mapping(SyncConfig, data.get("sync") or {}, path="sync")
    if sync.reference is not None and sync.reference not in names:
        raise SceneConfigError("sync.reference", f"no source named {sync.reference!r}; "
                                                 f"sources: {', '.join(names)}")
    rec = from_mapping(RecordingConfig, data.get("recording") or {}, path="recording")
    calibration = data.get("calibration")
    if calibration is not None:
        if not isinstance(calibration, str):
            raise SceneConfigError("calibration", f"expected a file name, got {calibration!r}")
        calibration = _resolve(base, calibration)
        if not Path(calibration).is_file():
            raise SceneConfigError("calibration", f"calibration file {calibration!r} does "
                                                  "not exist")
    name = data.get("name", "rig")
    if not isinstance(name, str):
        raise SceneConfigError("name", f"expected a string, got {name!r}")
    hz = data.get("device_poll_hz", 5.0)
    if isinstance(hz, bool) or not isinstance(hz, int | float) or not 0 < hz <= 50:
        raise SceneConfigError("device_poll_hz", f"expected a number in (0, 50], got {hz!r}")
    return RigConfig(name=name, calibration=calibration, sources=sources,
                     controllers=tuple(controllers), devices=tuple(devices), simulator=sim,
                     sync=sync, recording=rec, device_poll_hz=float(hz), source_file=source,
                     raw=copy.deepcopy(dict(data)))


def load_rig_config(path: str | os.PathLike[str] | None = None) -> RigConfig:
    """Read and validate a rig YAML file; ``None`` gives the simulated rig (:data:`DEFAULT_RIG`).

    Raises
    ------
    RigConfigError
        For unreadable files, YAML syntax errors and every invalid key or value (the
        message names the file and the key path).
    """
    if path is None:
        return rig_config_from_mapping(copy.deepcopy(DEFAULT_RIG), source="<simulated rig>")
    p = Path(path)
    try:
        data = load_yaml(p)
    except SceneConfigError as exc:
        raise RigConfigError(exc.key, exc.reason, source=str(p)) from None
    return rig_config_from_mapping(data, source=str(p), base_dir=p.parent)


def replace(config: RigConfig, **changes: Any) -> RigConfig:
    """A copy of ``config`` with fields changed."""
    return dataclasses.replace(config, **changes)
