"""Latest-frame handoff between the render thread and the HTTP clients.

Each pane has one slot holding its newest encoded JPEG (encoded once per frame and
shared by every client). A client waits for a frame newer than the one it sent last and
then takes whatever is newest, so a slow client skips frames instead of queueing them,
and neither the other clients nor the capture ever wait for it.
"""

from __future__ import annotations

import asyncio
import threading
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
