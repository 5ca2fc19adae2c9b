"""Contrast and sharpness steps: CLAHE on luminance and unsharp masking."""

from __future__ import annotations

import threading
from functools import lru_cache, partial
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from sonoptic._work import run_rows, scratch, worth_splitting
from sonoptic.optical import _kernels
from sonoptic.optical._image import (
    as_float_rgb,
    check_float_param,
    check_int_param,
    clip01,
    luma_u8,
    run_tiled,
)

__all__ = [
    "CLIP_LIMIT_LIMITS",
    "CONTRAST_GAMMA_LIMITS",
    "DETAIL_NORMALIZATIONS",
    "FAR_BLUR_PYRAMID_MIN_SIGMA",
    "SIGMA_LIMITS",
    "TILE_GRID_LIMITS",
    "UNSHARP_GAMMA_LIMITS",
    "clahe_luminance",
    "gaussian_ksize",
    "normalized_unsharp_mask",
    "unsharp_mask",
]

#: Accepted CLAHE clip limits (OpenCV convention: multiple of the mean bin height).
CLIP_LIMIT_LIMITS: tuple[float, float] = (0.0, 100.0)
#: Accepted number of CLAHE tiles along each axis.
TILE_GRID_LIMITS: tuple[int, int] = (1, 256)
#: Accepted unsharp-mask gains gamma (Eq. 4).
UNSHARP_GAMMA_LIMITS: tuple[float, float] = (0.0, 20.0)
#: Accepted Gaussian standard deviations in pixels.
SIGMA_LIMITS: tuple[float, float] = (0.0, 100.0)
#: Accepted exponents of the gamma-corrected (global contrast) input.
CONTRAST_GAMMA_LIMITS: tuple[float, float] = (0.1, 10.0)


def check_tile_grid(value: Any) -> tuple[int, int]:
    """Validate a CLAHE tile grid ``(columns, rows)`` or a single int."""
    if isinstance(value, int | np.integer) and not isinstance(value, bool):
        value = (int(value), int(value))
    try:
        cols, rows = value
    except (TypeError, ValueError):
        raise ValueError(
            f"clahe_tile_grid must be an int or a pair (columns, rows) of ints in "
            f"[{TILE_GRID_LIMITS[0]}, {TILE_GRID_LIMITS[1]}], got {value!r}"
        ) from None
    return (
        check_int_param("clahe_tile_grid[0]", cols, *TILE_GRID_LIMITS),
        check_int_param("clahe_tile_grid[1]", rows, *TILE_GRID_LIMITS),
    )


_CLAHES = threading.local()


def _clahe(clip_limit: float, tile_grid: tuple[int, int]) -> cv2.CLAHE:
    """A CLAHE object per thread and setting (one object is not safe to share)."""
    cache: dict[tuple[float, tuple[int, int]], cv2.CLAHE] | None = getattr(_CLAHES, "d", None)
    if cache is None:
        cache = _CLAHES.d = {}
    key = (clip_limit, tile_grid)
    obj = cache.get(key)
    if obj is None:
        if len(cache) >= 16:
            cache.clear()
        obj = cache[key] = cv2.createCLAHE(clipLimit=clip_limit, tileGridSize=tile_grid)
    return obj


def _clahe_luminance(
    x: NDArray[np.float32],
    clip_limit: float,
    tile_grid: tuple[int, int],
    out: NDArray[np.float32] | None = None,
) -> NDArray[np.float32]:
    """CLAHE of the luma of a validated float32 image into ``out`` (new if None), clipped.

    ``out`` is also used as scratch space, so it must not be ``x``.
    """
    if out is None:
        out = np.empty_like(x)
    # the 8-bit luma of the 8-bit image, exactly as the uint8 path computes it
    x8 = cv2.convertScaleAbs(x, alpha=255.0)
    y8 = cv2.cvtColor(x8, cv2.COLOR_RGB2GRAY)
    y8c = _clahe(clip_limit, _clahe_grid(y8.shape, tile_grid)).apply(y8)
    y: NDArray[Any] = cv2.addWeighted(y8c, 1.0 / 255.0, y8, -1.0 / 255.0, 0.0,
                                      dtype=cv2.CV_32F)
    cv2.merge([y, y, y], dst=out)
    cv2.add(x, out, dst=out)
    return clip01(out)


