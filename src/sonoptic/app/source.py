"""The GUI's one link to the acquisition layer: a live rig (simulated by default) or a replay.

Everything the server needs from the sensors goes through :class:`RigSource`: the newest
synchronized :class:`FrameSet`, actuator commands (lights, servo tilt), device status,
the recorder (start/stop, markers) and replay (seek, speed, pause). The rest of
:mod:`sonoptic.app` never touches a device, a simulator or a bag directly.

Live frames come from :class:`sonoptic.acquisition.Rig` (``Rig.open(rig.yaml)``; without a
file the simulated rig, whose lights and tilt servos drive the tank simulator): the
synchronizer's newest set (camera and sonar of one instant), or, while the reference
stream is silent, the newest sample of every running source. Lights and tilt go to the
rig's devices; recording is the rig's crash-safe recorder. A source can be stopped and
restarted (:meth:`RigSource.set_connected`), which is how a vanished sensor is exercised.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sonoptic.errors import SonopticError
from sonoptic.sim.scene import Rig
from sonoptic.sonar.frame import SonarFrame

__all__ = ["TILT_LIMIT_DEG", "FrameSet", "RigSource", "SourceError", "rig_mapping"]

#: Servo range of every sensor bracket (degrees, 0 = horizontal, positive looks up).
TILT_LIMIT_DEG = 45.0

MARKER_TOPIC = "/sonoptic/markers"
_STALE_S = 0.5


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
        Simulated rig geometry at capture (lights and tilts included) when known.
    calibration : RigCalibration or None
        The rig's calibration file (a real rig), used by the fused views.
    """

    seq: int
    timestamp_ns: int
    capture_wall_ns: int
    images: dict[str, NDArray[np.uint8]]
    sonar: SonarFrame | None
    sonar_mask: NDArray[np.bool_] | None = None
    rig: Rig | None = None
    calibration: Any = None


