"""Latest-frame handoff between the render thread and the HTTP clients.

Each pane has one slot holding its newest encoded JPEG (encoded once per frame and
shared by every client). A client waits for a frame newer than the one it sent last and
then takes whatever is newest, so a slow client skips frames instead of queueing them,
and neither the other clients nor the capture ever wait for it.
"""

from __future__ import annotations

import asyncio
import itertools
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["EncodedFrame", "FrameHub"]


@dataclass(frozen=True)
class EncodedFrame:
    """One pane frame: JPEG bytes and the RGB it came from."""

    seq: int
    jpeg: bytes
    rgb: NDArray[np.uint8]
    capture_wall_ns: int
    timestamp_ns: int


class FrameHub:
    """Per-pane newest frame with asyncio wake-ups from any thread."""

    def __init__(self, panes: tuple[str, ...]) -> None:
        self.panes = panes
        self._lock = threading.Lock()
        self._latest: dict[str, EncodedFrame] = {}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._events: dict[str, asyncio.Event] = {}
        self._viewers: dict[int, tuple[str, tuple[int, int] | None]] = {}
        self._ids = itertools.count()
        self._touched: dict[str, float] = {}

    #: Seconds a single-frame request (:meth:`touch`) keeps its pane watched.
    TOUCH_S = 3.0

    @contextmanager
    def watch(self, pane: str, box: tuple[int, int] | None = None) -> Iterator[int]:
        """Count one viewer of ``pane`` (shown in ``box`` = (w, h) device px, None:
        unknown) while the ``with`` block runs."""
        with self._lock:
            key = next(self._ids)
            self._viewers[key] = (pane, box)
        try:
            yield key
        finally:
            with self._lock:
                self._viewers.pop(key, None)

    def touch(self, pane: str) -> None:
        """A single-frame request for ``pane``: watched (at full size) for a few seconds."""
        with self._lock:
            self._touched[pane] = time.monotonic()

    def viewers(self) -> dict[str, list[tuple[int, int] | None]]:
        """Watched panes: pane -> the boxes of its viewers (None: no size given)."""
        now = time.monotonic()
        out: dict[str, list[tuple[int, int] | None]] = {}
        with self._lock:
            for pane, box in self._viewers.values():
                out.setdefault(pane, []).append(box)
            for pane, t in self._touched.items():
                if now - t <= self.TOUCH_S:
                    out.setdefault(pane, []).append(None)
        return out

    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        """Attach the server's event loop (wake-ups are scheduled on it)."""
        self._loop = loop
        self._events = {p: asyncio.Event() for p in self.panes}

    def publish(self, pane: str, frame: EncodedFrame) -> None:
        """Store ``frame`` as the newest of ``pane`` and wake its waiting clients."""
        with self._lock:
            self._latest[pane] = frame
        loop = self._loop
        if loop is not None and not loop.is_closed():
            try:
                loop.call_soon_threadsafe(self._wake, pane)
            except RuntimeError:  # loop shutting down
                pass

    def _wake(self, pane: str) -> None:
        ev = self._events.get(pane)
        if ev is not None:
            ev.set()
            self._events[pane] = asyncio.Event()

    def latest(self, pane: str) -> EncodedFrame | None:
        with self._lock:
            return self._latest.get(pane)

    async def next(self, pane: str, after_seq: int, timeout: float = 1.0) -> EncodedFrame | None:
        """The newest frame of ``pane`` newer than ``after_seq`` (None after ``timeout`` s)."""
        fr = self.latest(pane)
        if fr is not None and fr.seq > after_seq:
            return fr
        ev = self._events.get(pane)
        if ev is None:
            await asyncio.sleep(min(timeout, 0.05))
        else:
            try:
                await asyncio.wait_for(ev.wait(), timeout)
            except TimeoutError:
                return None
        fr = self.latest(pane)
        return fr if fr is not None and fr.seq > after_seq else None
