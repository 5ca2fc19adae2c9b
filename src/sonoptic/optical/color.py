"""Colour correction of underwater images: channel compensation and gray-world balance."""

from __future__ import annotations

from functools import partial
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from sonoptic._work import run_rows, scratch, worth_splitting
from sonoptic.optical import _kernels
from sonoptic.optical._image import (
    as_float_rgb,
    check_float_param,
    clip01,
    run_tiled,
)

__all__ = [
    "ALPHA_ARTICLE_RANGE",
    "BETA_ARTICLE_RANGE",
    "COMPENSATION_LIMITS",
    "GRAY_WORLD_GAIN_LIMITS",
    "STRETCH_GAIN_LIMITS",
    "NO_INVERSION_QUANTILES",
    "STRETCH_PERCENT_LIMITS",
    "auto_gray_world_strength",
    "compensate_color",
    "gray_world",
    "stretch_channels",
]

#: Range of the red weight alpha the article found experimentally (Eq. 2).
ALPHA_ARTICLE_RANGE: tuple[float, float] = (1.8, 2.3)
#: Range of the blue weight beta the article found experimentally (Eq. 3).
BETA_ARTICLE_RANGE: tuple[float, float] = (1.3, 1.8)
#: Values accepted for alpha and beta (0 switches a channel's compensation off; Ancuti
#: et al. 2018 use alpha = 1 and no blue compensation).
COMPENSATION_LIMITS: tuple[float, float] = (0.0, 5.0)
#: Values accepted for ``max_gain`` of :func:`gray_world`.
GRAY_WORLD_GAIN_LIMITS: tuple[float, float] = (1.0, 100.0)
#: Values accepted for the percentage saturated at each end by :func:`stretch_channels`.
STRETCH_PERCENT_LIMITS: tuple[float, float] = (0.0, 25.0)
#: Values accepted for the largest gain of :func:`stretch_channels`.
STRETCH_GAIN_LIMITS: tuple[float, float] = (1.0, 255.0)


def _compensate(
    x: NDArray[np.float32],
    alpha: float,
    beta: float,
    scratch: tuple[NDArray[np.float32], NDArray[np.float32]] | None = None,
) -> NDArray[np.float32]:
    """Eq. 2-3 in place on a validated float32 image; returns ``x`` clipped to [0, 1].

    ``scratch`` are two optional float32 buffers of ``x``'s shape to work in.
    """
    k_r, k_b = _compensation_gains(cv2.mean(x), alpha, beta)
    if k_r == 0.0 and k_b == 0.0:
        return x
    s1, s2 = scratch if scratch is not None else (np.empty_like(x), np.empty_like(x))
    # a_c = k_c * G for each channel (0 for green), as one 3x3 colour transform
    m = np.array([[0.0, k_r, 0.0], [0.0, 0.0, 0.0], [0.0, k_b, 0.0]], dtype=np.float32)
    a = cv2.transform(x, m, dst=s1)
    # I_c + a_c (1 - I_c) = I_c + a_c - a_c I_c
    cv2.add(x, a, dst=s2)
    cv2.multiply(a, x, dst=a)
    cv2.subtract(s2, a, dst=x)
    # with k >= 0 a channel only grows (stays >= 0), with k <= 0 it only shrinks (<= 1)
    if k_r > 0.0 or k_b > 0.0:
        cv2.threshold(x, 1.0, 1.0, cv2.THRESH_TRUNC, dst=x)
    if k_r < 0.0 or k_b < 0.0:
        cv2.max(x, (0.0,) * 4, dst=x)
    return x


def _compensation_gains(means: tuple[float, ...], alpha: float, beta: float
                        ) -> tuple[float, float]:
    """``k_r = alpha (mean_g - mean_r)``, ``k_b = beta (mean_g - mean_b)`` (means in [0, 1])."""
    mean_r, mean_g, mean_b = means[:3]
    return alpha * (mean_g - mean_r), beta * (mean_g - mean_b)