def _clahe_grid(shape: tuple[int, ...], tile_grid: tuple[int, int]) -> tuple[int, int]:
    # OpenCV needs at least 2 pixels per tile; small images get fewer tiles.
    h, w = shape[:2]
    return (max(1, min(tile_grid[0], w // 2)), max(1, min(tile_grid[1], h // 2)))


def _clahe_u8(
    x8: NDArray[np.uint8], clip_limit: float, tile_grid: tuple[int, int]
) -> NDArray[Any]:
    """CLAHE of the luma of a uint8 image: ``sat(I + (Y' - Y))`` in integers.

    The result is the scratch buffer ``"i1"``; :func:`_clahe_u8_luma` also gives its luma.
    """
    return _clahe_u8_luma(x8, clip_limit, tile_grid)[0]


def _clahe_u8_luma(
    x8: NDArray[np.uint8], clip_limit: float, tile_grid: tuple[int, int]
) -> tuple[NDArray[Any], NDArray[Any]]:
    """:func:`_clahe_u8` and the 8-bit luma of its result (scratch ``"i1"``, ``"i1.y"``).

    The luma is OpenCV's fixed-point BT.601 luma rounded to 8 bits (the float path
    quantizes its image to 8 bits and uses the same), the change ``Y' - Y`` is an exact
    integer, and the saturating add is the clip to [0, 255]. The equalization is the
    compiled CLAHE of :mod:`sonoptic.optical._kernels`, identical to OpenCV's
    ``createCLAHE(...).apply`` (tested) but fused with the add and split over two
    threads (OpenCV's runs mostly on one).
    """
    h, w = x8.shape[:2]
    y8 = luma_u8(x8, "cl.y")
    tx, ty = _clahe_grid(y8.shape, tile_grid)
    luts = scratch("cl.luts", (ty, tx, 256), np.uint8)
    par = worth_splitting(h * w)
    run_rows(partial(_kernels.clahe_luts, y8, tx, ty, clip_limit, luts), ty, parallel=par)
    out = scratch("i1", x8.shape, np.uint8)
    out_y = scratch("i1.y", (h, w), np.uint8)
    run_rows(partial(_kernels.clahe_apply_u8, x8, y8, luts, out, out_y), h, parallel=par)
    return out, out_y


def clahe_luminance(
    image: NDArray[Any], *, clip_limit: float = 20.0, tile_grid: tuple[int, int] | int = (2, 2)
) -> NDArray[np.float32]:
    """Contrast-limited adaptive histogram equalization of the luminance only.

    The luma ``Y`` (BT.601, OpenCV's 8-bit ``RGB2GRAY`` of the image rounded to 8
    bits, so uint8 and float32 input of the same values agree exactly; within one
    level of the rounded float luma) is equalized with OpenCV's CLAHE; the change
    ``Y' - Y`` is added to all three channels, which is the same as replacing ``Y``
    in YCbCr and converting back, so chroma (``R - Y``, ``B - Y``) is kept. The
    result is clipped to [0, 1].

    Parameters
    ----------
    image : ndarray, shape (H, W, 3)
        RGB image, uint8 or float32 in [0, 1].
    clip_limit : float, optional
        Histogram clip limit in OpenCV's convention (multiples of the mean bin count
        of a tile), in [0, 100]; 0 means no limit (plain adaptive equalization).
    tile_grid : (int, int) or int, optional
        Number of tiles ``(columns, rows)``, each in [1, 256]. Images too small for
        the grid (fewer than 2 pixels per tile) use fewer tiles.

    Returns
    -------
    ndarray, float32, shape (H, W, 3)
        Equalized image in [0, 1].

    References
    ----------
    .. [1] K. Zuiderveld, "Contrast Limited Adaptive Histogram Equalization",
           Graphics Gems IV, 474-485, 1994.
    """
    clip = check_float_param("clip_limit", clip_limit, *CLIP_LIMIT_LIMITS)
    grid = check_tile_grid(tile_grid)
    x = as_float_rgb(image)
    return run_tiled(_clahe_luminance, x, clip, grid)


def gaussian_ksize(sigma: float) -> int:
    """Kernel side used for a Gaussian of ``sigma`` pixels: ``2 ceil(3 sigma) + 1``."""
    return 2 * int(np.ceil(3.0 * sigma)) + 1


def _blur(
    x: NDArray[np.float32], sigma: float, out: NDArray[np.float32] | None = None
) -> NDArray[Any]:
    if sigma == 0.0:
        if out is None:
            return x.copy()
        np.copyto(out, x)
        return out
    k = gaussian_ksize(sigma)
    if out is None:
        return cv2.GaussianBlur(x, (k, k), sigma, borderType=cv2.BORDER_REFLECT_101)
    return cv2.GaussianBlur(x, (k, k), sigma, dst=out, borderType=cv2.BORDER_REFLECT_101)


def _unsharp(
    x: NDArray[np.float32],
    gamma: float,
    sigma: float,
    out: NDArray[np.float32] | None = None,
    denoise_sigma: float = 0.0,
) -> NDArray[np.float32]:
    """Eq. 4 on a validated float32 image into ``out`` (new if None), clipped.

    With ``denoise_sigma > 0``: ``I + gamma (G_d * I - G_sigma * I)``.
    """
    blur = _blur(x, sigma, out)
    if denoise_sigma > 0.0:
        near = _blur(x, denoise_sigma)
        cv2.subtract(near, blur, dst=blur)
        cv2.scaleAdd(blur, gamma, x, dst=blur)
    else:
        cv2.addWeighted(x, 1.0 + gamma, blur, -gamma, 0.0, dst=blur)
    return clip01(blur)


@lru_cache(maxsize=16)
def _gaussian_kernel(sigma: float) -> NDArray[Any]:
    return cv2.getGaussianKernel(gaussian_ksize(sigma), sigma, cv2.CV_32F)


@lru_cache(maxsize=16)
def _half_kernel(sigma: float) -> NDArray[np.float32]:
    """Taps ``0, 1, ..., r`` of the Gaussian of :func:`_blur` (it is symmetric)."""
    k = _gaussian_kernel(sigma).ravel()
    return np.ascontiguousarray(k[k.size // 2:])


def _unsharp_u8(x8: NDArray[np.uint8], gamma: float, sigma: float) -> NDArray[Any]:
    """Eq. 4 on a uint8 image: float blur of the 8-bit values, result rounded to uint8.

    One compiled pass per row (the blur along columns and rows in float32, then the
    rounded, saturated ``(1 + gamma) x - gamma blur``); the only difference from the
    float computation on the same values is the final rounding (and float summation
    order). Large images are split into two row bands on two threads. The result is
    the scratch buffer ``"i2"``.
    """
    out = scratch("i2", x8.shape, np.uint8)
    if sigma == 0.0 or gamma == 0.0:
        np.copyto(out, x8)
        return out
    half = _half_kernel(sigma)
    h, w = x8.shape[:2]
    run_rows(partial(_kernels.unsharp_u8, x8, out, half, gamma), h,
             parallel=worth_splitting(h * w))
    return out


def unsharp_mask(
    image: NDArray[Any], *, gamma: float = 3.0, sigma: float = 3.0
) -> NDArray[np.float32]:
    """Unsharp masking, article Eq. 4: ``UMP = I + gamma (I - G_sigma * I)``.

    Parameters
    ----------
    image : ndarray, shape (H, W, 3)
        RGB image, uint8 or float32 in [0, 1].
    gamma : float, optional
        Gain of the high-pass detail, in [0, 20] (0 returns the image).
    sigma : float, optional
        Standard deviation of the Gaussian ``G`` in pixels, in [0, 100] (kernel side
        ``2 ceil(3 sigma) + 1``, mirrored borders; 0 means no blur).

    Returns
    -------
    ndarray, float32, shape (H, W, 3)
        Sharpened image clipped to [0, 1].
    """
    g = check_float_param("gamma", gamma, *UNSHARP_GAMMA_LIMITS)
    s = check_float_param("sigma", sigma, *SIGMA_LIMITS)
    x = as_float_rgb(image)
    return run_tiled(_unsharp, x, g, s)


#: Standard deviations (pixels) from which :func:`_blur_far` works at half resolution.
FAR_BLUR_PYRAMID_MIN_SIGMA = 3.0


def _blur_far(x: NDArray[Any], sigma: float) -> NDArray[Any]:
    """A Gaussian of ``sigma`` pixels made at half resolution (float32 or uint8 image).

    For ``sigma >= FAR_BLUR_PYRAMID_MIN_SIGMA``: ``pyrUp(G_s * pyrDown(x))`` with
    ``s = sqrt(sigma^2 - 2) / 2``. OpenCV's 5-tap pyramid kernel has a variance of one
    full-resolution pixel squared both down and up, so the variances add up to
    ``sigma^2``; the work is about a quarter of the direct blur's. Smaller sigmas are
    blurred directly (:func:`_blur`, or ``cv2.GaussianBlur`` for uint8). Borders are
    mirrored (``BORDER_REFLECT_101``).
    """
    h, w = x.shape[:2]
    if sigma < FAR_BLUR_PYRAMID_MIN_SIGMA or min(h, w) < 8:
        if x.dtype == np.uint8:
            k = gaussian_ksize(sigma)
            return x.copy() if sigma == 0.0 else cv2.GaussianBlur(
                x, (k, k), sigma, borderType=cv2.BORDER_REFLECT_101)
        return _blur(x, sigma)
    d = cv2.pyrDown(x)
    s = float(np.sqrt(sigma * sigma - 2.0)) / 2.0
    k = gaussian_ksize(s)
    cv2.GaussianBlur(d, (k, k), s, dst=d, borderType=cv2.BORDER_REFLECT_101)
    return cv2.pyrUp(d, dstsize=(w, h))


def _blur_near(x: NDArray[Any], sigma: float) -> NDArray[Any]:
    """A small Gaussian (the denoising one of the detail band), truncated at 2 sigma.

    ``cv2.GaussianBlur`` with side ``2 ceil(2 sigma) + 1`` (5 for sigma 1, where OpenCV's
    8-bit filter is about twice as fast as with 7 taps; the scores of the default on the
    30 sample photos are unchanged to 0.01), mirrored borders, for float32 and uint8.
    """
    if sigma == 0.0:
        return x.copy()
    k = 2 * int(np.ceil(2.0 * sigma)) + 1
    return cv2.GaussianBlur(x, (k, k), sigma, borderType=cv2.BORDER_REFLECT_101)


def _detail_map(lo: float, hi: float, normalization: str, unit: float
                ) -> tuple[float, float] | None:
    """``(a, b)`` with ``0.5 N{d} = a d + b`` (``unit`` = 1 for [0, 1], 255 for 8 bits)
    for a detail channel spanning ``[lo, hi]``; None for a flat channel (``N = 0.5``).

    ``"minmax"`` stretches ``[lo, hi]`` to [0, 1] (Ancuti's N); ``"symmetric"`` maps
    ``d = 0`` to 0.5 and the largest ``|d|`` to 0 or 1, so that where there is no detail
    the three channels get the same 0.5 and flat regions get no tint.
    """
    if normalization == "minmax":
        if hi - lo <= 0.0:
            return None
        a = 0.5 * unit / (hi - lo)
        return a, -lo * a
    m = max(abs(lo), abs(hi))
    if m <= 0.0:
        return None
    return 0.25 * unit / m, 0.25 * unit


def _normalized_unsharp(
    x: NDArray[np.float32], sigma: float, out: NDArray[np.float32] | None = None,
    denoise_sigma: float = 0.0, *, far_at_half: bool = False,
    normalization: str = "minmax",
) -> NDArray[np.float32]:
    """Ancuti's normalized unsharp mask of a validated float32 image into ``out``.

    With ``denoise_sigma > 0`` the detail is the band ``G_d * I - G_sigma * I`` (a
    difference of Gaussians) instead of ``I - G_sigma * I``. With ``far_at_half`` the
    ``G_sigma`` blur is :func:`_blur_far` and ``G_d`` is :func:`_blur_near` (the
    pipeline's choice, as in its 8-bit path).
    """
    if far_at_half:
        hp = _blur_far(x, sigma)
        if out is not None:
            np.copyto(out, hp)
            hp = out
    else:
        hp = _blur(x, sigma, out)
    if denoise_sigma > 0.0:
        near = _blur_near(x, denoise_sigma) if far_at_half else _blur(x, denoise_sigma)
        cv2.subtract(near, hp, dst=hp)
    else:
        cv2.subtract(x, hp, dst=hp)
    scale = [0.0, 0.0, 0.0, 0.0]
    offset = [0.25, 0.25, 0.25, 0.0]  # a constant channel has N = 0.5
    for c in range(3):
        lo, hi, _, _ = cv2.minMaxLoc(cv2.extractChannel(hp, c))
        if hi - lo > 1e-5:  # else flat: only float rounding noise, not detail
            ab = _detail_map(lo, hi, normalization, 1.0)
            if ab is not None:
                scale[c], offset[c] = ab
    # S = (I + N{I - G*I}) / 2 with N the linear stretch of each channel to [0, 1]
    cv2.multiply(hp, tuple(scale), dst=hp)
    cv2.add(hp, tuple(offset), dst=hp)
    cv2.scaleAdd(x, 0.5, hp, dst=hp)
    return clip01(hp)


def _normalized_unsharp_u8(x8: NDArray[np.uint8], sigma: float, denoise_sigma: float,
                           normalization: str = "minmax") -> NDArray[Any]:
    """:func:`_normalized_unsharp` of a uint8 image, rounded to uint8 (a new array).

    The two blurs are OpenCV's 8-bit ones (:func:`_blur_near`, :func:`_blur_far`: the
    far one at half resolution, as in the float path of the pipeline), so the detail band
    ``near - far`` is an exact integer image. Its per-channel range and
    ``round((I + N{band}) / 2)`` are two compiled passes
    (:func:`~sonoptic.optical._kernels.band_range_u8`,
    :func:`~sonoptic.optical._kernels.detail_u8`; the same values as the OpenCV chain
    ``subtract`` / ``minMaxLoc`` / ``multiply`` / ``addWeighted`` in float32, tested),
    with rows split over two threads.
    """
    far = _blur_far(x8, sigma)
    near = _blur_near(x8, denoise_sigma) if denoise_sigma > 0.0 else x8
    h, w = x8.shape[:2]
    par = worth_splitting(h * w)
    parts: list[tuple[tuple[int, int, int], tuple[int, int, int]]] = []

    def rng(r0: int, r1: int) -> None:
        parts.append(_kernels.band_range_u8(near, far, r0, r1))

    run_rows(rng, h, parallel=par)
    a = np.zeros(3, np.float32)
    b = np.full(3, 63.75, np.float32)  # a constant channel has N = 0.5: (I + 127.5) / 2
    for c in range(3):
        lo = min(p[0][c] for p in parts)
        hi = max(p[1][c] for p in parts)
        if hi > lo and normalization == "minmax":
            # 0.5 N in 0-255 units: 0.5 * 255 (d - lo) / (hi - lo)
            a[c] = 127.5 / (hi - lo)
            b[c] = -lo * a[c]
        elif hi > lo:
            ab = _detail_map(float(lo), float(hi), normalization, 255.0)
            if ab is not None:
                a[c], b[c] = ab
    out = np.empty_like(x8)
    run_rows(partial(_kernels.detail_u8, x8, near, far, a, b, out), h, parallel=par)
    return out


def _gamma_lut(gamma: float) -> NDArray[np.uint8]:
    v = np.arange(256.0) / 255.0
    return np.rint(255.0 * v ** gamma).astype(np.uint8)


def _gamma_u8(x8: NDArray[np.uint8], gamma: float, key: str) -> NDArray[Any]:
    """``round(255 (x / 255)^gamma)`` of a uint8 image by a lookup (scratch ``key``)."""
    return cv2.LUT(x8, _gamma_lut(gamma), dst=scratch(key, x8.shape, np.uint8))


def _gamma_float(x: NDArray[np.float32], gamma: float, out: NDArray[np.float32] | None = None
                 ) -> NDArray[np.float32]:
    """``x ** gamma`` of a validated float32 image in [0, 1] into ``out``."""
    res: NDArray[Any] = cv2.pow(x, gamma, dst=out)
    return clip01(res)


#: Values of ``normalization`` of :func:`normalized_unsharp_mask`.
DETAIL_NORMALIZATIONS: tuple[str, ...] = ("minmax", "symmetric")


def normalized_unsharp_mask(
    image: NDArray[Any], *, sigma: float = 3.0, denoise_sigma: float = 0.0,
    normalization: str = "minmax",
) -> NDArray[np.float32]:
    """Ancuti et al.'s normalized unsharp mask: ``S = (I + N{I - G_sigma * I}) / 2``.

    ``N{.}`` is the linear stretch of each channel of the high-pass image to [0, 1]
    (min to 0, max to 1). Unlike Eq. 4 it needs no gain and cannot overshoot, at the
    price of halving the global contrast (which the fusion restores from the other
    input). A channel whose high-pass spans less than 1e-5 (flat) gives ``N = 0.5``.

    Parameters
    ----------
    image : ndarray, shape (H, W, 3)
        RGB image, uint8 or float32 in [0, 1].
    sigma : float, optional
        Standard deviation of the Gaussian in pixels, in [0, 100].
    denoise_sigma : float, optional
        If > 0, the detail is ``G_d * I - G_sigma * I`` with ``G_d`` a Gaussian of this
        standard deviation (pixels, in [0, 100]): the finest scale, where sensor noise,
        JPEG blocks and backscatter specks live, is smoothed before it is amplified
        (denoising before sharpening). 0 (default) is Ancuti's form.
    normalization : {"minmax", "symmetric"}, optional
        ``"minmax"`` (default, Ancuti's) stretches each channel's detail from its
        minimum to its maximum, so a region without detail gets ``N = -min / (max -
        min)``, which differs between channels when the detail is lopsided (a bright
        rim, the water surface) and tints flat water. ``"symmetric"`` maps zero detail
        to ``N = 0.5`` in every channel and the largest ``|detail|`` to 0 or 1.

    Returns
    -------
    ndarray, float32, shape (H, W, 3)
        Sharpened image in [0, 1].

    References
    ----------
    .. [1] C. O. Ancuti et al., "Color Balance and Fusion for Underwater Image
           Enhancement", IEEE Trans. Image Process. 27(1), 2018, Eq. 6.
    """
    s = check_float_param("sigma", sigma, *SIGMA_LIMITS)
    d = check_float_param("denoise_sigma", denoise_sigma, *SIGMA_LIMITS)
    if normalization not in DETAIL_NORMALIZATIONS:
        raise ValueError(f"normalization must be one of {list(DETAIL_NORMALIZATIONS)}, "
                         f"got {normalization!r}")
    x = as_float_rgb(image)
    return run_tiled(partial(_normalized_unsharp, normalization=normalization), x, s, None, d)
