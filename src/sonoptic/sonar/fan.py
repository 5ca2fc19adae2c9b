"""Polar (range x beam) to Cartesian fan rendering, and the inverse pixel mapping.

The fan image is a top-down view of the sonar's horizontal plane: the sonar sits at
the apex at the bottom of the image, the far range is at the top, positive bearings
(starboard) are to the right. Every output pixel samples the polar array at the
fractional beam index and fractional range-bin index of its own (bearing, range),
interpolated from the frame's *true* bearing and range tables, so uneven bearing
spacing and a non-zero minimum range land where they belong.

The sampling maps are the costly part (an ``atan2``, a ``hypot`` and two table
interpolations per pixel). They depend only on the geometry, so
:func:`fan_geometry` builds them once per (bearing table, range table, output size)
and keeps them in a small LRU cache; rendering a frame is then one ``cv2.remap``
with fixed-point maps. A frame with a different geometry gets its own maps.

Pixel convention: pixel ``(u, v)`` is column ``u``, row ``v``; integer coordinates
are pixel centres. ``x`` (metres, right) grows with ``u``; ``y`` (metres, forward)
shrinks with ``v``.

Extent: a beam covers half the spacing to each neighbour (the outermost beams are
extended by half their spacing to the single neighbour), a range bin likewise
covers half the spacing to each neighbouring bin. Pixels inside that extent are
``inside``; the rest of the image is background.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, Literal

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from sonoptic.sonar.frame import SonarFrame

__all__ = [
    "COLORMAPS",
    "FanGeometry",
    "clear_cache",
    "colorize",
    "display_range",
    "draw_overlay",
    "fan_geometry",
    "fan_image",
    "render",
    "to_uint8",
]

Interpolation = Literal["bilinear", "nearest"]

#: Colormap names accepted by :func:`colorize` and :func:`render`. ``gray`` (alias
#: ``grey``) is the identity; the others are OpenCV's tables, among them the
#: perceptually uniform ``inferno``, ``magma``, ``plasma``, ``viridis``, ``cividis``.
COLORMAPS: dict[str, int | None] = {
    "gray": None,
    "grey": None,
    "inferno": cv2.COLORMAP_INFERNO,
    "magma": cv2.COLORMAP_MAGMA,
    "plasma": cv2.COLORMAP_PLASMA,
    "viridis": cv2.COLORMAP_VIRIDIS,
    "cividis": cv2.COLORMAP_CIVIDIS,
    "twilight": cv2.COLORMAP_TWILIGHT,
    "turbo": cv2.COLORMAP_TURBO,
    "jet": cv2.COLORMAP_JET,
    "bone": cv2.COLORMAP_BONE,
    "ocean": cv2.COLORMAP_OCEAN,
    "hot": cv2.COLORMAP_HOT,
    "deepgreen": cv2.COLORMAP_DEEPGREEN,
}

_N_STRIPS = 32
#: Output size limits (OpenCV's remap needs sides < 32767; maps cost 10 bytes a pixel).
_MAX_SIDE = 20000
_MAX_PIXELS = 60_000_000
_CV_MAX = 32767


def _close(table: NDArray[np.float64], other: NDArray[np.float64]) -> bool:
    """Tables equal within 1/1000 of their smallest cell (maps then sampled alike).

    Tables that differ by less (e.g. ARIS ranges under a sound speed drifting by a few
    mm/s from ping to ping) share one set of maps: the sampling error that allows is
    < 1e-3 of a cell, far below a pixel.
    """
    if table.shape != other.shape:
        return False
    if table.size < 2:
        return bool(np.array_equal(table, other))
    tol = 1e-3 * float(np.min(np.abs(np.diff(table))))
    return bool(np.max(np.abs(table - other)) <= tol)


_REMAP_DTYPES = {np.dtype(np.uint8), np.dtype(np.uint16), np.dtype(np.int16),
                 np.dtype(np.float32), np.dtype(np.float64)}


def _edges(centres: NDArray[np.float64], fallback_half: float) -> tuple[float, float]:
    """Outer edges of a sorted table of centres (half a spacing beyond each end)."""
    if centres.size == 1:
        return float(centres[0] - fallback_half), float(centres[0] + fallback_half)
    return (float(centres[0] - (centres[1] - centres[0]) / 2),
            float(centres[-1] + (centres[-1] - centres[-2]) / 2))


@dataclass(eq=False)
class FanGeometry:
    """Cached mapping between a polar sonar geometry and a Cartesian fan image.

    Build it with :func:`fan_geometry` (which caches); the attributes are read-only
    by convention.

    Attributes
    ----------
    bearings_rad, ranges_m : ndarray
        The frame's tables as given (bearings in the frame's own column order).
    shape : tuple of int
        Output image ``(height, width)`` in pixels.
    metres_per_pixel : float
        Pixel size (square pixels).
    x0_m : float
        ``x`` (metres, right) of column 0's centre.
    ytop_m : float
        ``y`` (metres, forward) of row 0's centre.
    bearing_edges_rad, range_edges_m : tuple of float
        The fan's extent (see module notes).
    """

    bearings_rad: NDArray[np.float64]
    ranges_m: NDArray[np.float64]
    shape: tuple[int, int]
    metres_per_pixel: float
    x0_m: float
    ytop_m: float
    bearing_edges_rad: tuple[float, float]
    range_edges_m: tuple[float, float]
    _maps: dict[str, tuple[NDArray[Any], NDArray[Any] | None]] = field(default_factory=dict,
                                                                         repr=False)
    _mask: NDArray[np.bool_] | None = field(default=None, repr=False)
    _inside_u8: NDArray[np.uint8] | None = field(default=None, repr=False)
    _outside_u8: NDArray[np.uint8] | None = field(default=None, repr=False)
    _inside3: dict[int, NDArray[np.uint8]] = field(default_factory=dict, repr=False)
    _strips: list[tuple[int, int, int, int]] = field(default_factory=list, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    # ---------------------------------------------------------------- coordinates
    def pixel_to_xy(self, u: ArrayLike, v: ArrayLike) -> tuple[NDArray[np.float64],
                                                                  NDArray[np.float64]]:
        """Pixel (column ``u``, row ``v``) to metres ``(x right, y forward)``."""
        mpp = self.metres_per_pixel
        return (self.x0_m + np.asarray(u, dtype=np.float64) * mpp,
                self.ytop_m - np.asarray(v, dtype=np.float64) * mpp)

    def xy_to_pixel(self, x_m: ArrayLike, y_m: ArrayLike) -> tuple[NDArray[np.float64],
                                                                     NDArray[np.float64]]:
        """Metres ``(x right, y forward)`` to pixel ``(u, v)`` (floats)."""
        mpp = self.metres_per_pixel
        return ((np.asarray(x_m, dtype=np.float64) - self.x0_m) / mpp,
                (self.ytop_m - np.asarray(y_m, dtype=np.float64)) / mpp)

    def polar_to_pixel(self, bearing_rad: ArrayLike, range_m: ArrayLike
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(bearing, range) to fan pixel ``(u, v)`` (floats; may fall outside the image)."""
        b = np.asarray(bearing_rad, dtype=np.float64)
        r = np.asarray(range_m, dtype=np.float64)
        return self.xy_to_pixel(r * np.sin(b), r * np.cos(b))

    def contains_polar(self, bearing_rad: ArrayLike, range_m: ArrayLike) -> NDArray[np.bool_]:
        """Whether (bearing, range) lies inside the fan's extent."""
        b = np.asarray(bearing_rad, dtype=np.float64)
        r = np.asarray(range_m, dtype=np.float64)
        (b0, b1), (r0, r1) = self.bearing_edges_rad, self.range_edges_m
        return (b >= b0) & (b <= b1) & (r >= r0) & (r <= r1)

    def pixel_to_polar(self, u: ArrayLike, v: ArrayLike
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
        """Fan pixel ``(u, v)`` to ``(bearing_rad, range_m, inside)``.

        ``inside`` is False for pixels outside the fan's bearing/range extent; their
        bearing and range are still the geometric values.
        """
        x, y = self.pixel_to_xy(u, v)
        b = np.arctan2(x, y)
        r = np.hypot(x, y)
        return b, r, self.contains_polar(b, r)

    def polar_to_index(self, bearing_rad: ArrayLike, range_m: ArrayLike
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Fractional (beam column, range row) of the polar array at (bearing, range).

        Interpolates the true tables; values beyond the outermost centres are clamped
        to the first/last index (they are still inside the fan's half-cell margin).
        """
        b = np.asarray(bearing_rad, dtype=np.float64)
        r = np.asarray(range_m, dtype=np.float64)
        n = self.bearings_rad.size
        idx = np.arange(n, dtype=np.float64)
        if n > 1 and self.bearings_rad[1] < self.bearings_rad[0]:
            beam = np.interp(b, self.bearings_rad[::-1], idx[::-1])
        else:
            beam = np.interp(b, self.bearings_rad, idx)
        row = np.interp(r, self.ranges_m, np.arange(self.ranges_m.size, dtype=np.float64))
        return beam, row

    # ---------------------------------------------------------------- maps
    @property
    def mask(self) -> NDArray[np.bool_]:
        """Boolean ``(H, W)`` image, True inside the fan."""
        if self._mask is None:
            self._build()
        assert self._mask is not None
        return self._mask

    def _build(self) -> None:
        with self._lock:
            if self._mask is not None:
                return
            h, w = self.shape
            mx = np.empty((h, w), np.float32)
            my = np.empty((h, w), np.float32)
            inside = np.empty((h, w), np.bool_)
            x = (self.x0_m + np.arange(w, dtype=np.float64) * self.metres_per_pixel)[None, :]
            chunk = max(1, (1 << 20) // w)  # ~1 Mpx of float64 temporaries at a time
            for r0 in range(0, h, chunk):
                r1 = min(h, r0 + chunk)
                y = (self.ytop_m - np.arange(r0, r1, dtype=np.float64)
                     * self.metres_per_pixel)[:, None]
                b = np.arctan2(x, y)
                r = np.hypot(x, y)
                ins = self.contains_polar(b, r)
                beam, row = self.polar_to_index(b, r)
                mx[r0:r1] = np.where(ins, beam, -16.0)
                my[r0:r1] = np.where(ins, row, -16.0)
                inside[r0:r1] = ins
            self._maps["bilinear"] = cv2.convertMaps(mx, my, cv2.CV_16SC2)
            m1, _ = cv2.convertMaps(mx, my, cv2.CV_16SC2, nninterpolation=True)
            self._maps["nearest"] = (m1, None)
            # Horizontal strips, each cropped to the columns the fan touches: remap
            # then skips most of the empty corners beside the apex (~1/3 of the box).
            step = max(1, -(-h // _N_STRIPS))
            for s0 in range(0, h, step):
                s1 = min(h, s0 + step)
                cols = np.flatnonzero(inside[s0:s1].any(axis=0))
                if cols.size:
                    self._strips.append((s0, s1, int(cols[0]), int(cols[-1]) + 1))
            self._inside_u8 = inside.astype(np.uint8) * np.uint8(255)
            self._outside_u8 = (~inside).astype(np.uint8)
            self._mask = inside

    def warp(self, intensity: ArrayLike, *, interpolation: Interpolation = "bilinear"
             ) -> NDArray[Any]:
        """Resample a polar array ``(n_ranges, n_beams)`` into the fan image.

        Parameters
        ----------
        intensity : array_like, shape (n_ranges, n_beams) or (n_ranges, n_beams, C)
            Polar data in this geometry's column order. uint8, uint16, int16, float32
            and float64 keep their dtype; other integer types are resampled as float32.
        interpolation : {"bilinear", "nearest"}
            Sampling between beams and range bins.

        Returns
        -------
        ndarray, shape (H, W) or (H, W, C)
            Fan image; pixels outside the fan are 0.
        """
        src = np.asarray(intensity)
        if src.shape[:2] != (self.ranges_m.size, self.bearings_rad.size):
            raise ValueError(
                f"intensity shape {src.shape} does not match this geometry "
                f"({self.ranges_m.size} ranges x {self.bearings_rad.size} beams)"
            )
        if interpolation not in ("bilinear", "nearest"):
            raise ValueError(
                f"interpolation must be 'bilinear' or 'nearest', got {interpolation!r}")
        if src.dtype not in _REMAP_DTYPES:
            src = src.astype(np.float32)
        if self._mask is None:
            self._build()
        m1, m2 = self._maps[interpolation]
        mode = cv2.INTER_LINEAR if interpolation == "bilinear" else cv2.INTER_NEAREST
        out = np.zeros(self.shape + src.shape[2:], dtype=src.dtype)
        for s0, s1, c0, c1 in self._strips:
            cv2.remap(src, m1[s0:s1, c0:c1], None if m2 is None else m2[s0:s1, c0:c1], mode,
                      dst=out[s0:s1, c0:c1], borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return out

    def set_outside(self, image: NDArray[Any], value: float | tuple[float, ...]) -> None:
        """Set every pixel outside the fan of an ``(H, W[, C])`` image to ``value`` in place."""
        if image.shape[:2] != self.shape:
            raise ValueError(f"image shape {image.shape} does not match the fan {self.shape}")
        if self._inside_u8 is None:
            self._build()
        assert self._inside_u8 is not None and self._outside_u8 is not None
        keep = self._inside_u8
        if image.ndim == 3:
            keep3 = self._inside3.get(image.shape[2])
            if keep3 is None:
                keep3 = np.repeat(self._inside_u8[:, :, None], image.shape[2], axis=2)
                self._inside3[image.shape[2]] = keep3
            keep = keep3
        if image.dtype == np.uint8:
            cv2.bitwise_and(image, keep, dst=image)
        else:
            image[keep == 0] = 0
        vals = (value,) * image.shape[2] if np.isscalar(value) and image.ndim == 3 else value
        if np.any(np.asarray(vals) != 0):
            cv2.add(image, vals, dst=image, mask=self._outside_u8)


# -------------------------------------------------------------------- construction
_CACHE: OrderedDict[tuple[Any, ...], FanGeometry] = OrderedDict()
_CACHE_SIZE = 16
_CACHE_LOCK = threading.Lock()


def clear_cache() -> None:
    """Forget every cached fan geometry (and its sampling maps)."""
    with _CACHE_LOCK:
        _CACHE.clear()


def _bounding_box(b0: float, b1: float, r0: float, r1: float) -> tuple[float, float, float, float]:
    """(x_min, x_max, y_min, y_max) of the annular sector [b0, b1] x [r0, r1]."""
    angles = [b0, b1] + [a for a in (-math.pi / 2, 0.0, math.pi / 2) if b0 < a < b1]
    xs, ys = [], []
    for a in angles:
        for r in (r0, r1):
            xs.append(r * math.sin(a))
            ys.append(r * math.cos(a))
    if b0 < -math.pi / 2 or b1 > math.pi / 2:  # fan reaching behind the sonar
        ys.extend([r1 * math.cos(b0), r1 * math.cos(b1), -r1 if (b0 < -math.pi + 1e-9 or
                                                                b1 > math.pi - 1e-9) else 0.0])
    return min(xs), max(xs), min(ys), max(ys)


def fan_geometry(
    bearings_rad: ArrayLike,
    ranges_m: ArrayLike,
    *,
    height: int | None = None,
    width: int | None = None,
    metres_per_pixel: float | None = None,
) -> FanGeometry:
    """The (cached) fan geometry for a bearing table, a range table and an output size.

    Give exactly one way of sizing: ``height`` and/or ``width`` in pixels (the fan's
    bounding box is fitted inside, keeping square pixels), or ``metres_per_pixel``.
    With none, the image is 1000 px tall.

    Parameters
    ----------
    bearings_rad : array_like, shape (n_beams,)
        Beam-centre bearings (radians, positive right), strictly monotonic.
    ranges_m : array_like, shape (n_ranges,)
        Range-bin centres (metres), strictly increasing.
    height, width : int, optional
        Output size in pixels.
    metres_per_pixel : float, optional
        Output pixel size.

    Returns
    -------
    FanGeometry
        Shared between calls with equal arguments: do not modify it.
    """
    b = np.ascontiguousarray(bearings_rad, dtype=np.float64)
    r = np.ascontiguousarray(ranges_m, dtype=np.float64)
    if b.ndim != 1 or b.size < 1 or r.ndim != 1 or r.size < 1:
        raise ValueError(f"bearings and ranges must be non-empty 1-D tables, got shapes "
                         f"{b.shape} and {r.shape}")
    if metres_per_pixel is not None and (height is not None or width is not None):
        raise ValueError("give either height/width or metres_per_pixel, not both")
    if metres_per_pixel is not None and not (metres_per_pixel > 0 and
                                             math.isfinite(metres_per_pixel)):
        raise ValueError(f"metres_per_pixel must be > 0, got {metres_per_pixel!r}")
    for name, v in (("height", height), ("width", width)):
        if v is not None and (int(v) != v or v < 2 or v > 20000):
            raise ValueError(f"{name} must be an integer in [2, 20000], got {v!r}")
    if height is None and width is None and metres_per_pixel is None:
        height = 1000
    for name, t in (("beams", b), ("range bins", r)):
        if t.size >= _CV_MAX:
            raise ValueError(f"{t.size} {name} is more than the renderer handles "
                             f"(< {_CV_MAX}); decimate the frame first")
    key = (b.tobytes(), r.tobytes(), height, width, metres_per_pixel)
    with _CACHE_LOCK:
        geom = _CACHE.get(key)
        if geom is None:  # a geometry whose tables are within tolerance serves too
            for k, g in _CACHE.items():
                if k[2:] == key[2:] and _close(g.bearings_rad, b) and _close(g.ranges_m, r):
                    key, geom = k, g
                    break
        if geom is not None:
            _CACHE.move_to_end(key)
            return geom

    bs = np.sort(b)
    if b.size > 1 and not (np.all(np.diff(b) > 0) or np.all(np.diff(b) < 0)):
        raise ValueError("bearings_rad must be strictly monotonic")
    if r.size > 1 and not np.all(np.diff(r) > 0):
        raise ValueError("ranges_m must be strictly increasing")
    b0, b1 = _edges(bs, math.radians(0.5))
    b0, b1 = max(b0, -math.pi), min(b1, math.pi)
    r0, r1 = _edges(r, max(r[0] * 0.01, 0.005))
    r0 = max(r0, 0.0)
    xmin, xmax, ymin, ymax = _bounding_box(b0, b1, r0, r1)
    dx, dy = max(xmax - xmin, 1e-9), max(ymax - ymin, 1e-9)
    if metres_per_pixel is not None:
        mpp = float(metres_per_pixel)
        h, w = max(2, math.ceil(dy / mpp)), max(2, math.ceil(dx / mpp))
    else:
        candidates = []
        if height is not None:
            candidates.append(dy / height)
        if width is not None:
            candidates.append(dx / width)
        mpp = max(candidates)
        h = int(height) if height is not None else max(2, math.ceil(dy / mpp))
        w = int(width) if width is not None else max(2, math.ceil(dx / mpp))
    if max(h, w) > _MAX_SIDE or h * w > _MAX_PIXELS:
        raise ValueError(
            f"the fan image would be {w}x{h} px; the limit is {_MAX_SIDE} px a side and "
            f"{_MAX_PIXELS // 1_000_000} Mpx (choose a smaller height/width or a larger "
            "metres_per_pixel)")
    # centre the bounding box in the image
    x0 = (xmin + xmax) / 2 - (w - 1) / 2 * mpp
    ytop = (ymin + ymax) / 2 + (h - 1) / 2 * mpp
    geom = FanGeometry(
        bearings_rad=b, ranges_m=r, shape=(h, w), metres_per_pixel=mpp, x0_m=x0, ytop_m=ytop,
        bearing_edges_rad=(b0, b1), range_edges_m=(r0, r1),
    )
    with _CACHE_LOCK:
        _CACHE[key] = geom
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    return geom


# -------------------------------------------------------------------- display
def to_uint8(image: ArrayLike, *, vmin: float | None = None, vmax: float | None = None
             ) -> NDArray[np.uint8]:
    """Scale intensities linearly to uint8 for display.

    Defaults: uint8 is returned as is; other integer types map ``[0, dtype max]`` to
    ``[0, 255]`` (so uint16 divides by 257, never by 127); floats map ``[0, 1]``.
    Values outside ``[vmin, vmax]`` are clipped.
    """
    a = np.asarray(image)
    if a.dtype == np.uint8 and vmin is None and vmax is None:
        return a
    if vmin is None:
        vmin = 0.0
    if vmax is None:
        vmax = float(np.iinfo(a.dtype).max) if a.dtype.kind in "ui" else 1.0
    if not vmax > vmin:
        raise ValueError(f"vmax must be greater than vmin, got vmin={vmin!r}, vmax={vmax!r}")
    scale = 255.0 / (vmax - vmin)
    out = cv2.convertScaleAbs(np.clip(a.astype(np.float32), vmin, vmax), alpha=scale,
                              beta=-vmin * scale)
    # cv2 stubs type convertScaleAbs() as a generic MatLike; it always returns uint8
    return np.asarray(out, dtype=np.uint8)


def display_range(data: ArrayLike, *, percentiles: tuple[float, float] = (0.5, 99.5)
                  ) -> tuple[float, float]:
    """A display range ``(vmin, vmax)`` from the data's percentiles (never empty).

    Computed on at most ~250 000 evenly strided samples, so it is cheap per frame.
    """
    a = np.asarray(data).ravel()
    step = max(1, a.size // 250_000)
    sample = a[::step].astype(np.float64)
    lo, hi = (float(v) for v in np.percentile(sample, percentiles))
    if not hi > lo:
        hi = lo + 1.0
    return lo, hi


def _lut(name: str) -> NDArray[np.uint8] | None:
    try:
        code = COLORMAPS[name]
    except KeyError:
        raise ValueError(f"unknown colormap {name!r}; choose one of {sorted(COLORMAPS)}") from None
    if code is None:
        return None
    return _LUTS.setdefault(name, _make_lut(code))


def _make_lut(code: int) -> NDArray[np.uint8]:
    ramp = np.arange(256, dtype=np.uint8).reshape(256, 1)
    bgr = cv2.applyColorMap(ramp, code)  # (256, 1, 3) BGR
    # Feeding the reversed (RGB-ordered) table to applyColorMap as a "user colormap"
    # makes it write RGB directly.
    return np.ascontiguousarray(bgr[:, :, ::-1])


_LUTS: dict[str, NDArray[np.uint8]] = {}


def colorize(image8: NDArray[np.uint8], colormap: str = "gray") -> NDArray[np.uint8]:
    """Map a single-channel uint8 image to RGB uint8 with a named colormap."""
    img = np.asarray(image8)
    if img.dtype != np.uint8 or img.ndim != 2:
        raise ValueError(f"colorize expects a 2-D uint8 image, got {img.dtype} {img.shape}")
    lut = _lut(colormap)
    # cv2 stubs type both results as a generic MatLike; for uint8 input they are uint8
    if lut is None:
        return np.asarray(cv2.cvtColor(img, cv2.COLOR_GRAY2RGB), dtype=np.uint8)
    return np.asarray(cv2.applyColorMap(img, lut), dtype=np.uint8)


def _nice_step(span: float, target: int) -> float:
    raw = span / max(target, 1)
    mag = 10 ** math.floor(math.log10(raw)) if raw > 0 else 1.0
    for m in (1, 2, 2.5, 5, 10):
        if m * mag >= raw:
            return m * mag
    return 10 * mag


def draw_overlay(
    image: NDArray[np.uint8],
    geometry: FanGeometry,
    *,
    rings: bool = True,
    bearing_lines: bool = True,
    ring_step_m: float | None = None,
    bearing_step_deg: float | None = None,
    color: tuple[int, int, int] = (255, 255, 255),
    labels: bool = True,
    label_scale: float = 1.0,
    label_outline: tuple[int, int, int] | None = None,
) -> NDArray[np.uint8]:
    """Draw range rings and bearing lines (with labels) onto an RGB fan image in place.

    Ring spacing defaults to a round step giving about five rings; bearing lines to a
    round step giving about six sectors. Returns ``image``.

    ``label_scale`` multiplies the labels' font size (and stroke), which by default
    follows the image height (about 9 px per 720 px); a fan shown smaller than its pixel
    size, e.g. in a GUI pane, needs 2-3. ``label_outline`` draws each label over a
    wider stroke of that RGB colour, so it stays readable on bright echoes.
    """
    if image.ndim != 3 or image.shape[:2] != geometry.shape:
        raise ValueError(f"image must be RGB of shape {geometry.shape + (3,)}, got {image.shape}")
    for name, step_value in (("ring_step_m", ring_step_m),
                             ("bearing_step_deg", bearing_step_deg)):
        if step_value is not None and not (math.isfinite(step_value) and step_value > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {step_value!r}")
    (b0, b1), (r0, r1) = geometry.bearing_edges_rad, geometry.range_edges_m
    if not (math.isfinite(label_scale) and 0 < label_scale <= 20):
        raise ValueError(f"label_scale must be a number in (0, 20], got {label_scale!r}")
    h = geometry.shape[0]
    thick = max(1, round(h / 700))
    font = max(0.35, h / 1800) * label_scale
    tthick = max(1, round(thick * label_scale ** 0.5))

    def put(text: str, org: tuple[int, int]) -> None:
        if label_outline is not None:
            cv2.putText(image, text, org, cv2.FONT_HERSHEY_SIMPLEX, font, label_outline,
                        tthick + 2 * max(1, round(label_scale)), cv2.LINE_AA)
        cv2.putText(image, text, org, cv2.FONT_HERSHEY_SIMPLEX, font, color, tthick,
                    cv2.LINE_AA)
    if rings:
        step = ring_step_m or _nice_step(r1 - r0 if r0 > 0 else r1, 5)
        step = max(step, (r1 - r0) / 200)  # at most ~200 rings
        angles = np.linspace(b0, b1, 181)
        k = math.ceil(r0 / step - 1e-9)
        while k * step <= r1 + 1e-9:
            rr = k * step
            if rr > 0:
                u, v = geometry.polar_to_pixel(angles, np.full_like(angles, rr))
                pts = np.round(np.stack([u, v], axis=1) * 16).astype(np.int32)
                cv2.polylines(image, [pts], False, color, thick, cv2.LINE_AA, shift=4)
                if labels:
                    lu, lv = geometry.polar_to_pixel(b1, rr)
                    text = f"{rr:g} m"
                    (tw, _), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, font, tthick)
                    lx = min(int(lu) + 4, image.shape[1] - tw - 2)  # keep labels in the image
                    put(text, (max(0, lx), int(lv)))
            k += 1
    if bearing_lines:
        step = math.radians(bearing_step_deg) if bearing_step_deg else math.radians(
            _nice_step(math.degrees(b1 - b0), 6))
        step = max(step, (b1 - b0) / 360)  # at most ~360 lines
        k = math.ceil(b0 / step - 1e-9)
        while k * step <= b1 + 1e-9:
            a = k * step
            u, v = geometry.polar_to_pixel([a, a], [r0, r1])
            p0 = (round(u[0] * 16), round(v[0] * 16))
            p1 = (round(u[1] * 16), round(v[1] * 16))
            cv2.line(image, p0, p1, color, thick, cv2.LINE_AA, shift=4)
            if labels:
                text = f"{math.degrees(a):g}"
                (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, font, tthick)
                lx = min(max(0, int(u[1]) - tw // 2), image.shape[1] - tw - 2)
                put(text, (lx, max(th + 2, int(v[1]) - 4)))
            k += 1
    return image


def fan_image(
    frame: SonarFrame,
    *,
    height: int | None = None,
    width: int | None = None,
    metres_per_pixel: float | None = None,
    interpolation: Interpolation = "bilinear",
) -> NDArray[Any]:
    """Single-channel fan image of a frame (see :meth:`FanGeometry.warp` for dtypes)."""
    geom = fan_geometry(frame.bearings_rad, frame.ranges_m, height=height, width=width,
                        metres_per_pixel=metres_per_pixel)
    return geom.warp(frame.intensity, interpolation=interpolation)


def render(
    frame: SonarFrame,
    *,
    height: int | None = None,
    width: int | None = None,
    metres_per_pixel: float | None = None,
    interpolation: Interpolation = "bilinear",
    colormap: str = "gray",
    rings: bool = False,
    bearing_lines: bool = False,
    vmin: float | None = None,
    vmax: float | None = None,
    auto_range: bool | None = None,
    background: tuple[int, int, int] = (0, 0, 0),
) -> NDArray[np.uint8]:
    """Render a frame as an RGB uint8 fan image.

    Parameters
    ----------
    frame : SonarFrame
        The ping to draw.
    height, width, metres_per_pixel : optional
        Output size (see :func:`fan_geometry`; default 1000 px tall).
    interpolation : {"bilinear", "nearest"}
        Sampling between beams and range bins.
    colormap : str
        One of :data:`COLORMAPS`.
    rings, bearing_lines : bool
        Draw range rings / bearing lines with labels.
    vmin, vmax : float, optional
        Display range (see :func:`to_uint8`).
    auto_range : bool, optional
        Take the display range from the data (0.5 and 99.5 percentiles) where ``vmin`` /
        ``vmax`` are not given. Default: on for float and 32/64-bit integer data, whose
        units are unknown; off for 8- and 16-bit data, shown over the dtype's full range.
    background : tuple of int
        RGB colour outside the fan.

    Returns
    -------
    ndarray, shape (H, W, 3), uint8
        RGB image, apex at the bottom centre, positive bearings to the right.
    """
    geom = fan_geometry(frame.bearings_rad, frame.ranges_m, height=height, width=width,
                        metres_per_pixel=metres_per_pixel)
    if auto_range is None:
        auto_range = frame.intensity.dtype.kind == "f" or frame.intensity.dtype.itemsize >= 4
    if auto_range and (vmin is None or vmax is None):
        lo, hi = display_range(frame.intensity)
        vmin = lo if vmin is None else vmin
        vmax = hi if vmax is None else vmax
    fan = geom.warp(to_uint8(frame.intensity, vmin=vmin, vmax=vmax), interpolation=interpolation)
    rgb = colorize(fan, colormap)
    lut = _lut(colormap)
    if lut is not None or background != (0, 0, 0):
        geom.set_outside(rgb, background)
    if rings or bearing_lines:
        draw_overlay(rgb, geom, rings=rings, bearing_lines=bearing_lines)
    return rgb