def _compensate_u8(x8: NDArray[np.uint8], alpha: float, beta: float) -> NDArray[Any]:
    """Eq. 2-3 on a uint8 RGB image, rounded to uint8, in the scratch buffer ``"wb"``.

    In 0-255 units ``c' = c + k_c G (255 - c) / 255`` in float32, rounded and clipped
    once (one compiled pass, rows split over two threads), so the result is the
    rounded, clipped value of the float computation on the same input (to float
    rounding at exact ties).
    """
    k_r, k_b = _compensation_gains(tuple(m / 255.0 for m in cv2.mean(x8)), alpha, beta)
    out = scratch("wb", x8.shape, np.uint8)
    if k_r == 0.0 and k_b == 0.0:
        np.copyto(out, x8)
        return out
    h, w = x8.shape[:2]
    run_rows(partial(_kernels.compensate_u8, x8, out, k_r, k_b), h,
             parallel=worth_splitting(h * w))
    return out


def compensate_color(
    image: NDArray[Any], *, alpha: float = 1.8, beta: float = 1.3
) -> NDArray[np.float32]:
    """Compensate the attenuated red and blue channels from the green one.

    Implements the article's Eq. 2-3 (after Ancuti et al. 2018, Eq. 4)::

        WB_r = I_r + alpha (mean(I_g) - mean(I_r)) (1 - I_r) I_g
        WB_b = I_b + beta  (mean(I_g) - mean(I_b)) (1 - I_b) I_g

    on values in [0, 1], then clips to [0, 1]. The green channel is unchanged. When a
    channel is brighter on average than green, its term is negative and the channel
    is reduced (a red or blue cast is compensated the same way).

    Parameters
    ----------
    image : ndarray, shape (H, W, 3)
        RGB image, uint8 (0-255) or float32 (0-1).
    alpha : float, optional
        Red weight, in ``COMPENSATION_LIMITS`` = [0, 5]; the article uses values in
        [1.8, 2.3] (``ALPHA_ARTICLE_RANGE``). 0 leaves red unchanged.
    beta : float, optional
        Blue weight, in [0, 5]; the article uses [1.3, 1.8] (``BETA_ARTICLE_RANGE``).

    Returns
    -------
    ndarray, float32, shape (H, W, 3)
        Compensated image in [0, 1] (always a new array).

    Raises
    ------
    ValueError
        Bad image (dtype, shape, NaN, range) or ``alpha``/``beta`` outside [0, 5].

    References
    ----------
    .. [1] C. O. Ancuti, C. Ancuti, C. De Vleeschouwer, P. Bekaert, "Color Balance and
           Fusion for Underwater Image Enhancement", IEEE Trans. Image Process. 27(1),
           379-393, 2018.
    """
    a = check_float_param("alpha", alpha, *COMPENSATION_LIMITS)
    b = check_float_param("beta", beta, *COMPENSATION_LIMITS)
    x = as_float_rgb(image, copy=True)
    return run_tiled(_compensate, x, a, b)


def _gray_world_gains(means_in: tuple[float, ...], max_gain: float, strength: float = 1.0
                      ) -> NDArray[np.float64] | None:
    means = np.array(means_in[:3])
    target = float(means.mean())
    if target <= 0.0:
        return None
    gains = np.minimum(target / np.maximum(means, 1e-12), max_gain)
    gains[means <= 0] = 1.0
    if strength != 1.0:
        gains = gains ** strength
    return gains


def _gray_world_u8(x8: NDArray[np.uint8], max_gain: float, strength: float = 1.0
                   ) -> NDArray[Any]:
    """Gray-world balance of a uint8 image in place, by a per-channel lookup table."""
    gains = _gray_world_gains(cv2.mean(x8), max_gain, strength)
    if gains is None:
        return x8
    lut = np.clip(np.rint(np.arange(256.0)[:, None] * gains[None, :]), 0, 255)
    return cv2.LUT(x8, lut.astype(np.uint8).reshape(256, 1, 3), dst=x8)


