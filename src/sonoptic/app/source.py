"""The GUI's one link to the acquisition layer: a live rig (simulated by default) or a replay.

Everything the server needs from the sensors goes through :class:`RigSource`: the newest
synchronized :class:`FrameSet`, actuator commands (lights, servo tilt), device status,
the recorder (start/stop, markers) and replay (seek, speed, pause). The rest of
:mod:`sonoptic.app` never touches a device, a simulator or a bag directly.

The live source runs the tank simulator (:class:`~sonoptic.sim.live.LiveSimulator`) in a
capture thread that paces frames at the rig's rate; lights and tilt change the simulated
rig between frames, as the real devices would. A sensor can be unplugged
(:meth:`RigSource.set_connected`), which stops its frames and shows in the status, so
the GUI's handling of a vanished sensor is exercised on the simulated rig.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sonoptic.errors import SonopticError
from sonoptic.sim.live import LiveSimulator
from sonoptic.sim.scene import Rig, Scene, load_rig
from sonoptic.sonar.frame import SonarFrame

__all__ = ["TILT_LIMIT_DEG", "FrameSet", "RigSource", "SourceError", "rig_mapping"]

#: Servo range of every sensor bracket (degrees, 0 = horizontal, positive looks up).
TILT_LIMIT_DEG = 45.0

CAMERA_TOPICS = {"camera1": "/camera1/image/compressed", "camera2": "/camera2/image/compressed"}
SONAR_TOPIC = "/sonar/image"
MARKER_TOPIC = "/sonoptic/markers"


class SourceError(SonopticError, ValueError):
    """A bad request to the rig (unknown sensor, value out of range, no recording)."""


@dataclass
class FrameSet:
    """One synchronized set of sensor data.

    Attributes
    ----------
    seq : int
        Increasing number of the set in this source.
    timestamp_ns : int
        Sensor time stamp (ns since the epoch; the simulator's clock, or the bag's).
    capture_wall_ns : int
        ``time.time_ns()`` when the set was captured (latency reference).
    images : dict of str to ndarray
        RGB uint8 camera images by camera name (a missing camera is absent).
    sonar : SonarFrame or None
        The ping (None while the sonar is disconnected).
    sonar_mask : ndarray of bool or None
        Ground-truth phantom footprint on the polar grid (simulated rig only).
    rig : Rig or None
        Rig geometry at capture (lights and tilts included) when known.
    """

    seq: int
    timestamp_ns: int
    capture_wall_ns: int
    images: dict[str, NDArray[np.uint8]]
    sonar: SonarFrame | None
    sonar_mask: NDArray[np.bool_] | None = None
    rig: Rig | None = None


@dataclass
class _Recording:
    path: Path
    writer: Any
    started: float
    messages: int = 0
    markers: int = 0
    error: str | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)


def rig_mapping(path: str | Path) -> dict[str, Any]:
    """The rig YAML as a mapping without its ``gui`` section (read by the server)."""
    from sonoptic.sim.config import load_yaml

    data = load_yaml(Path(path)) or {}
    if not isinstance(data, dict):
        raise SourceError(f"{path}: a rig file must hold a mapping, got {type(data).__name__}")
    return {k: v for k, v in data.items() if k != "gui"}


def _dir_size(path: Path) -> int:
    try:
        return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    except OSError:
        return 0


class RigSource:
    """A live simulated rig or a replayed recording, as one object for the server.

    Parameters
    ----------
    rig_path : path, optional
        Rig YAML (the simulator's rig format); default: the article's simulated rig.
    recording : path, optional
        A bag to replay instead of the live rig.
    camera_size : (int, int)
        Live camera resolution.
    fps : float
        Live frame rate.
    frames : list of FrameSet, optional
        Pre-captured frame sets to loop at ``fps`` (benchmarks: the GUI's own cost
        without the simulator's render time).
    """

    def __init__(self, *, rig_path: str | Path | None = None,
                 recording: str | Path | None = None,
                 camera_size: tuple[int, int] = (1280, 720), fps: float = 25.0,
                 frames: list[FrameSet] | None = None) -> None:
        if not (math.isfinite(fps) and 0 < fps <= 120):
            raise SourceError(f"fps must be in (0, 120], got {fps!r}")
        self.fps = float(fps)
        self.camera_size = camera_size
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._latest: FrameSet | None = None
        self._seq = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._recording: _Recording | None = None
        self._connected: dict[str, bool] = {}
        self._last_seen: dict[str, float] = {}
        self._loop = frames
        self._replay: Any = None
        self.mode = "live"
        self.error: str | None = None
        if recording is not None:
            from sonoptic.app.replay import Replay

            self._replay = Replay(Path(recording))
            self.mode = "replay"
            self._sim = None
            self.sensors = list(self._replay.cameras) + (["sonar"] if self._replay.has_sonar
                                                          else [])
        else:
            scene = Scene() if rig_path is None else Scene(rig=load_rig(rig_mapping(rig_path)))
            self._sim = LiveSimulator(scene, camera_size=camera_size, fps=fps)
            self.sensors = [c.name for c in scene.rig.cameras] + ["sonar"]
        for s in self.sensors:
            self._connected[s] = True
            self._last_seen[s] = 0.0
        self.on_frame: list[Callable[[FrameSet], None]] = []

    # ----------------------------------------------------------------- lifecycle
    def start(self) -> None:
        """Start the capture (or replay) thread."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="sonoptic-capture",
                                            daemon=True)
            self._thread.start()

    def close(self) -> None:
        """Stop capturing and finish a running recording."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None
        if self._recording is not None:
            self.stop_recording()
        if self._sim is not None:
            self._sim.close()
        if self._replay is not None:
            self._replay.close()

    def _publish(self, fs: FrameSet) -> None:
        now = time.monotonic()
        for name in fs.images:
            self._last_seen[name] = now
        if fs.sonar is not None:
            self._last_seen["sonar"] = now
        with self._cond:
            self._latest = fs
            self._cond.notify_all()
        rec = self._recording
        if rec is not None:
            self._record(rec, fs)
        for cb in list(self.on_frame):
            cb(fs)

    def _next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def _run(self) -> None:
        period = 1.0 / self.fps
        next_t = time.perf_counter()
        k = 0
        while not self._stop.is_set():
            try:
                if self._replay is not None:
                    fs = self._replay.step(self._next_seq())
                    if fs is not None:
                        self._publish(fs)
                    period = self._replay.period_s()
                elif self._loop:
                    src = self._loop[k % len(self._loop)]
                    k += 1
                    self._publish(FrameSet(self._next_seq(), src.timestamp_ns, time.time_ns(),
                                           dict(src.images), src.sonar, src.sonar_mask,
                                           src.rig))
                else:
                    assert self._sim is not None
                    t_wall = time.time_ns()
                    lf = self._sim.next_frame()
                    images = {n: im for n, im in lf.images.items() if self._connected.get(n)}
                    son = lf.sonar if self._connected.get("sonar") else None
                    self._publish(FrameSet(self._next_seq(), lf.timestamp_ns, t_wall, images,
                                           son, lf.sonar_mask if son is not None else None,
                                           lf.rig))
                self.error = None
            except Exception as exc:  # a failing sensor must not end the capture
                self.error = f"{type(exc).__name__}: {exc}"
                time.sleep(0.2)
            next_t += period
            delay = next_t - time.perf_counter()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_t = time.perf_counter()  # late: do not try to catch up

    # ----------------------------------------------------------------- frames
    def latest(self) -> FrameSet | None:
        """The newest frame set (None before the first)."""
        with self._lock:
            return self._latest

    def wait_next(self, after_seq: int, timeout: float = 1.0) -> FrameSet | None:
        """Block until a frame set newer than ``after_seq`` exists (None on timeout)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._latest is None or self._latest.seq <= after_seq:
                left = deadline - time.monotonic()
                if left <= 0 or self._stop.is_set():
                    return None
                self._cond.wait(left)
            return self._latest

    # ----------------------------------------------------------------- actuators
    def _need_live(self, what: str) -> LiveSimulator:
        if self._sim is None:
            raise SourceError(f"{what}: not available while replaying a recording")
        return self._sim

    def set_lights(self, *, on: bool | None = None, intensity: float | None = None) -> None:
        """Switch and/or dim every light (intensity 0..1)."""
        sim = self._need_live("lights")
        if intensity is not None and not (math.isfinite(intensity) and 0 <= intensity <= 1):
            raise SourceError(f"light intensity must be within 0..1, got {intensity!r}")
        sim.set_lights(on=on, intensity=intensity)

    def set_tilt(self, sensor: str, tilt_deg: float) -> None:
        """Servo tilt of one sensor (or ``"all"``) in degrees, 0 = horizontal."""
        sim = self._need_live("tilt")
        if sensor not in self.sensors and sensor != "all":
            raise SourceError(f"no sensor named {sensor!r}; have {self.sensors + ['all']}")
        if not (math.isfinite(tilt_deg) and -TILT_LIMIT_DEG <= tilt_deg <= TILT_LIMIT_DEG):
            raise SourceError(f"tilt must be within -45..45 deg, got {tilt_deg!r}")
        sim.set_tilt(sensor, float(tilt_deg))

    def set_connected(self, sensor: str, connected: bool) -> None:
        """Plug or unplug a simulated sensor (its frames stop; status shows it)."""
        if sensor not in self._connected:
            raise SourceError(f"no sensor named {sensor!r}; have {self.sensors}")
        self._connected[sensor] = bool(connected)

    # ----------------------------------------------------------------- status
    def status(self) -> dict[str, Any]:
        """Devices and recording as a JSON-ready dict."""
        now = time.monotonic()
        sensors = {}
        for s in self.sensors:
            age = now - self._last_seen[s] if self._last_seen[s] else None
            ok = age is not None and age < max(1.0, 5.0 / self.fps)
            if self.mode == "replay" and self._replay is not None and self._replay.paused:
                ok = True
            sensors[s] = {"connected": bool(ok),
                          "last_frame_age_s": None if age is None else round(age, 3)}
        out: dict[str, Any] = {"mode": self.mode, "sensors": sensors, "error": self.error}
        rig = self._sim.rig if self._sim is not None else None
        if rig is not None:
            out["lights"] = [{"name": li.name, "on": li.on, "intensity": li.intensity}
                             for li in rig.lights]
            out["tilt_deg"] = {c.name: c.mount.tilt_deg for c in rig.cameras}
            out["tilt_deg"][rig.sonar.name] = rig.sonar.mount.tilt_deg
        else:
            out["lights"] = []
            out["tilt_deg"] = {}
        rec = self._recording
        out["recording"] = None if rec is None else {
            "file": rec.path.name, "elapsed_s": round(time.monotonic() - rec.started, 1),
            "size_bytes": _dir_size(rec.path), "messages": rec.messages,
            "markers": rec.markers, "error": rec.error}
        if self._replay is not None:
            out["replay"] = self._replay.status()
        return out

    # ----------------------------------------------------------------- recording
    @property
    def recording(self) -> bool:
        return self._recording is not None

    def start_recording(self, path: Path) -> Path:
        """Record every following frame set into a new bag directory ``path``."""
        from sonoptic.io.rosbag import BagWriter

        if self._recording is not None:
            raise SourceError(f"already recording to {self._recording.path.name!r}")
        writer = BagWriter(path, storage="mcap")
        self._recording = _Recording(path, writer, time.monotonic())
        return path

    def _record(self, rec: _Recording, fs: FrameSet) -> None:
        with rec.lock:
            if rec.writer is None:
                return
            try:
                for name, img in fs.images.items():
                    topic = CAMERA_TOPICS.get(name, f"/{name}/image/compressed")
                    rec.writer.add_compressed_image(topic, img, timestamp_ns=fs.timestamp_ns,
                                                    frame_id=name)
                    rec.messages += 1
                if fs.sonar is not None:
                    rec.writer.add_sonar(SONAR_TOPIC, fs.sonar)
                    rec.messages += 1
            except Exception as exc:
                rec.error = f"{type(exc).__name__}: {exc}"

    def add_marker(self, payload: dict[str, Any]) -> None:
        """Save a marker (point of interest, JSON payload) into the running recording."""
        import json

        rec = self._recording
        if rec is None:
            raise SourceError("no recording is running; start one to save markers")
        latest = self.latest()
        stamp = latest.timestamp_ns if latest is not None else time.time_ns()
        with rec.lock:
            writer = rec.writer
            store = writer._store
            msg = store.types["std_msgs/msg/String"](data=json.dumps(payload, sort_keys=True))
            writer._write(MARKER_TOPIC, "std_msgs/msg/String", msg, stamp)
            rec.markers += 1

    def stop_recording(self) -> dict[str, Any]:
        """Finish the bag; returns its name, size and message counts."""
        rec = self._recording
        if rec is None:
            raise SourceError("no recording is running")
        self._recording = None
        with rec.lock:
            rec.writer.close()
            counts = dict(rec.writer.message_counts)
            rec.writer = None
        return {"file": rec.path.name, "size_bytes": _dir_size(rec.path),
                "duration_s": round(time.monotonic() - rec.started, 2),
                "message_counts": counts}

    # ----------------------------------------------------------------- replay
    def replay_command(self, *, action: str, position_s: float | None = None,
                       speed: float | None = None) -> dict[str, Any]:
        """Play / pause / seek / set the speed of the replay."""
        if self._replay is None:
            raise SourceError("replay: the server was not started with --recording")
        return dict(self._replay.command(action=action, position_s=position_s, speed=speed))
