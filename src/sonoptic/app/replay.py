"""Replay of a recorded bag for the GUI: position, speed, pause, camera and sonar in step.

The bag's message times are indexed once per topic; at each tick the replay clock
advances by ``period * speed`` and every topic shows its newest message at or before
the clock (read by time from the bag), so cameras and sonar stay in step at any speed
and after any seek.
"""

from __future__ import annotations

import bisect
import threading
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from sonoptic.errors import SonopticError
from sonoptic.io.optical import to_rgb8
from sonoptic.io.rosbag import (
    COMPRESSED_IMAGE_MSGTYPE,
    IMAGE_MSGTYPE,
    SONAR_MSGTYPE,
    message_to_frame,
    sonar_typestore,
)

__all__ = ["Replay", "ReplayError"]

_TICK_S = 0.04


class ReplayError(SonopticError, ValueError):
    """A bag the replay cannot use, or a bad replay command."""


class Replay:
    """Play back a bag written by the recorder (or any bag with images and/or sonar)."""

    def __init__(self, path: Path) -> None:
        from rosbags.highlevel import AnyReader

        if not path.exists():
            raise FileNotFoundError(f"{path}: no such recording")
        self.path = path
        self._reader = AnyReader([path], default_typestore=sonar_typestore())
        try:
            self._reader.open()
        except Exception as exc:
            raise ReplayError(f"{path}: cannot open the bag: {exc}") from None
        self._lock = threading.Lock()
        self._conns: dict[str, Any] = {}
        self._times: dict[str, list[int]] = {}
        for c in self._reader.connections:
            if c.msgtype in (IMAGE_MSGTYPE, COMPRESSED_IMAGE_MSGTYPE):
                name = c.topic.strip("/").split("/")[0] or c.topic
                self._conns[name] = c
            elif c.msgtype == SONAR_MSGTYPE:
                self._conns["sonar"] = c
        if not self._conns:
            raise ReplayError(f"{path}: no camera or sonar topic in the bag")
        for name, c in self._conns.items():
            self._times[name] = sorted(t for _, t, _ in self._reader.messages([c]))
        starts = [t[0] for t in self._times.values() if t]
        ends = [t[-1] for t in self._times.values() if t]
        if not starts:
            raise ReplayError(f"{path}: the bag holds no messages")
        self.start_ns, self.end_ns = min(starts), max(ends)
        self.cameras = [n for n in self._conns if n != "sonar"]
        self.has_sonar = "sonar" in self._conns
        self.position_ns = self.start_ns
        self.speed = 1.0
        self.paused = False
        self._shown: dict[str, int] = {}
        self._cache: dict[str, Any] = {}
        self._last_tick = time.monotonic()

    def period_s(self) -> float:
        return _TICK_S

    def close(self) -> None:
        with self._lock:
            self._reader.close()

    def _read(self, name: str, t: int) -> Any:
        c = self._conns[name]
        for conn, _, raw in self._reader.messages([c], start=t, stop=t + 1):
            msg: Any = self._reader.deserialize(raw, conn.msgtype)
            if conn.msgtype == SONAR_MSGTYPE:
                return message_to_frame(msg, path=self.path)
            if conn.msgtype == COMPRESSED_IMAGE_MSGTYPE:
                img = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8), cv2.IMREAD_COLOR)
                if img is None:
                    raise ReplayError(f"{self.path}: an image on {conn.topic} does not decode")
                return to_rgb8(np.asarray(img), source=str(self.path))
            h, w = int(msg.height), int(msg.width)
            pix: NDArray[np.uint8] = np.asarray(msg.data, dtype=np.uint8)[: h * w * 3]
            pix = pix.reshape(h, w, 3)
            return pix if msg.encoding == "rgb8" else pix[:, :, ::-1].copy()
        return None

    def step(self, seq: int) -> Any:
        """The frame set at the replay clock after one tick (None when nothing is there)."""
        from sonoptic.app.source import FrameSet

        now = time.monotonic()
        with self._lock:
            dt = now - self._last_tick
            self._last_tick = now
            if not self.paused:
                self.position_ns = min(self.end_ns, self.position_ns + int(dt * self.speed * 1e9))
                if self.position_ns >= self.end_ns:
                    self.paused = True
            pos = self.position_ns
            images: dict[str, NDArray[np.uint8]] = {}
            sonar = None
            for name, times in self._times.items():
                k = bisect.bisect_right(times, pos) - 1
                if k < 0:
                    continue
                t = times[k]
                if self._shown.get(name) != t:
                    self._cache[name] = self._read(name, t)
                    self._shown[name] = t
                if name == "sonar":
                    sonar = self._cache[name]
                else:
                    images[name] = self._cache[name]
        return FrameSet(seq, pos, time.time_ns(), images, sonar)

    def command(self, *, action: str, position_s: float | None = None,
                speed: float | None = None) -> dict[str, Any]:
        with self._lock:
            if action == "play":
                if self.position_ns >= self.end_ns:
                    self.position_ns = self.start_ns
                self.paused = False
            elif action == "pause":
                self.paused = True
            elif action == "seek":
                if position_s is None:
                    raise ReplayError("replay seek: give 'position_s'")
                dur = (self.end_ns - self.start_ns) / 1e9
                if not 0 <= position_s <= dur:
                    raise ReplayError(f"replay seek: position_s must be within 0..{dur:.2f}, "
                                      f"got {position_s!r}")
                self.position_ns = self.start_ns + int(position_s * 1e9)
            if speed is not None:
                if not 0.05 <= speed <= 16:
                    raise ReplayError(f"replay: speed must be within 0.05..16, got {speed!r}")
                self.speed = float(speed)
        return {"replay": self.status()}

    def status(self) -> dict[str, Any]:
        return {"file": self.path.name, "position_s": round((self.position_ns - self.start_ns)
                                                            / 1e9, 3),
                "duration_s": round((self.end_ns - self.start_ns) / 1e9, 3),
                "speed": self.speed, "paused": self.paused}