def _gray_world(x: NDArray[np.float32], max_gain: float, strength: float = 1.0
                ) -> NDArray[np.float32]:
    """Gray-world balance in place on a validated float32 image."""
    gains = _gray_world_gains(cv2.mean(x), max_gain, strength)
    if gains is None:
        return x
    cv2.multiply(x, (float(gains[0]), float(gains[1]), float(gains[2]), 0.0), dst=x)
    return clip01(x)


def gray_world(image: NDArray[Any], *, max_gain: float = 4.0, strength: float = 1.0
               ) -> NDArray[np.float32]:
    """Gray-world white balance: scale each channel so its mean equals the grey mean.

    Each channel ``c`` is multiplied by ``min(max_gain, mean(I) / mean(I_c))^strength``
    where ``mean(I)`` is the mean of the three channel means, then the image is clipped
    to [0, 1]. Ancuti et al. (2018) apply it (``strength`` 1) after the red
    compensation; a strength below 1 moves the channel means only part of the way.

    Parameters
    ----------
    image : ndarray, shape (H, W, 3)
        RGB image, uint8 or float32 in [0, 1].
    max_gain : float, optional
        Largest gain any channel receives, in [1, 100]. It keeps an almost empty
        channel (deep water red) from being amplified into noise.
    strength : float, optional
        Exponent of the gains, in [0, 1]: 1 (default) is the full gray world, 0 no
        change.

    Returns
    -------
    ndarray, float32, shape (H, W, 3)
        Balanced image in [0, 1] (a new array). A black image is returned unchanged.

    References
    ----------
    .. [1] G. Buchsbaum, "A spatial processor model for object colour perception",
           J. Franklin Inst. 310(1), 1-26, 1980.
    .. [2] C. O. Ancuti et al., "Color Balance and Fusion for Underwater Image
           Enhancement", IEEE Trans. Image Process. 27(1), 2018.
    """
    g = check_float_param("max_gain", max_gain, *GRAY_WORLD_GAIN_LIMITS)
    t = check_float_param("strength", strength, 0.0, 1.0)
    x = as_float_rgb(image, copy=True)
    return run_tiled(_gray_world, x, g, t)


def stretch_limits(hist: NDArray[Any], percent: float) -> tuple[int, int]:
    """The 8-bit levels ``(lo, hi)`` that leave ``percent`` % of a histogram's count below
    ``lo`` and above ``hi`` (at most); ``(0, 255)`` for ``percent == 0``.

    ``hist`` holds the counts of the 256 levels. ``lo`` is the smallest level with more
    than ``percent`` % of the pixels at or below it, ``hi`` the largest with more than
    ``percent`` % at or above it.
    """
    counts = np.asarray(hist, dtype=np.float64).ravel()
    if percent <= 0.0:
        return 0, 255
    cut = counts.sum() * percent / 100.0
    cdf = np.cumsum(counts)
    lo = int(np.searchsorted(cdf, cut, side="right"))
    rcdf = np.cumsum(counts[::-1])
    hi = 255 - int(np.searchsorted(rcdf, cut, side="right"))
    return min(lo, 255), max(hi, 0)


def _cap_gain(lo: float, hi: float, max_gain: float) -> tuple[float, float]:
    """Widen ``[lo, hi]`` so that ``255 / (hi - lo) <= max_gain`` and its middle keeps
    its level (a channel with almost no range, i.e. mostly noise, is not stretched into
    noise). A constant channel (``hi <= lo``) stays as it is (identity)."""
    width = 255.0 / max_gain
    if hi <= lo or hi - lo >= width:
        return lo, hi
    mid = 0.5 * (lo + hi)
    start = mid * (1.0 - 1.0 / max_gain)  # maps mid to itself: (mid - start) max_gain = mid
    return start, start + width


