"""The sonar frame model.

A :class:`SonarFrame` is one ping of a multibeam imaging (forward-looking) sonar in
polar form: an intensity array of shape ``(n_ranges, n_beams)`` (row 0 is the nearest
range bin, column ``j`` is beam ``j``), with the *true* bearing of every beam and the
*true* range of every bin. Neither table is assumed to be evenly spaced, and ranges
need not start at zero.

Conventions
-----------
* Sensor frame: x right (starboard), y forward, z up. A point ``p`` has range
  ``r = |p|`` and bearing ``theta = atan2(x, y)``: **positive bearings are to the
  right**. Bearings are in radians, ranges in metres.
* ``bearings_rad`` is strictly monotonic, increasing *or* decreasing: readers keep the
  sonar's own beam order (ARIS numbers its beams right to left, so its bearings
  decrease with the column index). Renderers handle both.
* ``ranges_m`` are the centres of the range bins, strictly increasing, all >= 0.
* ``timestamp_ns`` is nanoseconds since the Unix epoch (an ``int``, so ROS 2 stamps and
  ARIS microsecond stamps survive round trips exactly).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sonoptic.errors import FrameValidationError

__all__ = ["SUPPORTED_DTYPES", "SonarFrame", "first_non_monotonic"]

#: Intensity dtypes a frame may hold (the ones ``ProjectedSonarImage`` can carry).
SUPPORTED_DTYPES: tuple[np.dtype[Any], ...] = tuple(
    np.dtype(t)
    for t in (
        np.uint8,
        np.int8,
        np.uint16,
        np.int16,
        np.uint32,
        np.int32,
        np.uint64,
        np.int64,
        np.float32,
        np.float64,
    )
)


def first_non_monotonic(values: ArrayLike) -> int | None:
    """Index ``j`` of the first value breaking strict monotonicity (``None`` if none).

    The direction is set by the first step; ``values[j - 1], values[j]`` is the first
    pair that does not continue it (a zero first step gives ``j = 1``).
    """
    step = np.diff(np.asarray(values))
    if step.size == 0 or np.all(step > 0) or np.all(step < 0):
        return None
    bad = step <= 0 if step[0] > 0 else step >= 0
    return int(np.argmax(bad)) + 1


def _as_float_vector(name: str, value: ArrayLike | None, n: int) -> NDArray[np.float64] | None:
    if value is None:
        return None
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise FrameValidationError(f"{name} must have shape ({n},), got {arr.shape}", field=name)
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise FrameValidationError(f"{name} must be finite and >= 0, got {arr!r}", field=name)
    return arr


@dataclass(frozen=True, eq=False)
class SonarFrame:
    """One sonar ping in polar (range bin x beam) form.

    Parameters
    ----------
    intensity : array_like, shape (n_ranges, n_beams)
        Echo intensity. Row ``i`` is range bin ``i`` (row 0 nearest), column ``j`` is
        beam ``j``. Any dtype of :data:`SUPPORTED_DTYPES`; kept as given.
    bearings_rad : array_like, shape (n_beams,)
        Bearing of each beam centre in radians, positive to the right; strictly
        monotonic (either direction).
    ranges_m : array_like, shape (n_ranges,)
        Range of each bin centre in metres; strictly increasing, >= 0, may be uneven.
    timestamp_ns : int, optional
        Ping (transmit) time, nanoseconds since the Unix epoch.
    sound_speed_mps : float, optional
        Speed of sound used to compute ``ranges_m`` (m/s).
    frequency_hz : float, optional
        Acoustic centre frequency (Hz).
    beam_widths_rad : array_like, optional
        Horizontal (along-fan, receive) beam width per beam in radians, or a scalar.
    vertical_aperture_rad : float, optional
        Full vertical (elevation) aperture in radians, when known.
    metadata : mapping, optional
        Source-specific values (header fields, serial numbers, ...). JSON-friendly.

    Raises
    ------
    FrameValidationError
        If shapes disagree, the bearing table is not strictly monotonic, the range
        table is not strictly increasing and non-negative, or values are not finite.
    """

    intensity: NDArray[Any]
    bearings_rad: NDArray[np.float64]
    ranges_m: NDArray[np.float64]
    timestamp_ns: int = 0
    sound_speed_mps: float | None = None
    frequency_hz: float | None = None
    beam_widths_rad: NDArray[np.float64] | None = None
    vertical_aperture_rad: float | None = None
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        data = np.asarray(self.intensity)
        if data.dtype not in SUPPORTED_DTYPES:
            raise FrameValidationError(
                f"intensity dtype must be one of {[str(d) for d in SUPPORTED_DTYPES]}, "
                f"got {data.dtype}",
                field="intensity",
            )
        if data.ndim != 2:
            raise FrameValidationError(
                f"intensity must be 2-D (n_ranges, n_beams), got shape {data.shape}",
                field="intensity",
            )
        n_ranges, n_beams = data.shape
        if n_ranges < 1 or n_beams < 1:
            raise FrameValidationError(
                f"intensity must not be empty, got shape {data.shape}", field="intensity"
            )
        if data.dtype.kind == "f" and not np.all(np.isfinite(data)):
            raise FrameValidationError(
                "intensity values must be finite (found NaN or inf)", field="intensity"
            )

        bearings = np.asarray(self.bearings_rad, dtype=np.float64)
        if bearings.shape != (n_beams,):
            raise FrameValidationError(
                f"bearings_rad must have shape ({n_beams},) to match intensity "
                f"{data.shape}, got {bearings.shape}",
                field="bearings_rad",
            )
        if not np.all(np.isfinite(bearings)):
            raise FrameValidationError("bearings_rad must be finite", field="bearings_rad")
        j = first_non_monotonic(bearings)
        if j is not None:
            raise FrameValidationError(
                f"bearings_rad must be strictly monotonic; first offending beam index {j}",
                field="bearings_rad",
            )
        if np.any(np.abs(bearings) >= np.pi):
            raise FrameValidationError(
                "bearings_rad must lie in (-pi, pi), got range "
                f"[{bearings.min()}, {bearings.max()}]",
                field="bearings_rad",
            )

        ranges = np.asarray(self.ranges_m, dtype=np.float64)
        if ranges.shape != (n_ranges,):
            raise FrameValidationError(
                f"ranges_m must have shape ({n_ranges},) to match intensity "
                f"{data.shape}, got {ranges.shape}",
                field="ranges_m",
            )
        if not np.all(np.isfinite(ranges)) or np.any(ranges < 0):
            raise FrameValidationError("ranges_m must be finite and >= 0", field="ranges_m")
        if n_ranges > 1 and not np.all(np.diff(ranges) > 0):
            i = int(np.argmax(np.diff(ranges) <= 0)) + 1
            raise FrameValidationError(
                f"ranges_m must be strictly increasing; bin {i} ({ranges[i]!r} m) is not "
                f"after bin {i - 1} ({ranges[i - 1]!r} m)",
                field="ranges_m",
            )

        for name in ("sound_speed_mps", "frequency_hz", "vertical_aperture_rad"):
            v = getattr(self, name)
            if v is not None:
                v = float(v)
                if not np.isfinite(v) or v < 0:
                    raise FrameValidationError(
                        f"{name} must be finite and >= 0, got {v!r}", field=name
                    )
                object.__setattr__(self, name, v)

        object.__setattr__(self, "intensity", data)
        object.__setattr__(self, "bearings_rad", bearings)
        object.__setattr__(self, "ranges_m", ranges)
        object.__setattr__(
            self,
            "beam_widths_rad",
            _as_float_vector("beam_widths_rad", self.beam_widths_rad, n_beams),
        )
        object.__setattr__(self, "timestamp_ns", int(self.timestamp_ns))
        object.__setattr__(self, "metadata", dict(self.metadata))

    # ------------------------------------------------------------------ properties
    @property
    def n_beams(self) -> int:
        """Number of beams (columns)."""
        return int(self.intensity.shape[1])

    @property
    def n_ranges(self) -> int:
        """Number of range bins (rows)."""
        return int(self.intensity.shape[0])

    @property
    def shape(self) -> tuple[int, int]:
        """``(n_ranges, n_beams)``."""
        return (self.n_ranges, self.n_beams)

    @property
    def range_min_m(self) -> float:
        """Centre of the nearest range bin (m)."""
        return float(self.ranges_m[0])

    @property
    def range_max_m(self) -> float:
        """Centre of the farthest range bin (m)."""
        return float(self.ranges_m[-1])

    @property
    def bearing_min_rad(self) -> float:
        """Smallest beam-centre bearing (rad)."""
        return float(self.bearings_rad.min())

    @property
    def bearing_max_rad(self) -> float:
        """Largest beam-centre bearing (rad)."""
        return float(self.bearings_rad.max())

    @property
    def timestamp_s(self) -> float:
        """Timestamp in seconds since the epoch (float; use ``timestamp_ns`` for exactness)."""
        return self.timestamp_ns * 1e-9

    # ------------------------------------------------------------------ helpers
    def replace(self, **changes: Any) -> SonarFrame:
        """Return a copy with some fields replaced (validated again)."""
        return dataclasses.replace(self, **changes)

    def with_intensity(self, intensity: ArrayLike) -> SonarFrame:
        """Return a frame with the same geometry and new intensity data of equal shape."""
        arr = np.asarray(intensity)
        if arr.shape != self.shape:
            raise FrameValidationError(
                f"new intensity must have shape {self.shape}, got {arr.shape}",
                field="intensity",
            )
        return dataclasses.replace(self, intensity=arr)

    def same_geometry(self, other: SonarFrame) -> bool:
        """True when ``other`` has identical bearing and range tables."""
        return (
            self.shape == other.shape
            and np.array_equal(self.bearings_rad, other.bearings_rad)
            and np.array_equal(self.ranges_m, other.ranges_m)
        )

    def equals(self, other: object) -> bool:
        """Exact equality of data (including dtype), geometry and every scalar field."""
        if not isinstance(other, SonarFrame):
            return False

        def opt_eq(a: NDArray[Any] | None, b: NDArray[Any] | None) -> bool:
            if a is None or b is None:
                return a is None and b is None
            return bool(np.array_equal(a, b))

        return (
            self.intensity.dtype == other.intensity.dtype
            and np.array_equal(self.intensity, other.intensity)
            and self.same_geometry(other)
            and self.timestamp_ns == other.timestamp_ns
            and self.sound_speed_mps == other.sound_speed_mps
            and self.frequency_hz == other.frequency_hz
            and opt_eq(self.beam_widths_rad, other.beam_widths_rad)
            and self.vertical_aperture_rad == other.vertical_aperture_rad
        )

    def summary(self) -> dict[str, Any]:
        """Geometry summary as plain JSON-friendly values (degrees for display)."""
        return {
            "n_beams": self.n_beams,
            "n_ranges": self.n_ranges,
            "dtype": str(self.intensity.dtype),
            "range_min_m": self.range_min_m,
            "range_max_m": self.range_max_m,
            "bearing_min_deg": float(np.degrees(self.bearing_min_rad)),
            "bearing_max_deg": float(np.degrees(self.bearing_max_rad)),
            "sound_speed_mps": self.sound_speed_mps,
            "frequency_hz": self.frequency_hz,
            "timestamp_ns": self.timestamp_ns,
        }