def rig_mapping(path: str | Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """A rig YAML split into the rig (for acquisition) and its ``gui`` section (server)."""
    from sonoptic.sim.config import load_yaml

    data = load_yaml(Path(path)) or {}
    if not isinstance(data, dict):
        raise SourceError(f"{path}: a rig file must hold a mapping, got {type(data).__name__}")
    gui = data.get("gui") or {}
    if not isinstance(gui, dict):
        raise SourceError(f"{path}: 'gui' must be a mapping, got {gui!r}")
    return {k: v for k, v in data.items() if k != "gui"}, gui


def _recorded_simulated(description: dict[str, Any]) -> bool:
    """Whether a recording's rig description is the simulated rig."""
    config = description.get("config") if isinstance(description, dict) else None
    sources = config.get("sources", []) if isinstance(config, dict) else []
    return any(isinstance(sc, dict) and str(sc.get("type", "")).startswith("simulated")
               for sc in sources)


def _sim_devices(devices: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The default rig's devices with the servos starting at the simulator's mount tilts.

    The article's brackets look down 17 deg so that the phantom at 2.1 m depth lies in the
    sonar's 20 deg vertical aperture; starting there shows a working picture at once.
    """
    from sonoptic.sim.scene import Rig as SimRig

    rig = SimRig()
    tilts = {c.name: c.mount.tilt_deg for c in rig.cameras}
    tilts[rig.sonar.name] = rig.sonar.mount.tilt_deg
    out = []
    for d in devices:
        d = dict(d)
        if d.get("type") == "tilt" and d.get("sensor") in tilts:
            d["initial_deg"] = tilts[d["sensor"]]
        out.append(d)
    return out


class RigSource:
    """A live rig (simulated by default), a replayed recording or a frame loop.

    Parameters
    ----------
    rig_path : path, optional
        Rig YAML of :mod:`sonoptic.acquisition` (an extra ``gui`` section is read by the
        server); default: the simulated rig.
    recording : path, optional
        A bag to replay instead of the live rig.
    camera_size : (int, int)
        Camera resolution of the default simulated rig.
    fps : float
        Frame rate of the default simulated rig (and of a frame loop).
    frames : list of FrameSet, optional
        Pre-captured frame sets to loop at ``fps`` (benchmarks: the GUI's own cost
        without the simulator's render time; no devices).
    """

    def __init__(self, *, rig_path: str | Path | None = None,
                 recording: str | Path | None = None,
                 camera_size: tuple[int, int] = (1280, 720), fps: float = 25.0,
                 frames: list[FrameSet] | None = None) -> None:
        if not (math.isfinite(fps) and 0 < fps <= 60):
            raise SourceError(f"fps must be in (0, 60], got {fps!r}")
        self.fps = float(fps)
        self._lock = threading.Lock()
        self._latest: FrameSet | None = None
        self._seq = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._loop = frames
        self._replay: Any = None
        self.rig: Any = None
        self.calibration: Any = None
        self.error: str | None = None
        self._markers = 0
        self._rec_path: Path | None = None
        self._sim_replay = False
        if recording is not None:
            from sonoptic.acquisition.replay import BagReplay

            self._replay = BagReplay(Path(recording))
            self.mode = "replay"
            self.sensors = list(self._replay.sources)
            self._sim_replay = _recorded_simulated(self._replay.description)
            self._recorded_calibration(self._replay.calibration)
        elif frames is not None:
            if not frames:
                raise SourceError("frames: give at least one frame set to loop")
            self.mode = "loop"
            self.sensors = list(frames[0].images) + (["sonar"] if frames[0].sonar else [])
        else:
            from sonoptic.acquisition import DEFAULT_RIG
            from sonoptic.acquisition import Rig as AcqRig
            from sonoptic.acquisition.config import rig_config_from_mapping

            if rig_path is None:
                data: dict[str, Any] = {**DEFAULT_RIG, "simulator": {
                    "camera_size": [int(camera_size[0]), int(camera_size[1])], "fps": fps},
                    "devices": _sim_devices(DEFAULT_RIG["devices"])}
                cfg = rig_config_from_mapping(data, source="the simulated rig")
            else:
                data, _ = rig_mapping(rig_path)
                cfg = rig_config_from_mapping(data, source=str(rig_path),
                                              base_dir=Path(rig_path).parent)
            self.rig = AcqRig(cfg)
            if cfg.calibration:
                from sonoptic.calibration.io import load_rig_calibration

                self.calibration = load_rig_calibration(cfg.calibration)
            self.mode = "live"
            self.sensors = list(self.rig.sources)
        self._last_seen = dict.fromkeys(self.sensors, 0.0)

    # ----------------------------------------------------------------- lifecycle
    def start(self) -> None:
        """Start capturing (the rig's threads and the frame-set thread)."""
        if self._thread is None:
            if self.rig is not None:
                self.rig.start()
            if self._replay is not None:
                self._replay.start()
            self._thread = threading.Thread(target=self._run, name="sonoptic-frames",
                                            daemon=True)
            self._thread.start()

    def close(self) -> None:
        """Stop capturing; a running recording is finished first."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None
        if self.rig is not None:
            self.rig.close()
        if self._replay is not None:
            self._replay.close()

    def _publish(self, fs: FrameSet) -> None:
        now = time.monotonic()
        for name in fs.images:
            self._last_seen[name] = now
        if fs.sonar is not None and "sonar" in self._last_seen:
            self._last_seen["sonar"] = now
        with self._lock:
            self._latest = fs

    def _run(self) -> None:
        period = 1.0 / self.fps
        next_t = time.perf_counter()
        k = 0
        last_key: tuple[int, ...] = ()
        while not self._stop.is_set():
            try:
                if self._loop is not None:
                    src = self._loop[k % len(self._loop)]
                    k += 1
                    self._seq += 1
                    self._publish(FrameSet(self._seq, src.timestamp_ns, time.time_ns(),
                                           dict(src.images), src.sonar, src.sonar_mask,
                                           src.rig))
                else:
                    period = 0.01  # poll the newest samples of the rig or the replay
                    got = self._from_feed()
                    if got is not None:
                        key, samples = got
                        if key != last_key:
                            last_key = key
                            self._seq += 1
                            self._publish(self._frame_set(self._seq, samples))
                self.error = None
            except Exception as exc:  # a failing sensor must not end the capture
                self.error = f"{type(exc).__name__}: {exc}"
                self._stop.wait(0.2)
            next_t += period
            delay = next_t - time.perf_counter()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_t = time.perf_counter()

    def _from_feed(self) -> tuple[tuple[int, ...], dict[str, Any]] | None:
        """The newest synchronized samples, or the newest of each running source."""
        feed = self.rig if self.rig is not None else self._replay
        health = feed.health()
        running = {n for n, h in health.items() if h.state in ("running", "finished")}
        ss = feed.synchronizer.latest()
        if self.rig is None:  # replay: recorded times; the synchronizer's set is the step
            if ss is None:
                return None
            samples = {n: s for n, s in ss.samples.items() if n not in ss.stale}
        else:
            now = time.time_ns()
            if ss is not None and now - ss.timestamp_ns < _STALE_S * 1e9:
                samples = {n: s for n, s in ss.samples.items()
                           if n in running and n not in ss.stale}
            else:  # the reference stream is silent: show what the others still deliver
                samples = {n: s for n in running if (s := feed.latest(n)) is not None
                           and now - s.timestamp_ns < _STALE_S * 1e9}
        if not samples:
            return None
        return tuple(s.seq for _, s in sorted(samples.items())), samples

    def _recorded_calibration(self, text: str | None) -> None:
        """The calibration a recording carries (``/rig/calibration``), if it parses."""
        if not text:
            return
        import tempfile

        from sonoptic.calibration.io import load_rig_calibration

        with tempfile.TemporaryDirectory() as d:
            p = Path(d) / "calibration.yaml"
            p.write_text(text, encoding="utf-8")
            try:
                self.calibration = load_rig_calibration(p)
            except (ValueError, OSError) as exc:
                self.error = f"the recording's calibration is unusable: {exc}"

    def _replay_geometry(self) -> Rig | None:
        """The simulated rig as recorded (its tilts from ``/rig/devices``)."""
        if not self._sim_replay:
            return None
        from sonoptic.sim.scene import Rig as SimRig

        rig = SimRig()
        desc = self._replay.description.get("devices", {})
        for n, st in self._replay.device_states().items():
            sensor = desc.get(n, {}).get("sensor")
            if st.kind == "tilt" and sensor and st.value == st.value:
                try:
                    rig = rig.with_tilt(sensor, max(min(st.value, 45.0), -45.0))
                except ValueError:
                    pass
        return rig

    def _frame_set(self, seq: int, samples: dict[str, Any]) -> FrameSet:
        images = {n: s.data for n, s in samples.items() if s.kind == "camera"}
        sonars = [s for s in samples.values() if s.kind == "sonar"]
        son = sonars[0] if sonars else None
        ref = son if son is not None else next(iter(samples.values()))
        mask = None
        geo = None
        hub = None if self.rig is None else self.rig.hub
        if self._replay is not None:
            geo = self._replay_geometry()
        elif hub is not None:  # the simulated rig: ground truth and the rig's geometry
            geo = hub.simulator.rig
            if son is not None:
                live = hub.frame_by_stamp(son.timestamp_ns)
                if live is not None:
                    mask, geo = live.sonar_mask, live.rig
        wall = time.time_ns() if self._replay is not None else min(
            s.timestamp_ns for s in samples.values())
        return FrameSet(seq, ref.timestamp_ns, wall, images, None if son is None else son.data,
                        mask, geo, self.calibration)

    # ----------------------------------------------------------------- frames
    def latest(self) -> FrameSet | None:
        """The newest frame set (None before the first)."""
        with self._lock:
            return self._latest

    def wait_next(self, after_seq: int, timeout: float = 1.0) -> FrameSet | None:
        """Wait until a frame set newer than ``after_seq`` exists (None on timeout)."""
        deadline = time.monotonic() + timeout
        while not self._stop.is_set():
            fs = self.latest()
            if fs is not None and fs.seq > after_seq:
                return fs
            if time.monotonic() >= deadline:
                return None
            self._stop.wait(0.004)
        return None

    # ----------------------------------------------------------------- actuators
    def _need_rig(self, what: str) -> Any:
        if self.rig is None:
            raise SourceError(f"{what}: not available while replaying a recording")
        return self.rig

    def _tilt_device(self, sensor: str) -> list[str]:
        from sonoptic.acquisition.devices import TiltServo

        rig = self._need_rig("tilt")
        devs = {d.sensor or n: n for n, d in rig.devices.items() if isinstance(d, TiltServo)}
        if sensor == "all":
            return list(devs.values())
        if sensor in devs:
            return [devs[sensor]]
        if sensor in devs.values():
            return [sensor]
        raise SourceError(f"no tilt servo for sensor {sensor!r}; have {sorted(devs) + ['all']}")

    def set_lights(self, *, on: bool | None = None, intensity: float | None = None) -> None:
        """Switch and/or dim every light (intensity 0..1)."""
        from sonoptic.acquisition.errors import DeviceError

        rig = self._need_rig("lights")
        if intensity is not None and not (math.isfinite(intensity) and 0 <= intensity <= 1):
            raise SourceError(f"light intensity must be within 0..1, got {intensity!r}")
        if not rig.lights:
            raise SourceError("lights: this rig has no lights")
        try:
            rig.set_light("all", on=on, level=intensity)
        except DeviceError as exc:
            raise SourceError(str(exc)) from None

    def set_tilt(self, sensor: str, tilt_deg: float) -> None:
        """Servo tilt of one sensor (or ``"all"``) in degrees, 0 = horizontal."""
        from sonoptic.acquisition.errors import DeviceError

        if not (math.isfinite(tilt_deg) and -TILT_LIMIT_DEG <= tilt_deg <= TILT_LIMIT_DEG):
            raise SourceError(f"tilt must be within -45..45 deg, got {tilt_deg!r}")
        for dev in self._tilt_device(sensor):
            try:
                self.rig.set_tilt(dev, float(tilt_deg))
            except DeviceError as exc:
                raise SourceError(str(exc)) from None

    def set_connected(self, sensor: str, connected: bool) -> None:
        """Stop or restart a source (a sensor vanishing and coming back)."""
        rig = self._need_rig("connect")
        if sensor not in rig.sources:
            raise SourceError(f"no sensor named {sensor!r}; have {self.sensors}")
        if connected:
            rig.sources[sensor].start()
        else:
            rig.sources[sensor].stop()

    # ----------------------------------------------------------------- status
    def status(self) -> dict[str, Any]:
        """Devices and recording as a JSON-ready dict."""
        now = time.monotonic()
        sensors: dict[str, Any] = {}
        out: dict[str, Any] = {"mode": self.mode, "sensors": sensors, "error": self.error,
                               "lights": [], "tilt_deg": {}, "recording": None}
        feed = self.rig if self.rig is not None else self._replay
        if feed is not None:
            for n, h in feed.health().items():
                age = h.last_frame_age_s
                ok = h.state == "running" and age is not None and age < max(1.0, 5.0 / self.fps)
                sensors[n] = {"connected": bool(ok), "state": h.state, "fps": round(h.fps, 1),
                              "last_frame_age_s": None if age is None else round(age, 2),
                              "error": h.last_error}
            from sonoptic.acquisition.devices import TiltServo

            states = feed.device_states()
            recorded = {} if self._replay is None else self._replay.description.get("devices",
                                                                                    {})
            for n, st in sorted(states.items()):
                if st.kind == "light":
                    out["lights"].append({"name": n, "on": st.on, "intensity": st.target,
                                          "output": st.value, "error": st.error})
                else:
                    dev = None if self.rig is None else self.rig.devices.get(n)
                    key = (dev.sensor if isinstance(dev, TiltServo) and dev.sensor else
                           recorded.get(n, {}).get("sensor") or n)
                    out["tilt_deg"][key] = round(st.value, 2)
            rec = None if self.rig is None else self.rig.recorder
            if rec is not None and rec.recording:
                rs = rec.status()
                out["recording"] = {"file": Path(rs.path).name, "elapsed_s": round(rs.elapsed_s, 1),
                                    "size_bytes": rs.bytes_written,
                                    "messages": sum(rs.messages.values()),
                                    "markers": self._markers, "dropped": rs.dropped,
                                    "error": rs.error}
            if self._replay is not None:  # a paused or finished replay is not a lost sensor
                rs = self._replay.status()
                held = rs["paused"] or rs["finished"]
                for v in sensors.values():
                    v["connected"] = v["connected"] or held
                out["replay"] = {"file": self._replay.path.name,
                                 "position_s": round(rs["position_s"], 2),
                                 "duration_s": round(rs["duration_s"], 2),
                                 "speed": rs["speed"], "paused": bool(held),
                                 "markers": len(self._replay.markers)}
        else:
            for s in self.sensors:
                age = now - self._last_seen[s] if self._last_seen[s] else None
                sensors[s] = {"connected": age is not None and age < 2.0,
                              "last_frame_age_s": None if age is None else round(age, 2)}
        return out

    # ----------------------------------------------------------------- recording
    @property
    def recording(self) -> bool:
        return self.rig is not None and self.rig.recording

    def start_recording(self, path: Path) -> Path:
        """Record every source and the devices into a new bag directory ``path``."""
        from sonoptic.acquisition.errors import RecorderError

        rig = self._need_rig("record")
        try:
            rig.start_recording(path)
        except RecorderError as exc:
            raise SourceError(str(exc)) from None
        self._markers = 0
        self._rec_path = path
        return path

    def add_marker(self, payload: dict[str, Any]) -> None:
        """Save a marker (point of interest, JSON on ``/sonoptic/markers``) into the bag."""
        from sonoptic.acquisition.errors import RecorderError

        if self.rig is None or not self.rig.recording:
            raise SourceError("no recording is running; start one to save markers")
        latest = self.latest()
        try:
            self.rig.mark(payload, timestamp_ns=None if latest is None else latest.timestamp_ns)
        except RecorderError as exc:
            raise SourceError(str(exc)) from None
        self._markers += 1

    def stop_recording(self) -> dict[str, Any]:
        """Finish the bag; returns its name, size and message counts."""
        rig = self._need_rig("record")
        if not rig.recording:
            raise SourceError("no recording is running")
        st = rig.stop_recording()
        return {"file": Path(st.path).name, "size_bytes": st.bytes_written,
                "duration_s": round(st.elapsed_s, 2), "message_counts": dict(st.messages),
                "error": st.error}

    # ----------------------------------------------------------------- replay
    def replay_command(self, *, action: str, position_s: float | None = None,
                       speed: float | None = None) -> dict[str, Any]:
        """Play / pause / seek / set the speed of the replay."""
        rep = self._replay
        if rep is None:
            raise SourceError("replay: the server was not started with --recording")
        if speed is not None:
            if not 0.05 <= speed <= 16:
                raise SourceError(f"replay: speed must be within 0.05..16, got {speed!r}")
            rep.set_speed(float(speed))
        if action == "seek":
            if position_s is None:
                raise SourceError("replay seek: give 'position_s'")
            if not 0 <= position_s <= rep.duration_s:
                raise SourceError(f"replay seek: position_s must be within "
                                  f"0..{rep.duration_s:.2f}, got {position_s!r}")
            rep.seek(float(position_s))
        elif action == "play":
            if rep.finished.is_set():
                rep.seek(0.0)
            rep.resume()
        elif action == "pause":
            rep.pause()
        return {"replay": self.status()["replay"]}