def _channel_limits_u8(x8: NDArray[np.uint8], percent: float, max_gain: float
                       ) -> list[tuple[float, float]]:
    return [_cap_gain(*stretch_limits(cv2.calcHist([x8], [c], None, [256], [0, 256]), percent),
                      max_gain) for c in range(3)]


#: Levels (shares of the pixels) at which :func:`stretch_channels` with
#: ``no_inversion=True`` checks that it does not turn the image's tones past neutral.
NO_INVERSION_QUANTILES: tuple[float, ...] = (0.25, 0.5, 0.75)


def _stretch_maps(hists: list[NDArray[Any]], percent: float, max_gain: float,
                  no_inversion: bool) -> tuple[list[float], list[float]]:
    """Per-channel ``(scale, offset)`` in 0-255 units of the stretch (``v -> s v + o``).

    With ``no_inversion`` the per-channel maps are blended with the shared map of the
    joint range ``[min lo_c, max hi_c]`` (which keeps every hue) by the largest weight
    ``lam`` in [0, 1] for which, at each level of :data:`NO_INVERSION_QUANTILES`, the
    colour made of the three channels' quantiles keeps a non-negative component along
    its own cast: the stretch may bring the image's tones to neutral, never past it.
    """
    lims = [_cap_gain(*stretch_limits(h, percent), max_gain) for h in hists]
    scale, offset = [1.0, 1.0, 1.0], [0.0, 0.0, 0.0]
    for c, (lo, hi) in enumerate(lims):
        if hi > lo:
            scale[c] = 255.0 / (hi - lo)
            offset[c] = -lo * scale[c]
    if not no_inversion:
        return scale, offset
    lo_s = min(lo for lo, hi in lims if hi > lo) if any(hi > lo for lo, hi in lims) else 0.0
    hi_s = max(hi for lo, hi in lims if hi > lo) if any(hi > lo for lo, hi in lims) else 255.0
    if hi_s <= lo_s:
        return scale, offset
    s_sh = 255.0 / (hi_s - lo_s)
    lam = 1.0
    for c0 in _quartile_colours(hists):
        d0 = c0 - c0.mean()
        if not np.any(np.abs(d0) > 0.5):
            continue  # neutral at this level: nothing to invert
        own = np.array([scale[c] * c0[c] + offset[c] for c in range(3)])
        shared = s_sh * (c0 - lo_s)
        b = float((own - own.mean()) @ d0)  # the channel stretch's cast along d0
        a = float((shared - shared.mean()) @ d0)  # > 0: the shared map keeps the cast
        if b < 0.0:
            lam = min(lam, a / (a - b) if a > 0.0 else 0.0)
    if lam < 1.0:
        for c in range(3):
            scale[c] = (1.0 - lam) * s_sh + lam * scale[c]
            offset[c] = (1.0 - lam) * (-lo_s * s_sh) + lam * offset[c]
    return scale, offset


def _quartile_colours(hists: list[NDArray[Any]]) -> list[NDArray[np.float64]]:
    """The colours made of the three channels' levels at :data:`NO_INVERSION_QUANTILES`."""
    cdfs = [np.cumsum(np.asarray(h, np.float64)) for h in hists]
    n = float(cdfs[0][-1])
    return [np.array([float(np.searchsorted(cdf, q * n)) for cdf in cdfs])
            for q in NO_INVERSION_QUANTILES]


def _affine_lut(scale: float, offset: float) -> NDArray[np.uint8]:
    """The 8-bit table of ``scale v + offset``, rounded and clipped."""
    return np.clip(np.rint(np.arange(256.0) * scale + offset), 0, 255).astype(np.uint8)


def _stretch_lut(lo: float, hi: float) -> NDArray[np.uint8]:
    """The 8-bit table of ``255 (v - lo) / (hi - lo)``, rounded and clipped (identity if
    ``hi <= lo``)."""
    v = np.arange(256.0)
    if hi <= lo:
        return v.astype(np.uint8)
    return np.clip(np.rint((v - lo) * (255.0 / (hi - lo))), 0, 255).astype(np.uint8)


