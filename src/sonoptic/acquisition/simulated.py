"""The simulated rig's streams: cameras and sonar from :class:`sonoptic.sim.LiveSimulator`.

One :class:`SimulatorHub` renders the tank in real time on its own thread (all cameras
and the sonar of one instant per frame, stamped with the wall clock at the start of the
render); :class:`SimCameraSource` and :class:`SimSonarSource` are ordinary
:class:`~sonoptic.acquisition.source.Source` objects that hand out the hub's frames, so
consumers cannot tell them from hardware. Lights and tilt are changed through
:meth:`SimulatorHub.set_lights` / :meth:`SimulatorHub.set_tilt`, which the rig calls
with the read-back state of its (simulated) devices.
"""

from __future__ import annotations

import collections
import threading
import time
from typing import Any

from sonoptic.acquisition.source import Source
from sonoptic.sim.live import LiveFrame, LiveSimulator

__all__ = ["SimCameraSource", "SimSonarSource", "SimulatorHub"]


class SimulatorHub:
    """Runs a :class:`~sonoptic.sim.live.LiveSimulator` in real time for several sources.

    Parameters
    ----------
    simulator : LiveSimulator, optional
        Default: ``LiveSimulator(camera_size=camera_size, fps=fps)``.
    camera_size : (int, int)
        Camera resolution of the default simulator (640 x 360: ~15 frames/s on one core).
    fps : float
        Target frame rate (frames come slower when rendering cannot keep up).

    Notes
    -----
    The hub renders only while at least one source is open (reference counted by
    :meth:`acquire` / :meth:`release`).
    """

    def __init__(self, simulator: LiveSimulator | None = None, *,
                 camera_size: tuple[int, int] = (640, 360), fps: float = 10.0) -> None:
        if fps <= 0:
            raise ValueError(f"fps must be > 0, got {fps!r}")
        self.simulator = simulator or LiveSimulator(camera_size=camera_size, fps=fps)
        self.fps = float(fps)
        self._cond = threading.Condition()
        self._frame: LiveFrame | None = None
        #: the last few frames by stamp: a consumer that assembles a frame set from the
        #: sources' samples finds the ground truth of the frame a sample came from, even
        #: when the simulator has rendered the next one meanwhile
        self._recent: collections.deque[tuple[int, LiveFrame]] = collections.deque(maxlen=8)
        self._stamp_ns = 0
        self._users = 0
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.error: str | None = None

    @property
    def camera_names(self) -> list[str]:
        return [c.name for c in self.simulator.rig.cameras]

    @property
    def sonar_name(self) -> str:
        return self.simulator.rig.sonar.name

    def set_lights(self, *, on: bool | None = None, intensity: float | None = None) -> None:
        """Switch / dim the simulated lights (from the next frame on)."""
        self.simulator.set_lights(on=on, intensity=intensity)

    def set_tilt(self, sensor: str, tilt_deg: float) -> None:
        """Tilt a simulated sensor (camera name, sonar name or ``"all"``)."""
        self.simulator.set_tilt(sensor, tilt_deg)

    def acquire(self) -> None:
        with self._cond:
            self._users += 1
            if self._thread is None or not self._thread.is_alive():
                self._stop.clear()
                self._thread = threading.Thread(target=self._run, name="simulator", daemon=True)
                self._thread.start()

    def release(self) -> None:
        with self._cond:
            self._users = max(self._users - 1, 0)
            stop = self._users == 0
            self._cond.notify_all()
        if stop:
            self._stop.set()
            t = self._thread
            if t is not None and t is not threading.current_thread():
                t.join(5.0)
            self._thread = None

    def frame_by_stamp(self, stamp_ns: int) -> LiveFrame | None:
        """The frame stamped ``stamp_ns`` if it is one of the last few (else ``None``)."""
        with self._cond:
            return next((f for s, f in reversed(self._recent) if s == stamp_ns), None)

    def wait_frame(self, after_stamp_ns: int, timeout: float) -> tuple[int, LiveFrame] | None:
        """The first frame stamped after ``after_stamp_ns`` (``None`` on timeout/stop)."""
        with self._cond:
            ok = self._cond.wait_for(lambda: self._stamp_ns > after_stamp_ns
                                     or self._stop.is_set(), timeout)
            if not ok or self._frame is None or self._stamp_ns <= after_stamp_ns:
                return None
            return self._stamp_ns, self._frame

    def _run(self) -> None:
        period = 1.0 / self.fps
        t0 = time.monotonic()
        next_t = t0
        while not self._stop.is_set():
            stamp = time.time_ns()
            try:
                frame = self.simulator.frame_at(time.monotonic() - t0)
            except Exception as exc:  # noqa: BLE001 - reported through the sources
                self.error = f"simulator: {exc}"
                self._stop.wait(0.5)
                continue
            with self._cond:
                self._frame, self._stamp_ns = frame, max(stamp, self._stamp_ns + 1)
                self._recent.append((self._stamp_ns, frame))
                self._cond.notify_all()
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_t = time.monotonic()
        with self._cond:
            self._cond.notify_all()

    def close(self) -> None:
        with self._cond:
            self._users = 0
        self._stop.set()
        t = self._thread
        if t is not None:
            t.join(5.0)
        self._thread = None
        self.simulator.close()


class _HubSource(Source):
    def __init__(self, name: str, hub: SimulatorHub, **kwargs: Any) -> None:
        super().__init__(name, **kwargs)
        self.hub = hub
        self._last = 0
        self._held = False

    def describe(self) -> str:
        return f"simulated {self.kind} {self.name}"

    def _open(self) -> None:
        if not self._held:
            self.hub.acquire()
            self._held = True

    def _close(self) -> None:
        if self._held:
            self._held = False
            self.hub.release()

    def _next(self) -> tuple[int, LiveFrame] | None:
        while not self._stop.is_set():
            got = self.hub.wait_frame(self._last, 0.25)
            if got is not None:
                self._last = got[0]
                return got
            if self.hub.error:
                raise RuntimeError(self.hub.error)
        return None


class SimCameraSource(_HubSource):
    """One simulated camera of a :class:`SimulatorHub` (``name`` = the simulator camera)."""

    kind = "camera"

    def __init__(self, name: str, hub: SimulatorHub, *, camera: str | None = None,
                 **kwargs: Any) -> None:
        super().__init__(name, hub, **kwargs)
        self.camera = camera or name
        if self.camera not in hub.camera_names:
            raise ValueError(f"simulated camera {self.camera!r} does not exist; the simulator "
                             f"has {', '.join(hub.camera_names)}")

    def _grab(self) -> tuple[int, Any] | None:
        got = self._next()
        if got is None:
            return None
        stamp, frame = got
        return stamp, frame.images[self.camera]


class SimSonarSource(_HubSource):
    """The simulated sonar of a :class:`SimulatorHub`."""

    kind = "sonar"

    def _grab(self) -> tuple[int, Any] | None:
        got = self._next()
        if got is None:
            return None
        stamp, frame = got
        return stamp, frame.sonar.replace(timestamp_ns=stamp)
