"""Sonar image enhancement: median filter, speckle smoothing, then gamma.

``J = S (G * median_k(I) / S)^gamma`` with ``S`` the full scale (255 for 8-bit data),
``median_k`` a ``k x k`` median and ``G`` a box mean over a few cells (speckle
averaging). The ``article`` preset is the article's Eq. 6 (median 5 x 5, no mean,
gamma 0.2); the default (median 5 x 5, mean over 7 rows x 3 columns, gamma 1.5) raises the
contrast-to-noise ratio on real frames as well (see ``docs/enhancement.md``). Works on
a :class:`~sonoptic.sonar.frame.SonarFrame` (polar data; the geometry is kept) and on
plain 2-D or 3-D arrays such as rendered fan images.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, TypeVar, overload

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from sonoptic._work import run_rows, scratch, worth_splitting
from sonoptic.sonar.frame import SonarFrame

__all__ = [
    "GAMMA_LIMITS",
    "MEDIAN_KSIZE_LIMITS",
    "SMOOTH_SIZE_LIMITS",
    "SONAR_PRESETS",
    "SonarEnhanceParams",
    "enhance_sonar",
]

#: Accepted gamma values (Eq. 6); the article uses 0.2.
GAMMA_LIMITS: tuple[float, float] = (0.01, 10.0)
#: Accepted median kernel sides (odd); 1 switches the filter off. The article uses 5.
MEDIAN_KSIZE_LIMITS: tuple[int, int] = (1, 31)
#: Accepted sides (odd, in cells) of the speckle-averaging box mean; 1 is off.
SMOOTH_SIZE_LIMITS: tuple[int, int] = (1, 31)

A = TypeVar("A", bound=np.ndarray)  # type: ignore[type-arg]


@dataclass(frozen=True)
class SonarEnhanceParams:
    """Validated parameters of :func:`enhance_sonar`; the defaults are the default preset.

    Named presets are in :data:`SONAR_PRESETS` (:meth:`preset`): ``"default"`` (=
    ``SonarEnhanceParams()``) and ``"article"`` (Eq. 6: median 5, no smoothing,
    gamma 0.2).

    Parameters
    ----------
    median_ksize : int
        Odd side of the square median window, in [1, 31]; default 5 (article). It
        removes isolated speckle peaks and dropouts.
    gamma : float
        Exponent, in [0.01, 10]; default 1.5 (``article``: 0.2, which brightens weak
        echoes and with them the background). Above 1 it widens the gap between
        echoes and the darker water relative to the water's own spread.
    smooth_rows, smooth_cols : int
        Odd sides in cells (rows = ranges, columns = beams of a polar frame) of a box
        mean after the median, in [1, 31]; 1 switches an axis off. Defaults 7 and 3
        (``article``: 1, 1). Speckle is averaged over a few cells (its grain is about
        one cell; averaging N independent looks divides its spread by sqrt(N)), more
        along range where cells are finest. A Gaussian of 2 x 1 cells did the same
        (CNR within 2 %) at six times the cost.
    full_scale : float or None
        The intensity that maps to itself (see :func:`enhance_sonar`); ``None`` (default)
        is the dtype's maximum for integers and 1.0 for floats.

    Notes
    -----
    The default was chosen on the contrast-to-noise ratio (CNR, article Eq. 11) of the
    real ARIS and Oculus samples with the ROIs of ``data/sonar/cnr_rois.json`` and of
    the simulator's 28 poses (``sim.dataset.cnr_rois``) among median, Lee filter,
    log-domain Gaussian, median + Gaussian and gamma variants; the table is in
    ``docs/enhancement.md``. Eq. 6 leaves the Oculus CNR unchanged on average (x1.00,
    lower on 3 of 6 ROI pairs); the default raises it on every ROI pair of every
    real and simulated frame.
    """

    median_ksize: int = 5
    gamma: float = 1.5
    smooth_rows: int = 7
    smooth_cols: int = 3
    full_scale: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "median_ksize", _check_ksize(self.median_ksize))
        object.__setattr__(self, "gamma", _check_gamma(self.gamma))
        for name in ("smooth_rows", "smooth_cols"):
            object.__setattr__(self, name, _check_size(name, getattr(self, name)))
        if self.full_scale is not None:
            object.__setattr__(self, "full_scale", _check_full_scale(self.full_scale))

    @classmethod
    def preset(cls, name: str) -> SonarEnhanceParams:
        """The named preset of :data:`SONAR_PRESETS` (``"default"`` or ``"article"``)."""
        if not isinstance(name, str) or name not in SONAR_PRESETS:
            raise ValueError(
                f"unknown sonar enhancement preset {name!r}; expected one of "
                f"{sorted(SONAR_PRESETS)}"
            )
        return SONAR_PRESETS[name]

    @classmethod
    def from_mapping(cls, values: Any) -> SonarEnhanceParams:
        """Build from a mapping (e.g. parsed YAML); unknown keys raise ValueError.

        A key ``preset`` names the preset the other keys change (default ``"default"``).
        """
        if not isinstance(values, dict):
            raise ValueError(
                f"sonar parameters must be a mapping, got {type(values).__name__}"
            )
        names = set(_FIELDS)
        unknown = sorted(set(values) - names - {"preset"})
        if unknown:
            raise ValueError(
                f"unknown sonar enhancement parameter(s) {unknown}; expected some of "
                f"{sorted(names | {'preset'})}"
            )
        kw = dict(values)
        base = cls.preset(kw.pop("preset")) if "preset" in kw else cls()
        return dataclasses.replace(base, **kw) if kw else base

    def to_dict(self) -> dict[str, Any]:
        """Plain values."""
        return {name: getattr(self, name) for name in _FIELDS}


_FIELDS = ("median_ksize", "gamma", "smooth_rows", "smooth_cols", "full_scale")

def _check_size(name: str, value: Any) -> int:
    lo, hi = SMOOTH_SIZE_LIMITS
    integral_float = isinstance(value, float | np.floating) and float(value).is_integer()
    if isinstance(value, bool) or not (isinstance(value, int | np.integer) or integral_float):
        raise ValueError(f"{name} must be an odd integer in [{lo}, {hi}], got {value!r}")
    k = int(value)
    if not (lo <= k <= hi) or k % 2 == 0:
        raise ValueError(f"{name} must be an odd integer in [{lo}, {hi}], got {value!r}")
    return k


def _check_ksize(value: Any) -> int:
    lo, hi = MEDIAN_KSIZE_LIMITS
    integral_float = isinstance(value, float | np.floating) and float(value).is_integer()
    if isinstance(value, bool) or not (isinstance(value, int | np.integer) or integral_float):
        raise ValueError(f"median_ksize must be an odd integer in [{lo}, {hi}], got {value!r}")
    k = int(value)
    if not (lo <= k <= hi) or k % 2 == 0:
        raise ValueError(f"median_ksize must be an odd integer in [{lo}, {hi}], got {value!r}")
    return k


def _check_full_scale(value: Any) -> float:
    try:
        fs = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"full_scale must be a finite number > 0, got {value!r}") from None
    if isinstance(value, bool) or not (math.isfinite(fs) and fs > 0):
        raise ValueError(f"full_scale must be a finite number > 0, got {value!r}")
    return fs


def _check_gamma(value: Any) -> float:
    lo, hi = GAMMA_LIMITS
    try:
        g = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"gamma must be a number in [{lo}, {hi}], got {value!r}") from None
    if isinstance(value, bool) or not math.isfinite(g) or not lo <= g <= hi:
        raise ValueError(f"gamma must be a number in [{lo}, {hi}], got {value!r}")
    return g


#: Named presets: ``"default"`` and ``"article"`` (Eq. 6, median 5 x 5 and gamma 0.2).
SONAR_PRESETS: dict[str, SonarEnhanceParams] = {
    "default": SonarEnhanceParams(),
    "article": SonarEnhanceParams(median_ksize=5, gamma=0.2, smooth_rows=1, smooth_cols=1),
}


@lru_cache(maxsize=32)
def _gamma_lut(dtype_str: str, gamma: float) -> NDArray[Any]:
    dtype = np.dtype(dtype_str)
    full = float(np.iinfo(dtype).max)
    levels = np.arange(int(full) + 1, dtype=np.float64)
    lut = np.rint(full * (levels / full) ** gamma).astype(dtype)
    lut.setflags(write=False)
    return lut


def _median(arr: NDArray[Any], k: int, *, work: bool = False) -> NDArray[Any]:
    """k x k median (edges replicated); with ``work`` the result may be a per-thread
    work buffer (for a caller that only reads it)."""
    if k == 1:
        return arr if work else arr.copy()
    contiguous = np.ascontiguousarray(arr)
    cv_ok = arr.dtype == np.uint8 or (
        k <= 5 and arr.dtype in (np.dtype(np.uint16), np.dtype(np.float32))
    )
    if cv_ok and (arr.ndim == 2 or arr.shape[2] in (1, 3, 4)):
        dst = scratch("sonar.median", contiguous.shape, contiguous.dtype) if work else None
        out = cv2.medianBlur(contiguous, k, dst=dst)  # BORDER_REPLICATE
        return out.reshape(arr.shape)
    size = (k, k) if arr.ndim == 2 else (k, k, 1)
    return ndimage.median_filter(contiguous, size=size, mode="nearest")


def _smooth(arr: NDArray[Any], sizes: tuple[int, int]) -> NDArray[Any]:
    """The box mean of ``sizes`` (rows, columns) cells of ``arr`` (edges replicated).

    uint8, uint16 and float32/64 use OpenCV's ``boxFilter`` (each channel separately;
    integers rounded); other dtypes are returned as float64.
    """
    sr, sc = sizes
    if sr == 1 and sc == 1:
        return arr
    work = arr if arr.dtype in (np.dtype(np.uint8), np.dtype(np.uint16), np.dtype(np.float32),
                                np.dtype(np.float64)) else arr.astype(np.float64)
    out = cv2.boxFilter(np.ascontiguousarray(work), -1, (sc, sr), normalize=True,
                        borderType=cv2.BORDER_REPLICATE)
    return out.reshape(arr.shape)


def _median_lut(arr: NDArray[Any], k: int, lut: NDArray[Any],
                sizes: tuple[int, int] = (1, 1)) -> NDArray[Any]:
    """``lut[G * median_k(arr)]`` for a contiguous uint8/uint16 array.

    Large arrays are done in two row bands on two threads (OpenCV's median runs on one);
    each band is computed with ``k // 2`` plus the Gaussian's radius rows of its
    neighbour band, so the result is the same as one call. The median goes to a kept
    work buffer and only the lookup makes the returned array (a fresh multi-megabyte
    array costs first-touch page faults worth about a third of the lookup pass).
    """
    out = np.empty_like(arr)
    rows = arr.shape[0]
    g_half = sizes[0] // 2
    half = k // 2 + g_half

    def band(r0: int, r1: int) -> None:
        if r0 == r1:
            return
        a, b = max(0, r0 - half), min(rows, r1 + half)
        med = _smooth(_median(arr[a:b], k, work=True), sizes)[r0 - a:r1 - a]
        if arr.dtype == np.uint8:
            cv2.LUT(med, lut, dst=out[r0:r1])
        else:
            np.take(lut, med, out=out[r0:r1])

    run_rows(band, rows, parallel=rows >= 4 * (k + 2 * g_half) and worth_splitting(arr.size))
    return out


def _smooth_keep_dtype(arr: NDArray[Any], sizes: tuple[int, int]) -> NDArray[Any]:
    """:func:`_smooth`; integer results of other dtypes are rounded back to the dtype."""
    out = _smooth(arr, sizes)
    if out.dtype != arr.dtype:
        info = np.iinfo(arr.dtype)
        out = np.clip(np.rint(out), info.min, info.max).astype(arr.dtype)
    return out


def _gamma(arr: NDArray[Any], gamma: float, full_scale: float | None) -> NDArray[Any]:
    dt = arr.dtype
    if full_scale is None and dt in (np.dtype(np.uint8), np.dtype(np.uint16)):
        lut = _gamma_lut(dt.str, gamma)
        if dt == np.uint8:
            return cv2.LUT(arr, lut)
        return lut[arr]
    if dt.kind == "f":
        s = 1.0 if full_scale is None else full_scale
        ftype: type[np.floating[Any]] = np.float64 if dt == np.float64 else np.float32
        work = arr.astype(ftype)
        work /= s
        np.power(work, gamma, out=work)
        work *= s
        return work.astype(dt, copy=False)
    # other integer dtypes (and integers with an explicit full_scale)
    info = np.iinfo(dt)
    s = float(info.max) if full_scale is None else full_scale
    work = arr.astype(np.float64) / s
    np.power(work, gamma, out=work)
    work *= s
    np.rint(work, out=work)
    np.clip(work, info.min, info.max, out=work)
    return work.astype(dt)


@overload
def enhance_sonar(
    data: SonarFrame,
    *,
    preset: str = ...,
    median_ksize: int | None = ...,
    gamma: float | None = ...,
    smooth_rows: int | None = ...,
    smooth_cols: int | None = ...,
    full_scale: float | None = ...,
    mask: NDArray[np.bool_] | None = ...,
    params: SonarEnhanceParams | None = ...,
) -> SonarFrame: ...


@overload
def enhance_sonar(
    data: A,
    *,
    preset: str = ...,
    median_ksize: int | None = ...,
    gamma: float | None = ...,
    smooth_rows: int | None = ...,
    smooth_cols: int | None = ...,
    full_scale: float | None = ...,
    mask: NDArray[np.bool_] | None = ...,
    params: SonarEnhanceParams | None = ...,
) -> A: ...


def enhance_sonar(
    data: SonarFrame | NDArray[Any],
    *,
    preset: str = "default",
    median_ksize: int | None = None,
    gamma: float | None = None,
    smooth_rows: int | None = None,
    smooth_cols: int | None = None,
    full_scale: float | None = None,
    mask: NDArray[np.bool_] | None = None,
    params: SonarEnhanceParams | None = None,
) -> SonarFrame | NDArray[Any]:
    """Median filter, speckle smoothing, then gamma correction.

    ``J = S (B * median_k(I) / S)^gamma`` with ``S`` the full scale and ``B`` a box
    mean over ``smooth_rows`` x ``smooth_cols`` cells. The ``article`` preset is Eq. 6
    (median 5 x 5, no mean, gamma 0.2); the default preset (median 5, mean over 7 x 3
    cells, gamma 1.5) is chosen on the contrast-to-noise ratio of real and simulated
    frames (:class:`SonarEnhanceParams`).

    Parameters
    ----------
    data : SonarFrame or ndarray
        A frame (its polar ``(n_ranges, n_beams)`` intensity is enhanced and a frame
        with the same geometry, timestamp and metadata is returned), or an array of
        shape ``(H, W)`` or ``(H, W, C)``, e.g. a rendered fan image (each channel is
        filtered separately).
    preset : {"default", "article"}, optional
        The preset (:data:`SONAR_PRESETS`) that gives every value not passed.
    median_ksize : int, optional
        Odd median window side in [1, 31]; 1 skips the filter. Borders replicate the
        edge values.
    gamma : float, optional
        Exponent in [0.01, 10].
    smooth_rows, smooth_cols : int, optional
        Odd box sides in cells along rows (ranges) and columns (beams), in [1, 31]; 1
        switches an axis off. Borders replicate.
    full_scale : float, optional
        The value ``S`` that maps to itself. Default: the dtype's maximum for integer
        data (255 for uint8, which is Eq. 6 exactly; 65535 for uint16) and 1.0 for
        float data. Pass e.g. 80.0 for float data in dB.
    mask : ndarray of bool, shape (H, W), optional
        For fan images: pixels where ``mask`` is false (outside the fan) are copied
        unchanged. Without it the filters also mix background pixels into the fan's
        outer edge, a few pixels deep; only inside-fan pixels are meaningful
        either way. Not allowed for a SonarFrame (every polar cell is data).
    params : SonarEnhanceParams, optional
        All values at once (instead of ``preset``); keyword values still override it.

    Returns
    -------
    SonarFrame or ndarray
        Same type, shape and dtype as ``data``. uint8 and uint16 use a lookup table
        (``rint``) after OpenCV's integer filters; other integer dtypes are computed in
        float64, rounded and clipped to the dtype; float32/float64 stay float.

    Raises
    ------
    ValueError
        Bad parameters or preset, an empty array, NaN/inf values, negative values (the
        power is undefined), float values above the full scale, a wrong ``mask`` shape,
        or an unsupported dtype (bool, complex, object).

    References
    ----------
    .. [1] Article Sec. 2.2, Eq. 6: median filter (5 x 5) and gamma correction
           (gamma2 = 0.2).
    .. [2] J. W. Goodman, "Some fundamental properties of speckle", J. Opt. Soc. Am.
           66(11), 1145-1150, 1976 (speckle averaging over independent cells).
    """
    base = params if params is not None else SonarEnhanceParams.preset(preset)
    if not isinstance(base, SonarEnhanceParams):
        raise ValueError(f"params must be a SonarEnhanceParams, got {type(base).__name__}")
    k = _check_ksize(base.median_ksize if median_ksize is None else median_ksize)
    g = _check_gamma(base.gamma if gamma is None else gamma)
    sizes = (
        _check_size("smooth_rows", base.smooth_rows if smooth_rows is None else smooth_rows),
        _check_size("smooth_cols", base.smooth_cols if smooth_cols is None else smooth_cols),
    )
    if full_scale is None:
        full_scale = base.full_scale
    if full_scale is not None:
        full_scale = _check_full_scale(full_scale)
    if isinstance(data, SonarFrame):
        if mask is not None:
            raise ValueError("mask applies to fan images only, not to a SonarFrame")
        return data.with_intensity(_enhance_array(data.intensity, k, g, full_scale, None,
                                                  sizes))
    if not isinstance(data, np.ndarray):
        raise ValueError(
            f"data must be a SonarFrame or a numpy array, got {type(data).__name__}"
        )
    return _enhance_array(data, k, g, full_scale, mask, sizes)


def _enhance_array(
    arr: NDArray[Any], k: int, g: float, full_scale: float | None,
    mask: NDArray[np.bool_] | None, sizes: tuple[int, int] = (1, 1),
) -> NDArray[Any]:
    if arr.ndim not in (2, 3):
        raise ValueError(f"data must be 2-D (H, W) or 3-D (H, W, C), got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"data must not be empty, got shape {arr.shape}")
    if arr.dtype.kind not in "uif":
        raise ValueError(
            f"data dtype must be an unsigned/signed integer or float type, got {arr.dtype}"
        )
    if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        raise ValueError("data values must be finite (found NaN or inf)")
    if arr.dtype.kind in "if" and arr.min() < 0:
        raise ValueError(
            f"data values must be >= 0 for the gamma correction, got minimum {arr.min()!r}"
        )
    if arr.dtype.kind == "f":
        top, scale = float(arr.max()), 1.0 if full_scale is None else full_scale
        if top > scale * (1 + 1e-6):
            raise ValueError(
                f"float data reach {top:g}, above full_scale={scale:g}; Eq. 6 needs the "
                "data's full scale (pass full_scale=, e.g. the sonar's maximum or 80 for "
                "dB; in `sonoptic enhance` set sonar: {full_scale: ...} with --params)")
    if mask is not None:
        mask = np.asarray(mask)
        if mask.dtype != np.bool_ or mask.shape != arr.shape[:2]:
            raise ValueError(
                f"mask must be a bool array of shape {arr.shape[:2]}, got "
                f"{mask.dtype} {mask.shape}"
            )
    if full_scale is None and arr.dtype in (np.dtype(np.uint8), np.dtype(np.uint16)):
        out = _median_lut(np.ascontiguousarray(arr), k, _gamma_lut(arr.dtype.str, g), sizes)
    else:
        out = _gamma(_smooth_keep_dtype(_median(arr, k), sizes), g, full_scale)
    if mask is not None:
        out[~mask] = arr[~mask]
    return out