def _hists_u8(x8: NDArray[np.uint8]) -> list[NDArray[Any]]:
    return [cv2.calcHist([x8], [c], None, [256], [0, 256]).ravel() for c in range(3)]


def _stretch_channels_u8(x8: NDArray[np.uint8], percent: float, max_gain: float = 6.0,
                         dst: NDArray[np.uint8] | None = None, no_inversion: bool = False
                         ) -> NDArray[Any]:
    """:func:`stretch_channels` of a uint8 image by one lookup per channel (into ``dst``)."""
    scale, offset = _stretch_maps(_hists_u8(x8), percent, max_gain, no_inversion)
    lut = np.stack([_affine_lut(scale[c], offset[c]) for c in range(3)], axis=1)
    return cv2.LUT(x8, lut.reshape(256, 1, 3), dst=dst)


def _stretch_channels(x: NDArray[np.float32], percent: float, max_gain: float = 6.0,
                      no_inversion: bool = False) -> NDArray[np.float32]:
    """:func:`stretch_channels` in place on a validated float32 image.

    The limits come from the histogram of the image rounded to 8 bits, as in the 8-bit
    path; the map itself is applied to the float values.
    """
    x8: NDArray[Any] = cv2.convertScaleAbs(x, alpha=255.0)
    scale, offset = _stretch_maps(_hists_u8(x8), percent, max_gain, no_inversion)
    cv2.multiply(x, (*scale, 1.0), dst=x)
    cv2.add(x, (*(o / 255.0 for o in offset), 0.0), dst=x)
    return clip01(x)


def stretch_channels(image: NDArray[Any], *, percent: float = 0.5, max_gain: float = 6.0,
                     no_inversion: bool = False) -> NDArray[np.float32]:
    """Per-channel percentile stretch ("simple colour balance").

    Each channel is mapped linearly so that its level ``lo`` goes to 0 and ``hi`` to 1,
    where at most ``percent`` % of the channel's pixels lie below ``lo`` and at most
    ``percent`` % above ``hi`` (those are saturated). The limits are found on the
    image's 8-bit histogram (:func:`stretch_limits`). The gain ``255 / (hi - lo)`` is
    at most ``max_gain`` (the range is widened about its middle if needed), so a channel
    that holds little more than noise is not stretched into noise; a constant channel
    is left unchanged. Ancuti et al. (2018) name this white balance among the ones their
    fusion works with; it removes a cast and stretches the contrast in one step.

    Parameters
    ----------
    image : ndarray, shape (H, W, 3)
        RGB image, uint8 or float32 in [0, 1].
    percent : float, optional
        Share saturated at each end of each channel, in [0, 25] per cent; 0 maps the
        full range (no change).
    max_gain : float, optional
        Largest gain, in [1, 255]; default 6 (the 30 sample photos need at most 5.7
        after Eq. 2 at alpha 1).
    no_inversion : bool, optional
        Cap the correction by the image's own evidence: the per-channel maps are
        blended with the one shared map of the joint range (which keeps every hue) as
        far as needed for the colour of the channels' quartiles and median
        (:data:`NO_INVERSION_QUANTILES`) not to be pushed past neutral, i.e. a green
        veil may become grey but not magenta. A channel with almost no signal of its
        own (red in green water) otherwise gets the largest gain and overshoots.
        Default False (the plain per-channel stretch).

    Returns
    -------
    ndarray, float32, shape (H, W, 3)
        Stretched image in [0, 1] (a new array).

    References
    ----------
    .. [1] N. Limare, J.-L. Lisani, J.-M. Morel, A. B. Petro, C. Sbert, "Simplest Color
           Balance", Image Processing On Line 1, 297-315, 2011.
    .. [2] C. O. Ancuti et al., "Color Balance and Fusion for Underwater Image
           Enhancement", IEEE Trans. Image Process. 27(1), 2018.
    """
    pct = check_float_param("percent", percent, *STRETCH_PERCENT_LIMITS)
    g = check_float_param("max_gain", max_gain, *STRETCH_GAIN_LIMITS)
    if not isinstance(no_inversion, bool | np.bool_):
        raise ValueError(f"no_inversion must be true or false, got {no_inversion!r}")
    x = as_float_rgb(image, copy=True)
    return run_tiled(_stretch_channels, x, pct, g, bool(no_inversion))


