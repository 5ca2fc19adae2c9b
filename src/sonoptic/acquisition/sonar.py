"""Sonar sources: file replay (ARIS, Oculus, ROS 2 bag, NPZ) and the vendor-SDK extension point.

:class:`FileSonarSource` plays a recording through :func:`sonoptic.io.open_sonar` as a
live stream, paced by the recorded ping times (``speed`` x real time), optionally
looping; each sample is re-stamped with the wall clock (the recorded time stays in
``Sample.meta["original_timestamp_ns"]``) so it synchronizes with live cameras.

Vendor SDKs (BlueView ProViewer SDK, Oculus SDK, ...) plug in as a subclass of
:class:`~sonoptic.acquisition.source.Source` with ``kind = "sonar"`` whose ``_grab``
returns ``(timestamp_ns, SonarFrame)`` built from the SDK's ping (true bearing table,
range table, intensities), registered for rig YAML files with
:func:`~sonoptic.acquisition.source.register_source_type` (see ``docs/acquisition.md``
and :class:`SdkSonarSource`).
"""

from __future__ import annotations

import os
import time
from abc import abstractmethod
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from sonoptic.acquisition.source import Source
from sonoptic.io import open_sonar
from sonoptic.io.base import SonarSource
from sonoptic.sonar.frame import SonarFrame

__all__ = ["FileSonarSource", "SdkSonarSource"]


class FileSonarSource(Source):
    """Replay a sonar recording as a live stream.

    Parameters
    ----------
    name : str
    path : str or path-like
        ARIS, Oculus, ROS 2 bag or sonoptic NPZ (see :func:`sonoptic.io.open_sonar`).
    speed : float
        Playback speed (1 = real time; ``inf`` = as fast as possible).
    loop : bool
        Start again at the end (default True: a stand-in for a live sonar).
    fps : float
        Ping rate used when the recording's times do not increase.
    restamp : bool
        Stamp samples with the wall clock (default) instead of the recorded time.
    options : mapping, optional
        Passed to the reader (``topic=`` for bags).
    """

    kind = "sonar"

    def __init__(self, name: str, path: str | os.PathLike[str], *, speed: float = 1.0,
                 loop: bool = True, fps: float = 10.0, restamp: bool = True,
                 options: Mapping[str, Any] | None = None, **kwargs: Any) -> None:
        super().__init__(name, **kwargs)
        self.path = Path(path)
        if not self.path.exists():
            raise FileNotFoundError(f"{self.path}: no such sonar recording")
        if not speed > 0:
            raise ValueError(f"speed must be > 0, got {speed!r}")
        self.speed = float(speed)
        self.loop = bool(loop)
        self.finite = not self.loop
        self.fps = float(fps)
        self.restamp = bool(restamp)
        self.options = dict(options or {})
        self._reader: SonarSource | None = None
        self._index = 0
        self._t_wall = 0.0
        self._t_rec: int | None = None

    def describe(self) -> str:
        return f"sonar {self.name} ({self.path})"

    def _open(self) -> None:
        self._reader = open_sonar(self.path, **self.options)
        if len(self._reader) == 0:
            raise ValueError(f"{self.path}: no sonar frames")
        self._index = 0
        self._t_rec = None

    def _grab(self) -> tuple[int, Any, Mapping[str, Any]] | None:
        reader = self._reader
        if reader is None:
            return None
        if self._index >= len(reader):
            if not self.loop:
                return None
            self._index = 0
            self._t_rec = None
        frame: SonarFrame = reader[self._index]
        self._index += 1
        rec = int(frame.timestamp_ns)
        now = time.monotonic()
        if self._t_rec is None:
            self._t_wall, self._t_rec = now, rec
        else:
            dt = (rec - self._t_rec) / 1e9
            if dt <= 0:
                dt = 1.0 / self.fps
                self._t_rec = rec - int(dt * 1e9)
            if self.speed != float("inf"):
                due = self._t_wall + dt / self.speed
                if due > now:
                    self._stop.wait(due - now)
                self._t_wall = max(due, time.monotonic() - 1.0)
            self._t_rec = rec
        stamp = time.time_ns() if self.restamp else rec
        if self.restamp:
            frame = frame.replace(timestamp_ns=stamp)
        return stamp, frame, {"original_timestamp_ns": rec, "index": self._index - 1}

    def _close(self) -> None:
        reader, self._reader = self._reader, None
        if reader is not None:
            close = getattr(reader, "close", None)
            if callable(close):
                close()


class SdkSonarSource(Source):
    """Base class for a sonar read through a vendor SDK (the extension point).

    Subclasses implement :meth:`connect`, :meth:`next_ping` and :meth:`disconnect`; the
    base class supplies the thread, queues, health and reconnection with back-off.
    ``next_ping`` returns a :class:`~sonoptic.sonar.frame.SonarFrame` with the sonar's true
    bearing table (radians, positive to the right) and range table (metres), or ``None``
    when the connection was lost.

    Examples
    --------
    >>> class BlueViewSource(SdkSonarSource):          # doctest: +SKIP
    ...     def connect(self):
    ...         self.head = bvt_sdk.open(self.options["address"])
    ...     def next_ping(self):
    ...         ping = self.head.get_ping()
    ...         return SonarFrame(intensity=ping.image, bearings_rad=ping.bearings,
    ...                           ranges_m=ping.ranges, timestamp_ns=time.time_ns())
    ...     def disconnect(self):
    ...         self.head.close()
    >>> register_source_type("blueview", lambda name, opts, key: BlueViewSource(name, opts))
    """

    kind = "sonar"

    def __init__(self, name: str, options: Mapping[str, Any] | None = None,
                 **kwargs: Any) -> None:
        super().__init__(name, **kwargs)
        self.options = dict(options or {})

    @abstractmethod
    def connect(self) -> None:
        """Open the sonar (raise on failure; the source retries with back-off)."""

    @abstractmethod
    def next_ping(self) -> SonarFrame | None:
        """Block until the next ping; ``None`` when the connection was lost."""

    def disconnect(self) -> None:
        """Close the sonar."""

    def _open(self) -> None:
        self.connect()

    def _grab(self) -> tuple[int, Any] | None:
        frame = self.next_ping()
        if frame is None:
            return None
        return int(frame.timestamp_ns), frame

    def _close(self) -> None:
        self.disconnect()
