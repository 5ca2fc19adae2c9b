"""Test-pattern sources: cameras and a sonar that need no hardware and no simulator.

For wiring checks, load tests (``benchmarks/bench_record.py``) and tests of the recorder:
:class:`PatternCameraSource` cycles through given images (or makes a moving test card)
at a fixed rate, :class:`PatternSonarSource` emits pings of a fixed fan geometry with a
moving target. Both stamp frames with the wall clock like a real device and stamp the
frame number in ``Sample.meta["index"]``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sonoptic.acquisition.source import Source
from sonoptic.sonar.frame import SonarFrame

__all__ = ["PatternCameraSource", "PatternSonarSource", "make_test_card"]


def make_test_card(width: int, height: int, k: int = 0) -> NDArray[np.uint8]:
    """A colour test card (gradients, bars, a moving block) of frame ``k``, RGB uint8."""
    x = np.linspace(0, 255, width, dtype=np.float32)[None, :]
    y = np.linspace(0, 255, height, dtype=np.float32)[:, None]
    img = np.empty((height, width, 3), np.uint8)
    img[..., 0] = x.astype(np.uint8)
    img[..., 1] = y.astype(np.uint8)
    img[..., 2] = ((x + y) / 2).astype(np.uint8)
    bw = max(width // 8, 1)
    for i, c in enumerate([(255, 255, 255), (255, 255, 0), (0, 255, 255), (0, 255, 0)]):
        img[height // 3: height // 2, i * bw: (i + 1) * bw] = c
    s = max(min(width, height) // 6, 2)
    x0 = (k * 8) % max(width - s, 1)
    img[height - 2 * s: height - s, x0: x0 + s] = (255, 0, 255)
    return img


class _Paced(Source):
    def __init__(self, name: str, rate_hz: float, count: int | None, **kwargs: Any) -> None:
        super().__init__(name, **kwargs)
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        self.rate_hz = float(rate_hz)
        self.count = count
        self.finite = count is not None
        self._k = 0
        self._next = 0.0

    def _open(self) -> None:
        self._next = time.monotonic()

    def _pace(self) -> bool:
        if self.count is not None and self._k >= self.count:
            return False
        delay = self._next - time.monotonic()
        if delay > 0:
            self._stop.wait(delay)
        self._next += 1.0 / self.rate_hz
        if self._next < time.monotonic() - 1.0:  # far behind: do not burst to catch up
            self._next = time.monotonic()
        return not self._stop.is_set()


class PatternCameraSource(_Paced):
    """A camera that emits ``images`` in turn (default: a moving test card).

    Parameters
    ----------
    name : str
    width, height : int
        Size of the default test card.
    fps : float
    images : sequence of ndarray, optional
        RGB uint8 frames to cycle through (shared, not copied: treat samples as read-only).
    count : int, optional
        Stop after this many frames (default: run until stopped).
    """

    kind = "camera"

    def __init__(self, name: str, *, width: int = 640, height: int = 480, fps: float = 30.0,
                 images: Sequence[NDArray[np.uint8]] | None = None, count: int | None = None,
                 **kwargs: Any) -> None:
        super().__init__(name, fps, count, **kwargs)
        self.images = list(images) if images else [make_test_card(width, height, k)
                                                   for k in range(8)]

    def describe(self) -> str:
        h, w = self.images[0].shape[:2]
        return f"test-pattern camera {self.name} ({w}x{h} at {self.rate_hz:g} fps)"

    def _grab(self) -> tuple[int, Any, dict[str, Any]] | None:
        if not self._pace():
            return None
        k = self._k
        self._k += 1
        return time.time_ns(), self.images[k % len(self.images)], {"index": k}


class PatternSonarSource(_Paced):
    """A sonar emitting pings of a fixed geometry with a target moving in range.

    Parameters
    ----------
    name : str
    n_beams, n_ranges : int
    rate_hz : float
    fov_deg, range_max_m : float
        Fan geometry (uniform bearings, ranges from 0.5 m).
    count : int, optional
    """

    kind = "sonar"

    def __init__(self, name: str, *, n_beams: int = 256, n_ranges: int = 512,
                 rate_hz: float = 25.0, fov_deg: float = 130.0, range_max_m: float = 20.0,
                 count: int | None = None, **kwargs: Any) -> None:
        super().__init__(name, rate_hz, count, **kwargs)
        half = np.radians(fov_deg) / 2
        self.bearings_rad = np.linspace(-half, half, n_beams)
        self.ranges_m = np.linspace(0.5, range_max_m, n_ranges)
        rng = np.random.default_rng(0)
        self._speckle = rng.integers(0, 40, size=(2 * n_ranges, n_beams), dtype=np.uint8)

    def describe(self) -> str:
        return f"test-pattern sonar {self.name} ({self.bearings_rad.size} beams)"

    def _grab(self) -> tuple[int, Any, dict[str, Any]] | None:
        if not self._pace():
            return None
        k = self._k
        self._k += 1
        n = self.ranges_m.size
        off = (k * 37) % n
        img = self._speckle[off: off + n].copy()
        r = (k * 5) % (n - 10)
        img[r: r + 10, self.bearings_rad.size // 3: self.bearings_rad.size // 2] = 220
        stamp = time.time_ns()
        frame = SonarFrame(intensity=img, bearings_rad=self.bearings_rad, ranges_m=self.ranges_m,
                           timestamp_ns=stamp, sound_speed_mps=1500.0, frequency_hz=2.25e6)
        return stamp, frame, {"index": k}