def auto_gray_world_strength(hists: list[NDArray[Any]], percent: float = 1.0) -> float:
    """The gray-world strength an image's own contrast calls for: ``1 - c``.

    ``c`` is the mean over the three channels of the range between the levels below
    and above which ``percent`` % of the pixels lie (:func:`stretch_limits`), over 255,
    computed on the 8-bit histograms ``hists`` of the (compensated) image. A murky,
    veiled image (small range: the veil's colour is most of every pixel's colour) gets
    nearly the full gray world; a clear, contrasted one (objects lit across the range)
    keeps most of its colours. In [0, 1].
    """
    ranges = []
    for h in hists:
        lo, hi = stretch_limits(h, percent)
        ranges.append(max(hi - lo, 0))
    return float(np.clip(1.0 - float(np.mean(ranges)) / 255.0, 0.0, 1.0))


def _balance_lut_u8(x8: NDArray[np.uint8], stretch_percent: float, gray_world: bool,
                    max_gain: float, strength: float, stretch_max_gain: float = 6.0,
                    no_inversion: bool = False, auto_percent: float | None = None
                    ) -> NDArray[np.uint8] | None:
    return _balance(_hists_u8(x8), stretch_percent, gray_world, max_gain, strength,
                    stretch_max_gain, no_inversion, auto_percent)[0]


def _balance(hists: list[NDArray[Any]], stretch_percent: float, gray_world: bool,
             max_gain: float, strength: float, stretch_max_gain: float = 6.0,
             no_inversion: bool = False, auto_percent: float | None = None
             ) -> tuple[NDArray[np.uint8] | None, list[float], list[float],
                        NDArray[np.float64] | None]:
    """The stretch and gray world of a compensated image from its 8-bit histograms.

    Returns ``(lut, scale, offset, gains)``: the (256, 3) table doing
    :func:`stretch_channels` then :func:`gray_world` (exactly the two lookups of
    ``_stretch_channels_u8`` and ``_gray_world_u8`` one after the other: the gray-world
    means of the stretched image come from the histograms through the stretch table,
    and the gains are applied to the table's rounded values), the stretch's per-channel
    ``scale v + offset`` (0-255 units) and the gray-world gains (None: none). With
    ``auto_percent`` the gray-world strength is :func:`auto_gray_world_strength`
    (``strength`` is then unused); with ``no_inversion`` the stretch is capped
    (:func:`_stretch_maps`; the gray-world gains are not: capping them too cost 0.4
    CIEDE2000 on the ``tune`` photos, whose murkiest want the full gray world).
    ``lut`` is None if both steps are off.
    """
    if stretch_percent <= 0.0 and not gray_world:
        return None, [1.0] * 3, [0.0] * 3, None
    lut = np.empty((256, 3), np.uint8)
    scale, offset = _stretch_maps(hists, stretch_percent, stretch_max_gain,
                                  no_inversion and stretch_percent > 0.0)
    for c in range(3):
        lut[:, c] = _affine_lut(scale[c], offset[c])
    gains = None
    if gray_world:
        if auto_percent is not None:
            strength = auto_gray_world_strength(hists, auto_percent)
        n = float(hists[0].sum())
        means = tuple(float(np.dot(hists[c], lut[:, c])) / n for c in range(3))
        gains = _gray_world_gains(means, max_gain, strength)
        if gains is not None:
            lut = np.clip(np.rint(lut * gains[None, :]), 0, 255).astype(np.uint8)
    return lut, scale, offset, gains
