"""The article's optical enhancement pipeline (Sec. 2.2), composed from its steps."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from sonoptic._work import scratch
from sonoptic.optical._image import (
    MIN_SIDE,
    as_float_rgb,
    check_float_param,
    check_int_param,
    check_rgb_shape,
    clip01,
    from_float,
    luma_u8,
    run_tiled,
)
from sonoptic.optical.color import (
    COMPENSATION_LIMITS,
    GRAY_WORLD_GAIN_LIMITS,
    STRETCH_GAIN_LIMITS,
    STRETCH_PERCENT_LIMITS,
    _balance,
    _balance_lut_u8,
    _compensate,
    _compensate_u8,
    _gray_world,
    _stretch_channels,
    _stretch_lut,
    stretch_limits,
)
from sonoptic.optical.contrast import (
    CLIP_LIMIT_LIMITS,
    CONTRAST_GAMMA_LIMITS,
    DETAIL_NORMALIZATIONS,
    SIGMA_LIMITS,
    UNSHARP_GAMMA_LIMITS,
    _clahe_luminance,
    _clahe_u8_luma,
    _gamma_float,
    _gamma_lut,
    _normalized_unsharp,
    _normalized_unsharp_u8,
    _unsharp,
    _unsharp_u8,
    check_tile_grid,
)
from sonoptic.optical.fusion import (
    PYRAMID_LEVEL_LIMITS,
    _aggregate_weight,
    _aggregate_weight_u8,
    _fuse_naive,
    _fuse_two_multiscale,
    _fuse_two_multiscale_u8,
    _fuse_two_naive_u8,
    _normalize_pair,
    _normalize_weights,
    _normalized_weight_u8,
)

__all__ = [
    "CONTRAST_MODES",
    "ENHANCE_PRESETS",
    "FUSION_MODES",
    "SHARPEN_MODES",
    "EnhanceParams",
    "enhance",
    "enhance_stages",
]

#: Values of :attr:`EnhanceParams.fusion`.
FUSION_MODES: tuple[str, ...] = ("multiscale", "naive")
#: Values of :attr:`EnhanceParams.sharpen`.
SHARPEN_MODES: tuple[str, ...] = ("eq4", "normalized")
#: Values of :attr:`EnhanceParams.contrast`.
CONTRAST_MODES: tuple[str, ...] = ("gamma", "clahe")


@dataclass(frozen=True)
class EnhanceParams:
    """Validated parameters of :func:`enhance`; the defaults are sonoptic's default preset.

    Every value of the optical enhancement lives here. Named presets are instances of
    this class (:data:`ENHANCE_PRESETS`, :meth:`preset`): ``"default"`` (=
    ``EnhanceParams()``) and ``"article"``, the literal reading of the article's Eq. 2-5.

    Parameters
    ----------
    alpha : float
        Red compensation weight of Eq. 2, in [0, 5]; default 1.0, Ancuti et al.'s
        (2018) value (the article's range is [1.8, 2.3]; ``article`` uses 1.8).
    beta : float
        Blue compensation weight of Eq. 3, in [0, 5]; default 0.0 (Ancuti 2018
        compensates red only; ``article`` uses 1.3, the low end of [1.3, 1.8]).
    stretch_percent : float
        White balance by a per-channel percentile stretch ("simple colour balance",
        :func:`~sonoptic.optical.stretch_channels`) after the compensation: the
        share, in per cent in [0, 25], saturated at each end of each channel; 0 is off.
        Default 0.5 (``article``: 0).
    stretch_max_gain : float
        Largest gain of that stretch, in [1, 255]; default 6 (the 30 sample photos need
        at most 5.7, so it changes none of them; it keeps a flat, noisy scene from being
        stretched into noise).
    stretch_no_inversion : bool
        Cap the stretch by the image's own evidence: its per-channel maps are blended
        with the one shared map of the joint range as far as needed for the colours of
        the channels' quartiles and median not to be pushed past neutral
        (:func:`~sonoptic.optical.stretch_channels` ``no_inversion``). Default True
        (``article``: False). Without it a nearly uniform green veil (the simulated
        tank water) turns magenta: red, with almost no signal of its own, gets the
        largest gain.
    gray_world : bool
        Apply a gray-world balance after the compensation and the stretch. Default
        True (``article``: False).
    gray_world_max_gain : float
        Largest per-channel gray-world gain, in [1, 100]; default 4.0.
    gray_world_strength : float
        Exponent of the gray-world gains, in [0, 1] (1 is Ancuti's full gray world),
        used when ``gray_world_auto`` is False; 0.3 (the best fixed value on ``tune``,
        see Notes).
    gray_world_auto : bool
        Take the exponent from the image itself: ``1 - c``, ``c`` the mean over the
        channels of the compensated image's range between its
        ``gray_world_contrast_percent`` and ``100 - gray_world_contrast_percent``
        percentiles, over 255 (:func:`~sonoptic.optical.color.auto_gray_world_strength`):
        a murky, veiled photo (small range) gets nearly the full gray world, a clear,
        contrasted one keeps most of its colours. Default True (``article``: False).
    gray_world_contrast_percent : float
        The percentile of that contrast, in per cent, [0, 25]; default 1 (the same 1 %
        as UCIQE's luminance contrast; not tuned).
    contrast : {"gamma", "clahe"}
        The first (global contrast) input: the balanced image to the power
        ``contrast_gamma`` (Ancuti 2018; default) or CLAHE on its luma (the article).
    contrast_gamma : float
        Exponent of the "gamma" input, in [0.1, 10]; default 1.2 (Ancuti 2018).
    clahe_clip_limit : float
        CLAHE clip limit (OpenCV convention: multiples of a tile's mean bin count), in
        [0, 100], for ``contrast="clahe"``; 20.0 (the ``article`` value, chosen by the
        sweep described in the Notes of the previous sessions; the article gives none).
    clahe_tile_grid : (int, int)
        CLAHE tiles (columns, rows), each in [1, 256]; (2, 2).
    sharpen : {"normalized", "eq4"}
        Second (detail) input: Ancuti's normalized unsharp mask
        ``(I + N{D}) / 2`` (default) or the article's Eq. 4 ``I + gamma D``, with the
        detail ``D = G_d * I - G_sigma * I`` (``G_d`` the identity when
        ``denoise_sigma`` is 0).
    unsharp_gamma : float
        Gain gamma of Eq. 4, in [0, 20]; 3.0 (unused by "normalized").
    unsharp_sigma : float
        Gaussian standard deviation ``sigma`` of the detail in pixels, in [0, 100];
        default 5.0 (``article``: 3.0).
    denoise_sigma : float
        Gaussian ``d`` smoothing the finest scale out of the detail before it is
        amplified (denoising before sharpening), pixels in [0, 100]; default 1.0, 0 is
        off (``article``: 0).
    detail_normalization : {"symmetric", "minmax"}
        The ``N`` of the normalized unsharp mask: ``"symmetric"`` (default) maps zero
        detail to 0.5 in every channel and the largest ``|detail|`` to 0 or 1, so flat
        water gets no tint; ``"minmax"`` is Ancuti's min-to-0, max-to-1 stretch per
        channel, which gives flat regions a different offset per channel when the
        detail is lopsided (a bright rim, the surface).
    saliency : bool
        Add the frequency-tuned saliency weight (Ancuti); default False.
    weight_regularization : float
        ``delta`` of the weight normalization ``(W_k + delta) / (sum W + K delta)``,
        in [0, 10]; default 0.1 (Ancuti 2018).
    fusion : {"multiscale", "naive"}
        Eq. 5 over a Laplacian pyramid of the inputs and a Gaussian pyramid of the
        weights (default) or per pixel ("naive", shows halos).
    pyramid_levels : int
        Number of pyramid levels, in [1, 16]; default 3 (Ancuti 2018's public code;
        ``article``: 6). Small images use fewer (see
        :func:`~sonoptic.optical.fusion.effective_levels`).
    output_stretch_percent : float
        Final auto-levels of the fused image: one linear map of all three channels
        (hue kept) that takes the luma level below which this share of the pixels lies
        to 0 and the one above which the same share lies to 255; in per cent, [0, 25].
        Default 0.1 (``article``: 0, off).
    output_tail_percent : float
        Tails of the final image, in per cent, [0, 25]: the pixels whose luma is among
        the darkest ``q`` % are scaled to black and the brightest ``q`` % blended to
        white, with linear ramps over the next ``q`` % on each side; the other pixels
        are unchanged. Default 0.5 (``article``: 0, off). UCIQE's luminance contrast
        reads the top and bottom 1 %; see Notes for what it costs.

    Raises
    ------
    ValueError
        A value of the wrong type or outside its range; the message names the field.

    Notes
    -----
    **How the default was chosen.** The 30 photographs of ``data/optical/images`` were
    split once, before any choice, into two halves of 15 (per source, sorted by
    number, alternate photos; ``benchmarks/enhance_quality.py: split``): ``tune`` =
    EUVP 2, 5, 15, 19; LSUI 25, 35, 53, 62, 81, 94, 467, 492; SUIM d_r_47_, n_l_52_,
    w_r_147_; ``test`` = the other 15; 12 of each half have a reference. The method is
    Ancuti et al.'s (2018) family: red compensation (alpha 1, no blue), a white
    balance, a gamma input and a normalized unsharp-mask input, Laplacian + saturation
    weights and a pyramid. The first session chose, on ``tune`` (one value at a time
    around that reading, then a few joint changes): the 0.5 % per-channel stretch
    (over gray world alone, 1 % or 2 %), ``unsharp_sigma`` 5, ``contrast_gamma`` 1.2,
    3 levels, ``denoise_sigma`` 1 (denoising before sharpening: +0.3 dB, -0.3
    CIEDE2000), a global gamma rather than CLAHE as the first input (no local gain in
    flat water), ``output_stretch_percent`` 0.1, no saliency. Its fixed gray-world
    strength 0.15 had been picked after seeing ``test``; ``test`` then gave CIEDE2000
    12.8 against ``tune``'s 10.9.

    The second session replaced the fixed constants of the colour step by
    image-adaptive ones, chosen on ``tune`` only (``docs/enhancement.md`` lists every
    variant with its ``tune`` score):

    * ``stretch_no_inversion`` (no free value): a per-channel stretch turns a nearly
      uniform green veil magenta; capping it so the quartile colours go to neutral and
      not past fixes the simulated tank water and costs ``tune`` 0.05 CIEDE2000 and
      0.1 dB (checking the median only, or nine levels, was no better);
    * ``detail_normalization="symmetric"`` (no free value): flat water had a tint from
      Ancuti's min-max N; on ``tune`` SSIM +0.005, PSNR +0.06 dB;
    * ``gray_world_auto`` (no free value): the gray world suits murky, veiled photos
      and harms clear ones, and the image's own 1-99 % channel range says which; on
      ``tune`` it gave CIEDE2000 10.08 against 10.46 for the best fixed strength (0.3),
      and better than ``k (1 - c)`` (k 0.75: 10.26) and ``(1 - c)^2`` (10.53) and
      about as good as k 1.25 / 1.5 (9.98 / 9.95, but fewer UCIQE rises);
    * ``output_tail_percent`` 0.5: UCIQE's luminance contrast, for the UCIQE target;
      on ``tune`` one more UCIQE rise (13 of 15) at PSNR -0.07 dB; 0.75, 1 and 1.5 %
      give the same 13 at -0.14, -0.23 and -0.45 dB, so the smallest was taken;
    * the other values were re-checked one at a time on ``tune`` with the cap and the
      symmetric detail in place (each within 0.05 CIEDE2000 of the optimum) and left
      as they were.

    Measured with these defaults (``benchmarks/enhance_quality.py``), PSNR / SSIM /
    CIEDE2000: ``tune`` 23.31 / 0.862 / 10.08, ``test`` 21.29 / 0.856 / 11.08, all 24
    pairs 22.30 / 0.859 / 10.58 (raw 15.10 / 0.746 / 21.7, ``article`` 16.24 / 0.699
    / 17.4, the public Ancuti-2018 code 21.12 / 0.850 / 11.95); on the 30 photos UIQM
    2.126, UCIQE 0.413, UCIQE raised on 23 (the issue asks 25: the references of
    lsui_467/482/494 themselves score below their raw photos; 1 % tails give 24 and
    tails plus a 5 % chroma gain 25, but that takes ``test`` to 21.15 dB). The tables
    are in ``docs/enhancement.md``.
    """

    alpha: float = 1.0
    beta: float = 0.0
    gray_world: bool = True
    gray_world_max_gain: float = 4.0
    gray_world_strength: float = 0.3
    gray_world_auto: bool = True
    gray_world_contrast_percent: float = 1.0
    stretch_percent: float = 0.5
    stretch_max_gain: float = 6.0
    stretch_no_inversion: bool = True
    contrast: Literal["gamma", "clahe"] = "gamma"
    contrast_gamma: float = 1.2
    clahe_clip_limit: float = 20.0
    clahe_tile_grid: tuple[int, int] = field(default=(2, 2))
    sharpen: Literal["eq4", "normalized"] = "normalized"
    unsharp_gamma: float = 3.0
    unsharp_sigma: float = 5.0
    denoise_sigma: float = 1.0
    detail_normalization: Literal["symmetric", "minmax"] = "symmetric"
    saliency: bool = False
    weight_regularization: float = 0.1
    fusion: Literal["multiscale", "naive"] = "multiscale"
    pyramid_levels: int = 3
    output_stretch_percent: float = 0.1
    output_tail_percent: float = 0.5

    def __post_init__(self) -> None:
        setf = object.__setattr__
        setf(self, "alpha", check_float_param("alpha", self.alpha, *COMPENSATION_LIMITS))
        setf(self, "beta", check_float_param("beta", self.beta, *COMPENSATION_LIMITS))
        setf(self, "gray_world", _check_bool("gray_world", self.gray_world))
        setf(self, "gray_world_auto", _check_bool("gray_world_auto", self.gray_world_auto))
        setf(self, "stretch_no_inversion",
             _check_bool("stretch_no_inversion", self.stretch_no_inversion))
        setf(self, "detail_normalization",
             _check_choice("detail_normalization", self.detail_normalization,
                           DETAIL_NORMALIZATIONS))
        setf(
            self,
            "gray_world_max_gain",
            check_float_param("gray_world_max_gain", self.gray_world_max_gain,
                              *GRAY_WORLD_GAIN_LIMITS),
        )
        setf(self, "gray_world_strength",
             check_float_param("gray_world_strength", self.gray_world_strength, 0.0, 1.0))
        for name in ("stretch_percent", "output_stretch_percent", "output_tail_percent",
                     "gray_world_contrast_percent"):
            setf(self, name, check_float_param(name, getattr(self, name),
                                               *STRETCH_PERCENT_LIMITS))
        setf(self, "stretch_max_gain",
             check_float_param("stretch_max_gain", self.stretch_max_gain, *STRETCH_GAIN_LIMITS))
        setf(self, "contrast", _check_choice("contrast", self.contrast, CONTRAST_MODES))
        setf(self, "contrast_gamma",
             check_float_param("contrast_gamma", self.contrast_gamma, *CONTRAST_GAMMA_LIMITS))
        setf(
            self,
            "clahe_clip_limit",
            check_float_param("clahe_clip_limit", self.clahe_clip_limit, *CLIP_LIMIT_LIMITS),
        )
        setf(self, "clahe_tile_grid", check_tile_grid(self.clahe_tile_grid))
        setf(self, "sharpen", _check_choice("sharpen", self.sharpen, SHARPEN_MODES))
        setf(
            self,
            "unsharp_gamma",
            check_float_param("unsharp_gamma", self.unsharp_gamma, *UNSHARP_GAMMA_LIMITS),
        )
        for name in ("unsharp_sigma", "denoise_sigma"):
            setf(self, name, check_float_param(name, getattr(self, name), *SIGMA_LIMITS))
        setf(self, "saliency", _check_bool("saliency", self.saliency))
        setf(
            self,
            "weight_regularization",
            check_float_param("weight_regularization", self.weight_regularization, 0.0, 10.0),
        )
        setf(self, "fusion", _check_choice("fusion", self.fusion, FUSION_MODES))
        setf(
            self,
            "pyramid_levels",
            check_int_param("pyramid_levels", self.pyramid_levels, *PYRAMID_LEVEL_LIMITS),
        )

    @classmethod
    def preset(cls, name: str) -> EnhanceParams:
        """The named preset of :data:`ENHANCE_PRESETS` (``"default"`` or ``"article"``)."""
        if not isinstance(name, str) or name not in ENHANCE_PRESETS:
            raise ValueError(
                f"unknown optical enhancement preset {name!r}; expected one of "
                f"{sorted(ENHANCE_PRESETS)}"
            )
        return ENHANCE_PRESETS[name]

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> EnhanceParams:
        """Build from a mapping (e.g. parsed YAML/JSON); unknown keys raise ValueError.

        A key ``preset`` names the preset the other keys change (default ``"default"``).
        """
        if not isinstance(values, Mapping):
            raise ValueError(
                f"optical parameters must be a mapping of names to values, got "
                f"{type(values).__name__}"
            )
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names - {"preset"})
        if unknown:
            raise ValueError(
                f"unknown optical enhancement parameter(s) {unknown}; expected some of "
                f"{sorted(names)}"
            )
        kw = dict(values)
        if isinstance(kw.get("clahe_tile_grid"), list):
            kw["clahe_tile_grid"] = tuple(kw["clahe_tile_grid"])
        base = cls.preset(kw.pop("preset")) if "preset" in kw else cls()
        return base.replace(**kw) if kw else base

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON/YAML-friendly values (tile grid as a list)."""
        d = dataclasses.asdict(self)
        d["clahe_tile_grid"] = list(self.clahe_tile_grid)
        return d

    def replace(self, **changes: Any) -> EnhanceParams:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


def _check_bool(name: str, value: Any) -> bool:
    if isinstance(value, bool | np.bool_):
        return bool(value)
    raise ValueError(f"{name} must be true or false, got {value!r}")


def _check_choice(name: str, value: Any, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise ValueError(f"{name} must be one of {list(choices)}, got {value!r}")
    return str(value)


#: Named presets. ``"default"`` is ``EnhanceParams()``; ``"article"`` is the literal
#: reading of the article's Eq. 2-5 that sonoptic shipped as its default before:
#: alpha 1.8 and beta 1.3 (the low ends of the article's ranges), no white balance
#: beyond Eq. 2-3, CLAHE clip 20 on 2x2 tiles, Eq. 4 with gamma 3 and sigma 3, a
#: 6-level pyramid, no final stretch. The reproduction of the article's tables uses it.
ENHANCE_PRESETS: dict[str, EnhanceParams] = {
    "default": EnhanceParams(),
    "article": EnhanceParams(
        alpha=1.8, beta=1.3, gray_world=False, gray_world_strength=1.0,
        gray_world_auto=False, output_tail_percent=0.0,
        stretch_percent=0.0, stretch_no_inversion=False, contrast="clahe",
        clahe_clip_limit=20.0, detail_normalization="minmax",
        clahe_tile_grid=(2, 2), sharpen="eq4", unsharp_gamma=3.0, unsharp_sigma=3.0,
        denoise_sigma=0.0, pyramid_levels=6, output_stretch_percent=0.0,
    ),
}


def _resolve(params: EnhanceParams | Mapping[str, Any] | None, overrides: dict[str, Any],
             preset: str | None = None) -> EnhanceParams:
    if preset is not None:
        if params is not None:
            raise ValueError(
                f"give either params or preset={preset!r}, not both (change a preset's "
                "values with keyword overrides)"
            )
        p = EnhanceParams.preset(preset)
    elif params is None:
        p = EnhanceParams()
    elif isinstance(params, EnhanceParams):
        p = params
    elif isinstance(params, Mapping):
        p = EnhanceParams.from_mapping(params)
    else:
        raise ValueError(
            f"params must be an EnhanceParams, a mapping or None, got {type(params).__name__}"
        )
    return p.replace(**overrides) if overrides else p


def _output_limits(y8: NDArray[np.uint8], percent: float) -> tuple[int, int]:
    return stretch_limits(cv2.calcHist([y8], [0], None, [256], [0, 256]), percent)


def _tail_maps(hist: NDArray[Any], percent: float
               ) -> tuple[int, int, NDArray[np.float32], NDArray[np.float32]] | None:
    """Per-luma-level ``(A, B)`` of the tail step ``v -> A(Y) v + B(Y)`` (0-255 units).

    With ``a1``/``b1`` the luma levels below/above which ``percent`` % of the pixels
    lie and ``a2``/``b2`` those for twice that share: a pixel whose luma is at most
    ``a1`` becomes black and one at least ``b1`` white; in between the scale to black
    (``a1 .. a2``) and the blend to white (``b2 .. b1``) ramp linearly, and pixels with
    luma in ``[a2, b2]`` are unchanged. ``hist`` holds the counts of the 256 luma
    levels. Returns ``(a2, b2, A, B)``, or None when the histogram is too narrow to
    have tails.
    """
    a1, b1 = stretch_limits(hist, percent)
    a2, b2 = stretch_limits(hist, 2.0 * percent)
    if not (a1 < a2 <= b2 < b1):
        return None
    v = np.arange(256.0)
    dark = np.clip((v - a1) / (a2 - a1), 0.0, 1.0)
    white = np.clip((v - b2) / (b1 - b2), 0.0, 1.0)
    return a2, b2, (dark * (1.0 - white)).astype(np.float32), (255.0 * white).astype(np.float32)


def _output_tails(x: NDArray[Any], y8: NDArray[np.uint8], percent: float,
                  hist: NDArray[Any] | None = None,
                  levels: NDArray[np.uint8] | None = None) -> None:
    """:func:`_tail_maps` applied in place to the pixels in the tails of ``x`` (uint8
    0-255 or float32 0-1, (H, W, 3), C-contiguous) with 8-bit luma ``y8``.

    ``levels`` (a non-decreasing table) maps ``y8`` to the luma of ``x`` when ``x`` has
    been through a lookup since ``y8`` was taken, and ``hist`` is then the histogram of
    those mapped levels (both computed from ``y8`` when not given). Only the pixels in
    the tails (about ``4 percent`` %) are read and written; for 8-bit images through one
    (256, 256) table of ``round(A(Y) v + B(Y))``.
    """
    if levels is None:
        levels = np.arange(256, dtype=np.uint8)
    if hist is None:
        h0 = cv2.calcHist([y8], [0], None, [256], [0, 256]).ravel()
        hist = np.bincount(levels, weights=h0, minlength=256)
    maps = _tail_maps(hist, percent)
    if maps is None:
        return
    a2, b2, ta, tb = maps
    # 255 at the pixels in the tails (mapped luma outside [a2, b2]), found by OpenCV
    tail = np.where((levels < a2) | (levels > b2), 255, 0).astype(np.uint8)
    pts = cv2.findNonZero(cv2.LUT(y8, tail))
    if pts is None:
        return
    pts = pts.reshape(-1, 2)
    idx = pts[:, 1].astype(np.intp) * y8.shape[1] + pts[:, 0]
    if not x.flags.c_contiguous:
        raise ValueError("_output_tails needs a C-contiguous image")
    flat = x.reshape(-1, 3)  # a view
    yi = levels[np.take(y8.reshape(-1), idx)]
    px = np.take(flat, idx, axis=0)
    if x.dtype == np.uint8:
        table = np.clip(np.rint(ta[:, None] * np.arange(256.0, dtype=np.float32)[None, :]
                                + tb[:, None]), 0, 255).astype(np.uint8)
        flat[idx] = table[yi[:, None], px]
    else:
        flat[idx] = np.clip(px * ta[yi, None] + tb[yi, None] / 255.0, 0.0, 1.0)


def _output_stretch(x: NDArray[np.float32], percent: float) -> NDArray[np.float32]:
    """The final auto-levels in place on a float32 image (limits from its 8-bit luma)."""
    lo, hi = _output_limits(luma_u8_of_float(x), percent)
    if hi > lo:
        cv2.multiply(x, (255.0 / (hi - lo),) * 3 + (0.0,), dst=x)
        cv2.add(x, (-lo / (hi - lo),) * 3 + (0.0,), dst=x)
    return clip01(x)


def luma_u8_of_float(x: NDArray[np.float32]) -> NDArray[Any]:
    """OpenCV's 8-bit luma of a float32 image rounded to 8 bits."""
    return cv2.cvtColor(cv2.convertScaleAbs(x, alpha=255.0), cv2.COLOR_RGB2GRAY)


def _run(x: NDArray[np.float32], p: EnhanceParams, stages: dict[str, Any] | None
         ) -> NDArray[np.float32]:
    """The pipeline on a fresh float32 image ``x`` (overwritten; used as scratch).

    Three full-size RGB buffers are live at any time (``x``, the two inputs), which
    bounds the peak memory at about 3 x 12 bytes per pixel plus single-channel maps.
    The final stretch (if any) is applied by the caller (:func:`_finish`).
    """
    b1 = np.empty_like(x)
    b2 = np.empty_like(x)
    _compensate(x, p.alpha, p.beta, scratch=(b1, b2))
    if stages is not None:
        stages["compensated"] = x.copy()
    if p.stretch_no_inversion or (p.gray_world and p.gray_world_auto):
        # the 8-bit path's decisions (limits, caps, gains from the rounded image's
        # histograms), applied to the float values
        x8: NDArray[Any] = cv2.convertScaleAbs(x, alpha=255.0)
        _, scale, offset, gains = _balance(
            [cv2.calcHist([x8], [c], None, [256], [0, 256]).ravel() for c in range(3)],
            p.stretch_percent, p.gray_world, p.gray_world_max_gain, p.gray_world_strength,
            p.stretch_max_gain, p.stretch_no_inversion,
            p.gray_world_contrast_percent if p.gray_world_auto else None)
        cv2.multiply(x, (*scale, 1.0), dst=x)
        cv2.add(x, (*(o / 255.0 for o in offset), 0.0), dst=x)
        x = clip01(x)
        if gains is not None:
            cv2.multiply(x, (*(float(g) for g in gains), 1.0), dst=x)
            x = clip01(x)
    else:
        if p.stretch_percent > 0.0:
            _stretch_channels(x, p.stretch_percent, p.stretch_max_gain)
        if p.gray_world:
            _gray_world(x, p.gray_world_max_gain, p.gray_world_strength)
    if stages is not None:
        stages["balanced"] = x.copy()
    if p.contrast == "clahe":
        i1 = _clahe_luminance(x, p.clahe_clip_limit, p.clahe_tile_grid, out=b1)
    else:
        i1 = _gamma_float(x, p.contrast_gamma, out=b1)
    if p.sharpen == "eq4":
        i2 = _unsharp(x, p.unsharp_gamma, p.unsharp_sigma, out=b2, denoise_sigma=p.denoise_sigma)
    else:
        i2 = _normalized_unsharp(x, p.unsharp_sigma, out=b2, denoise_sigma=p.denoise_sigma,
                                 far_at_half=True, normalization=p.detail_normalization)
    scratch = x  # WB is no longer needed
    w1, w2 = _normalize_weights(
        [_aggregate_weight(i1, p.saliency, scratch), _aggregate_weight(i2, p.saliency, scratch)],
        p.weight_regularization,
    )
    if stages is not None:
        stages.update(clahe=i1.copy(), contrast=i1.copy(), sharpened=i2.copy(),
                      weight_clahe=w1.copy(), weight_sharpened=w2.copy())
    if p.fusion == "naive":
        return _fuse_naive([i1, i2], [w1, w2])
    del w2
    return _fuse_two_multiscale(i1, i2, w1, p.pyramid_levels, scratch)


def _finish(x: NDArray[np.float32], p: EnhanceParams) -> NDArray[np.float32]:
    """Clip the fused float image to [0, 1] and apply the final stretch (in place)."""
    x = clip01(x)
    if p.output_stretch_percent > 0.0:
        x = _output_stretch(x, p.output_stretch_percent)
    if p.output_tail_percent > 0.0:
        _output_tails(x, luma_u8_of_float(x), p.output_tail_percent)
    return x


def _run_float(x: NDArray[np.float32], p: EnhanceParams) -> NDArray[np.float32]:
    return _finish(_run(x, p, None), p)


def _second_input_u8(wb: NDArray[np.uint8], p: EnhanceParams) -> NDArray[np.uint8]:
    """The sharpened input of the 8-bit pipeline."""
    if p.sharpen == "normalized":
        return _normalized_unsharp_u8(wb, p.unsharp_sigma, p.denoise_sigma,
                                      p.detail_normalization)
    if p.denoise_sigma == 0.0:
        return _unsharp_u8(wb, p.unsharp_gamma, p.unsharp_sigma)
    wbf: NDArray[Any] = cv2.multiply(wb, 1.0, scale=1.0 / 255.0, dtype=cv2.CV_32F)
    return from_float(_unsharp(wbf, p.unsharp_gamma, p.unsharp_sigma,
                               denoise_sigma=p.denoise_sigma), np.dtype(np.uint8))


def _run_u8(x8: NDArray[np.uint8], p: EnhanceParams) -> NDArray[np.uint8]:
    """The pipeline on a uint8 image with 8-bit intermediates (see :func:`enhance`).

    Each step splits its rows over two threads for larger images (the compiled
    kernels), so the steps run one after the other: running the two inputs' chains
    side by side was slower, as each then had one core for its own two-thread steps.
    """
    wb = _compensate_u8(x8, p.alpha, p.beta)
    # stretch, gray world (and the gamma input) as lookups of the compensated image
    lut = _balance_lut_u8(wb, p.stretch_percent, p.gray_world, p.gray_world_max_gain,
                          p.gray_world_strength, p.stretch_max_gain,
                          p.stretch_no_inversion,
                          p.gray_world_contrast_percent if p.gray_world_auto else None)
    comp = wb
    if lut is not None:
        wb = cv2.LUT(comp, lut.reshape(256, 1, 3), dst=scratch("wb.bal", comp.shape, np.uint8))
    i1: NDArray[np.uint8]
    if p.contrast == "clahe":
        i1, y1 = _clahe_u8_luma(wb, p.clahe_clip_limit, p.clahe_tile_grid)
    else:
        g = _gamma_lut(p.contrast_gamma)
        glut = g[lut] if lut is not None else np.repeat(g[:, None], 3, axis=1)
        i1 = cv2.LUT(comp, glut.reshape(256, 1, 3),  # type: ignore[assignment]
                     dst=scratch("i1", comp.shape, np.uint8))
        y1 = luma_u8(i1, "i1.y")
    i2 = _second_input_u8(wb, p)
    y2 = luma_u8(i2, "i2.y")
    if p.saliency:
        w1 = _normalize_pair(_aggregate_weight_u8(i1, True, "w.a", y1),
                             _aggregate_weight_u8(i2, True, "w.b", y2),
                             p.weight_regularization)
    else:
        w1 = _normalized_weight_u8(i1, y1, i2, y2, p.weight_regularization)
    if p.fusion == "naive":
        out = _fuse_two_naive_u8(i1, i2, w1)
    else:
        out = _fuse_two_multiscale_u8(i1, i2, w1, p.pyramid_levels)
    if p.output_stretch_percent > 0.0 or p.output_tail_percent > 0.0:
        y = luma_u8(out, "out.y")
        h0: NDArray[Any] = cv2.calcHist([y], [0], None, [256], [0, 256]).ravel()
        hist: NDArray[Any] | None = h0
        if p.output_stretch_percent > 0.0:
            lo, hi = stretch_limits(h0, p.output_stretch_percent)
            if hi > lo:
                cv2.LUT(out, _stretch_lut(lo, hi), dst=out)
                if p.output_tail_percent > 0.0:
                    # exact: LUT(luma) is not the luma of pixels where a channel clips
                    y, hist = luma_u8(out, "out.y"), None
        if p.output_tail_percent > 0.0:
            _output_tails(out, y, p.output_tail_percent, hist)
    return out


def enhance(
    image: NDArray[Any],
    params: EnhanceParams | Mapping[str, Any] | None = None,
    *,
    preset: str | None = None,
    **overrides: Any,
) -> NDArray[Any]:
    """Enhance an underwater RGB photograph with the article's fusion pipeline.

    Steps (article Sec. 2.2, after Ancuti et al. 2018):

    1. colour compensation of red and blue from green (Eq. 2-3,
       :func:`~sonoptic.optical.compensate_color`), then optionally the per-channel
       stretch (:func:`~sonoptic.optical.stretch_channels`; by default capped so the
       image's quartile colours go to neutral, not past it) and a gray-world balance
       (:func:`~sonoptic.optical.gray_world`; by default as strong as the image is
       murky: ``1 -`` its 1-99 % contrast), giving ``WB``;
    2. two inputs: ``CLAHE{WB}`` on the luminance
       (:func:`~sonoptic.optical.clahe_luminance`) and the unsharp-masked ``UMP{WB}``
       (Eq. 4, :func:`~sonoptic.optical.unsharp_mask`, or the normalized form);
    3. weights from Laplacian contrast and saturation (optionally saliency),
       normalized to sum to 1 (:func:`~sonoptic.optical.fusion_weights`);
    4. fusion, Eq. 5: multi-scale (Laplacian pyramid of the inputs, Gaussian pyramid
       of the weights) by default, or per pixel;
    5. optionally auto-levels of the luma and the tails of the luma to black and white
       (``output_stretch_percent``, ``output_tail_percent``).

    The ``article`` preset is the literal reading of Eq. 2-5; the default and how it was
    chosen are described in :class:`EnhanceParams`.

    Parameters
    ----------
    image : ndarray, shape (H, W, 3)
        RGB image, uint8 (0-255) or float32 (0-1); any size from 1x1 up.
    params : EnhanceParams or mapping, optional
        Parameters; defaults are those of :class:`EnhanceParams`.
    **overrides
        Individual :class:`EnhanceParams` fields overriding ``params``.

    Returns
    -------
    ndarray, shape (H, W, 3)
        The enhanced image with the input's dtype: uint8 (rounded) for uint8 input,
        float32 in [0, 1] for float32 input. The input is not modified.

    Notes
    -----
    uint8 input is processed with 8-bit intermediates (the balanced image and the two
    inputs are rounded to uint8, the weights and the pyramid stay float32), which is
    several times cheaper in OpenCV. Each step matches its float version on the same
    8-bit values to one level, but CLAHE sees the luma of the rounded rather than the
    unrounded balanced image, and its tile histograms amplify that: against
    ``enhance(image / 255)`` the result differs by about 0.5 level on average and by
    several levels on a few per cent of the pixels. :func:`enhance_stages` always runs
    the float path. The 8-bit path's steps are compiled row loops
    (``sonoptic.optical._kernels``; the CLAHE is identical to OpenCV's) that split
    large images' rows over two threads; the pyramid fusion stores no full-size float
    colour level. Work buffers are kept per thread between calls (up to 192 MiB); call
    ``sonoptic.optical.release_work_buffers()`` to free them.

    Raises
    ------
    ValueError
        Bad image (dtype other than uint8/float32, shape not (H, W, 3), empty, NaN or
        float values outside [0, 1]) or a parameter outside its range.

    References
    ----------
    .. [1] C. O. Ancuti, C. Ancuti, C. De Vleeschouwer, P. Bekaert, "Color Balance and
           Fusion for Underwater Image Enhancement", IEEE Trans. Image Process. 27(1),
           379-393, 2018.
    .. [2] C. Ancuti, C. O. Ancuti, T. Haber, P. Bekaert, "Enhancing underwater images
           and videos by fusion", CVPR 2012.

    Examples
    --------
    >>> import numpy as np
    >>> img = np.full((4, 6, 3), (30, 120, 110), np.uint8)
    >>> out = enhance(img, fusion="naive")
    >>> out.shape, out.dtype
    ((4, 6, 3), dtype('uint8'))
    """
    p = _resolve(params, overrides, preset)
    if isinstance(image, np.ndarray) and image.dtype == np.uint8:
        check_rgb_shape(image)
        return run_tiled(_run_u8, np.ascontiguousarray(image), p)  # type: ignore[no-any-return]
    dtype = image.dtype if isinstance(image, np.ndarray) else None
    x = as_float_rgb(image, copy=True)
    out = run_tiled(_run_float, x, p)
    return from_float(out, np.dtype(dtype))


def enhance_stages(
    image: NDArray[Any],
    params: EnhanceParams | Mapping[str, Any] | None = None,
    *,
    preset: str | None = None,
    **overrides: Any,
) -> dict[str, NDArray[np.float32]]:
    """Run :func:`enhance` and return every intermediate, for inspection.

    Returns
    -------
    dict of str to ndarray (float32)
        ``"input"``, ``"compensated"`` (Eq. 2-3), ``"balanced"`` (after gray world
        and the channel stretch; equals ``"compensated"`` when both are off),
        ``"contrast"`` (the first input: gamma or CLAHE; also under its older name
        ``"clahe"``), ``"sharpened"``, ``"weight_clahe"``, ``"weight_sharpened"``
        (normalized, (H, W)), ``"naive"`` (per-pixel fusion), ``"multiscale"``
        (pyramid fusion), both after the final stretch, and ``"result"`` (the one
        selected by ``params.fusion``), all in [0, 1] except the weights.
    """
    p = _resolve(params, overrides, preset)
    x = as_float_rgb(image, copy=True)
    h, w = x.shape[:2]

    def run(xt: NDArray[np.float32]) -> dict[str, NDArray[np.float32]]:
        stages: dict[str, Any] = {"input": xt.copy()}
        # _run fuses the selected way; only the other fusion is computed here
        stages[p.fusion] = _finish(_run(xt, p, stages), p)
        i1, i2 = stages["clahe"], stages["sharpened"]
        w1, w2 = stages["weight_clahe"], stages["weight_sharpened"]
        if p.fusion == "multiscale":
            stages["naive"] = _finish(_fuse_naive([i1, i2], [w1, w2]), p)
        else:
            ms = _fuse_two_multiscale(i1.copy(), i2, w1.copy(), p.pyramid_levels)
            stages["multiscale"] = _finish(ms, p)
        return stages

    if min(h, w) < MIN_SIDE:  # see run_tiled
        x = np.ascontiguousarray(np.tile(x, (-(-MIN_SIDE // h), -(-MIN_SIDE // w), 1)))
    out = {k: np.ascontiguousarray(v[:h, :w]) for k, v in run(x).items()}
    out["result"] = out["naive"] if p.fusion == "naive" else out["multiscale"]
    return out
