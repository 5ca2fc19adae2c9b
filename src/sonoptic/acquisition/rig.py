"""The rig at run time: sources, devices, synchronizer and recorder behind one object.

How a consumer (the GUI, the CLI, a script) uses it::

    from sonoptic.acquisition import Rig

    rig = Rig.open("rig.yaml")      # or Rig.open() for the simulated rig
    rig.start()                     # capture threads, synchronizer, device poller

    rig.cameras, rig.sonars         # stream names, e.g. ["camera1", "camera2"], ["sonar"]
    s = rig.latest("camera1")       # freshest Sample (s.image: RGB uint8; s.timestamp_ns)
    p = rig.latest("sonar")         # p.frame: SonarFrame
    q = rig.sources["camera1"].subscribe(maxsize=4)   # every sample, bounded queue
    rig.synchronizer.latest()       # newest SyncedSet (camera + sonar of one instant)
    rig.health()                    # {name: SourceHealth} (fps, age of last frame, errors)

    rig.device_states()             # {name: DeviceState}, read back at device_poll_hz
    rig.set_light("light1", level=0.5)        # or on=True / on=False; "all" for every light
    rig.set_tilt("tilt_camera1", 10.0)        # degrees, within the soft limits
    rig.centre_tilt("tilt_camera1"); rig.nudge_tilt("tilt_sonar", -5)

    rec = rig.start_recording("dive_001")     # returns the Recorder; rig.recording -> True
    rec.status()                              # RecorderStatus (messages, MB/s, dropped, error)
    rig.stop_recording()                      # -> final RecorderStatus

    rig.status()                    # everything above as one JSON-friendly dict
    rig.close()

Every method is thread-safe. Device commands raise
:class:`~sonoptic.acquisition.errors.DeviceError` (naming the port) and never hang;
recording failures (disk full) appear in ``rig.recorder.error`` / ``rig.status()``.
A recording plays back through :class:`sonoptic.acquisition.replay.BagReplay`, which
offers the same ``sources`` / ``latest`` / ``health`` / ``synchronizer`` interface.
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from sonoptic.acquisition.camera import CameraSource
from sonoptic.acquisition.config import (
    CameraOptions,
    PatternCameraOptions,
    PatternSonarOptions,
    RigConfig,
    SimCameraOptions,
    SonarFileOptions,
    load_rig_config,
)
from sonoptic.acquisition.devices import (
    Device,
    DeviceState,
    Light,
    MaestroDriver,
    ServoDriver,
    SimulatedServoDriver,
    TiltServo,
)
from sonoptic.acquisition.errors import DeviceError, RigConfigError
from sonoptic.acquisition.recorder import Recorder, RecorderStatus
from sonoptic.acquisition.simulated import SimCameraSource, SimSonarSource, SimulatorHub
from sonoptic.acquisition.sonar import FileSonarSource
from sonoptic.acquisition.source import SOURCE_TYPES, Source, SourceSet
from sonoptic.acquisition.sync import Synchronizer
from sonoptic.acquisition.synthetic import PatternCameraSource, PatternSonarSource

__all__ = ["Rig"]


class Rig(SourceSet):
    """Sources, devices, synchronizer and recorder of one rig (see the module notes).

    Parameters
    ----------
    config : RigConfig, optional
        A validated rig (:func:`~sonoptic.acquisition.config.load_rig_config`); default
        the simulated rig.
    initialize_devices : bool
        Command every device to its configured start state (lights ``switched_on`` /
        ``level``, tilts ``initial_deg``; default). False only reads the hardware's present
        outputs (what ``sonoptic devices`` does, so listing changes nothing).

    Raises
    ------
    RigConfigError
        For a source that cannot be built from its options.
    DeviceError
        If a servo controller cannot be opened or a device does not confirm its initial
        setting (the message names the port).
    """

    def __init__(self, config: RigConfig | None = None, *,
                 initialize_devices: bool = True) -> None:
        self.config = config if config is not None else load_rig_config(None)
        self.initialize_devices = bool(initialize_devices)
        cfg = self.config
        self.hub: SimulatorHub | None = None
        if cfg.simulated:
            from sonoptic.sim.live import LiveSimulator

            sim = LiveSimulator(camera_size=cfg.simulator.camera_size, fps=cfg.simulator.fps,
                                seed=cfg.simulator.seed)
            self.hub = SimulatorHub(sim, fps=cfg.simulator.fps)
        self.sources: dict[str, Source] = {}
        for i, sc in enumerate(cfg.sources):
            self.sources[sc.name] = self._build_source(i, sc)
        self.drivers: dict[str, ServoDriver] = {}
        self.devices: dict[str, Device] = {}
        try:
            self._open_devices()
        except BaseException:
            self._close_devices()
            raise
        streams = list(self.sources)
        ref = cfg.sync.reference or (self.sonars[0] if self.sonars else streams[0])
        self.synchronizer = Synchronizer(streams, reference=ref,
                                         tolerance_s=cfg.sync.tolerance_s,
                                         policy=cfg.sync.policy,  # type: ignore[arg-type]
                                         max_wait_s=cfg.sync.max_wait_s)
        self.synchronizer.attach(self.sources)
        self.recorder: Recorder | None = None
        self._states: dict[str, DeviceState] = {}
        self._state_lock = threading.Lock()
        # one read-back-and-apply at a time: the poll thread's read must not be applied
        # after a newer control (it would drive the simulator back to the old state)
        self._apply_lock = threading.RLock()
        self._poll_stop = threading.Event()
        self._poller: threading.Thread | None = None
        self._started = False
        self._rec_lock = threading.Lock()
        self._listeners: list[Callable[[str, Any], None]] = []
        self.refresh_devices()

    # ------------------------------------------------------------- construction
    @classmethod
    def open(cls, path: str | os.PathLike[str] | None = None, *,
             initialize_devices: bool = True) -> Rig:
        """Load ``path`` (a rig YAML; ``None``: the simulated rig) and build the rig."""
        return cls(load_rig_config(path), initialize_devices=initialize_devices)

    def _build_source(self, i: int, sc: Any) -> Source:
        key = f"sources[{i}]"
        opts = sc.options
        try:
            if sc.type == "camera":
                assert isinstance(opts, CameraOptions)
                return CameraSource(sc.name, opts.url, width=opts.width, height=opts.height,
                                    fps=opts.fps, loop=opts.loop, realtime=opts.realtime,
                                    open_timeout_s=opts.open_timeout_s,
                                    read_timeout_s=opts.read_timeout_s,
                                    queue_size=opts.queue_size)
            if sc.type == "simulated_camera":
                assert isinstance(opts, SimCameraOptions) and self.hub is not None
                return SimCameraSource(sc.name, self.hub, camera=opts.camera,
                                       queue_size=opts.queue_size)
            if sc.type == "simulated_sonar":
                assert self.hub is not None
                return SimSonarSource(sc.name, self.hub, queue_size=opts.queue_size)
            if sc.type == "sonar_file":
                assert isinstance(opts, SonarFileOptions)
                return FileSonarSource(sc.name, opts.path, speed=opts.speed, loop=opts.loop,
                                       fps=opts.fps, queue_size=opts.queue_size,
                                       options={"topic": opts.topic} if opts.topic else None)
            if sc.type == "test_pattern_camera":
                assert isinstance(opts, PatternCameraOptions)
                return PatternCameraSource(sc.name, width=opts.width, height=opts.height,
                                           fps=opts.fps, queue_size=opts.queue_size)
            if sc.type == "test_pattern_sonar":
                assert isinstance(opts, PatternSonarOptions)
                return PatternSonarSource(sc.name, n_beams=opts.n_beams, n_ranges=opts.n_ranges,
                                          rate_hz=opts.rate_hz, fov_deg=opts.fov_deg,
                                          range_max_m=opts.range_max_m,
                                          queue_size=opts.queue_size)
            return SOURCE_TYPES[sc.type](sc.name, opts, key)
        except RigConfigError:
            raise
        except (ValueError, OSError) as exc:
            raise RigConfigError(key, str(exc), source=self.config.source_file) from None

    def _open_devices(self) -> None:
        cfg = self.config
        for c in cfg.controllers:
            if c.type == "maestro":
                assert c.port is not None
                self.drivers[c.name] = MaestroDriver(c.port, baudrate=c.baudrate,
                                                     channels=c.channels, timeout_s=c.timeout_s)
            else:
                self.drivers[c.name] = SimulatedServoDriver(f"sim:{c.name}", channels=c.channels)
        for d in cfg.devices:
            drv = self.drivers[d.controller]
            dev: Device
            if d.type == "light":
                light = Light(d.name, drv, d.channel, off_us=d.off_us, full_us=d.full_us)
                if self.initialize_devices or isinstance(drv, SimulatedServoDriver):
                    light.set(on=d.switched_on, level=d.level)
                else:
                    light.level = d.level
                    light.adopt()
                dev = light
            else:
                tilt = TiltServo(d.name, drv, d.channel, center_us=d.center_us,
                                 us_per_deg=d.us_per_deg, limit_deg=d.limit_deg,
                                 rate_deg_s=d.rate_deg_s, sensor=d.sensor)
                if self.initialize_devices or isinstance(drv, SimulatedServoDriver):
                    tilt.set_deg(d.initial_deg)
                else:
                    tilt.adopt()
                dev = tilt
            self.devices[d.name] = dev

    def _close_devices(self) -> None:
        for drv in self.drivers.values():
            drv.close()

    # ------------------------------------------------------------- names
    @property
    def simulated(self) -> bool:
        return self.hub is not None

    @property
    def lights(self) -> list[str]:
        return [n for n, d in self.devices.items() if isinstance(d, Light)]

    @property
    def tilts(self) -> list[str]:
        return [n for n, d in self.devices.items() if isinstance(d, TiltServo)]

    # ------------------------------------------------------------- life cycle
    def start(self) -> Rig:
        """Start every source, the synchronizer and the device poller (idempotent)."""
        if self._started:
            return self
        self._started = True
        self.synchronizer.start()
        for s in self.sources.values():
            s.start()
        self._poll_stop.clear()
        self._poller = threading.Thread(target=self._poll, name="rig-devices", daemon=True)
        self._poller.start()
        return self

    def close(self) -> None:
        """Stop recording, the sources, the poller; close the devices (idempotent)."""
        self.stop_recording()
        self._poll_stop.set()
        if self._poller is not None:
            self._poller.join(2.0)
            self._poller = None
        for s in self.sources.values():
            s.stop()
        self.synchronizer.stop()
        if self.hub is not None:
            self.hub.close()
        self._close_devices()
        self._started = False

    def __enter__(self) -> Rig:
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def wait_ready(self, timeout: float = 10.0) -> bool:
        """Wait until every source has delivered a frame; False on timeout."""
        deadline = time.monotonic() + timeout
        for s in self.sources.values():
            if s.wait_latest(timeout=max(deadline - time.monotonic(), 0.0)) is None:
                return False
        return True

    # ------------------------------------------------------------- frames
    # ------------------------------------------------------------- devices
    def _device(self, name: str, kind: type) -> Any:
        dev = self.devices.get(name)
        if not isinstance(dev, kind):
            names = self.lights if kind is Light else self.tilts
            raise DeviceError(name, f"no {'light' if kind is Light else 'tilt servo'} of "
                              f"that name; known: {', '.join(names) or 'none'}")
        return dev

    def set_light(self, name: str, *, on: bool | None = None,
                  level: float | None = None) -> dict[str, DeviceState]:
        """Switch / dim light ``name`` (``"all"``: every light); returns the new states."""
        names = self.lights if name == "all" else [name]
        out = {}
        for n in names:
            out[n] = self._device(n, Light).set(on=on, level=level)
        self._update_states(out)
        return out

    def set_tilt(self, name: str, angle_deg: float, *, wait: bool = False) -> DeviceState:
        """Tilt servo ``name`` to ``angle_deg`` (within its soft limits)."""
        st = self._device(name, TiltServo).set_deg(angle_deg, wait=wait)
        self._update_states({name: st})
        return st

    def nudge_tilt(self, name: str, delta_deg: float) -> DeviceState:
        """Tilt by ``delta_deg`` from the current target (clamped to the soft limits)."""
        st = self._device(name, TiltServo).nudge(delta_deg)
        self._update_states({name: st})
        return st

    def centre_tilt(self, name: str, *, wait: bool = False) -> DeviceState:
        """Tilt servo ``name`` (``"all"``: every one) to 0°."""
        names = self.tilts if name == "all" else [name]
        st = None
        for n in names:
            st = self._device(n, TiltServo).centre(wait=wait)
            self._update_states({n: st})
        assert st is not None
        return st

    def refresh_devices(self) -> dict[str, DeviceState]:
        """Read every device back now (errors are kept in the state's ``error``)."""
        states = {}
        with self._apply_lock:
            for n, d in self.devices.items():
                try:
                    states[n] = d.state()
                except DeviceError as exc:
                    old = self._states.get(n)
                    states[n] = DeviceState(n, d.kind, old.value if old else float("nan"),
                                            old.target if old else float("nan"),
                                            old.on if old else False,
                                            old.pulse_us if old else float("nan"), str(exc))
            self._update_states(states)
        return states

    def device_states(self) -> dict[str, DeviceState]:
        """The latest read-back states (refreshed at ``device_poll_hz``)."""
        with self._state_lock:
            return dict(self._states)

    def _update_states(self, states: Mapping[str, DeviceState]) -> None:
        with self._apply_lock:
            with self._state_lock:
                self._states.update(states)
                allst = dict(self._states)
            if self.hub is not None:
                self._drive_simulator(allst)

    def _drive_simulator(self, states: Mapping[str, DeviceState]) -> None:
        """The simulator follows the simulated devices' read-back outputs."""
        assert self.hub is not None
        lights = [s for s in states.values() if s.kind == "light" and s.value == s.value]
        if lights:
            level = sum(s.value for s in lights) / len(lights)
            self.hub.set_lights(on=level > 0, intensity=min(max(level, 0.0), 1.0))
        for n, s in states.items():
            dev = self.devices.get(n)
            if isinstance(dev, TiltServo) and dev.sensor and s.value == s.value:
                try:
                    self.hub.set_tilt(dev.sensor, max(min(s.value, 45.0), -45.0))
                except ValueError:
                    pass

    def _poll(self) -> None:
        period = 1.0 / self.config.device_poll_hz
        while not self._poll_stop.wait(period):
            states = self.refresh_devices()
            rec = self.recorder
            if rec is not None and rec.recording and states:
                rec.write_devices(states.values())

    # ------------------------------------------------------------- recording
    def start_recording(self, path: str | os.PathLike[str], **options: Any) -> Recorder:
        """Record every source and the device states to a new bag at ``path``.

        ``options`` override the rig file's ``recording`` section (see
        :class:`~sonoptic.acquisition.recorder.Recorder`).

        Raises
        ------
        RecorderError
            If already recording, or the bag cannot be created (the message says why).
        """
        from sonoptic.acquisition.errors import RecorderError

        with self._rec_lock:
            if self.recorder is not None and self.recorder.recording:
                raise RecorderError(f"already recording to {self.recorder.path}")
            rc = self.config.recording
            kw: dict[str, Any] = {
                "images": rc.images, "jpeg_quality": rc.jpeg_quality,
                "split_size_mb": rc.split_size_mb, "split_duration_s": rc.split_duration_s,
                "flush_interval_s": rc.flush_interval_s, "queue_size": rc.queue_size,
                "encode_threads": rc.encode_threads, "min_free_mb": rc.min_free_mb,
            }
            kw.update(options)
            calib = None
            if self.config.calibration:
                calib = Path(self.config.calibration).read_text(encoding="utf-8")
            rec = Recorder(path, description=self.description(), calibration=calib, **kw)
            rec.start()
            if self.devices:
                rec.write_devices(self.device_states().values())
            rec.attach(self.sources.values())
            self.recorder = rec
            return rec

    def stop_recording(self) -> RecorderStatus | None:
        """Finish the recording (``None`` when not recording)."""
        with self._rec_lock:
            rec = self.recorder
            if rec is None:
                return None
            if rec.recording and self.devices:
                rec.write_devices(self.device_states().values())
            return rec.stop()

    def mark(self, payload: Mapping[str, Any], *, timestamp_ns: int | None = None) -> int:
        """Write a marker (JSON ``payload``) into the running recording; returns its time.

        Raises
        ------
        RecorderError
            If no recording is running.
        """
        from sonoptic.acquisition.errors import RecorderError

        rec = self.recorder
        if rec is None:
            raise RecorderError("no recording is running; start one to save markers")
        return rec.write_marker(payload, timestamp_ns=timestamp_ns)

    @property
    def recording(self) -> bool:
        return self.recorder is not None and self.recorder.recording

    # ------------------------------------------------------------- description
    def description(self) -> dict[str, Any]:
        """The rig as stored in recordings (sources, devices, calibration file)."""
        return {
            "name": self.config.name,
            "source_file": self.config.source_file,
            "calibration_file": self.config.calibration,
            "sources": {n: {"kind": s.kind, "what": s.describe()} for n, s in
                        self.sources.items()},
            "devices": {n: {"kind": d.kind, "port": d.driver.port, "channel": d.channel,
                            **({"sensor": d.sensor, "limit_deg": d.limit_deg,
                                "rate_deg_s": d.rate_deg_s} if isinstance(d, TiltServo)
                               else {})} for n, d in self.devices.items()},
            "config": json.loads(json.dumps(self.config.raw, default=str)),
        }

    def status(self) -> dict[str, Any]:
        """Everything a dashboard shows, JSON-friendly."""
        return {
            "rig": self.config.name,
            "simulated": self.simulated,
            "sources": {n: h.as_dict() for n, h in self.health().items()},
            "devices": {n: s.as_dict() for n, s in self.device_states().items()},
            "sync": self.synchronizer.stats.as_dict(),
            "recording": None if self.recorder is None else self.recorder.status().as_dict(),
        }
