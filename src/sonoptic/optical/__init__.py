"""Optical (camera) image enhancement: the article's Sec. 2.2 pipeline.

Every step is a public function taking an RGB image (uint8 0-255 or float32 0-1,
shape (H, W, 3)) and returning float32 in [0, 1]; :func:`enhance` composes them from an
:class:`EnhanceParams` and returns the input's dtype.

==============================  ======================================================
:func:`compensate_color`        red/blue compensation from green (article Eq. 2-3)
:func:`gray_world`              gray-world white balance (Ancuti 2018)
:func:`stretch_channels`        per-channel percentile stretch (simple colour balance)
:func:`clahe_luminance`         CLAHE on the luma only
:func:`unsharp_mask`            Eq. 4, ``I + gamma (I - G * I)``
:func:`normalized_unsharp_mask` Ancuti's ``(I + N{I - G * I}) / 2``
:func:`fusion_weights`          Laplacian contrast + saturation (+ saliency), sum to 1
:func:`fuse_naive`              per-pixel Eq. 5
:func:`fuse_multiscale`         pyramid Eq. 5 (Laplacian inputs, Gaussian weights)
:func:`enhance`                 the whole pipeline (presets: ``ENHANCE_PRESETS``)
==============================  ======================================================
"""

from sonoptic._work import release_scratch as release_work_buffers
from sonoptic.optical.color import (
    ALPHA_ARTICLE_RANGE,
    BETA_ARTICLE_RANGE,
    compensate_color,
    gray_world,
    stretch_channels,
)
from sonoptic.optical.contrast import clahe_luminance, normalized_unsharp_mask, unsharp_mask
from sonoptic.optical.fusion import (
    collapse_pyramid,
    fuse_multiscale,
    fuse_naive,
    fusion_weights,
    gaussian_pyramid,
    laplacian_contrast_weight,
    laplacian_pyramid,
    saliency_weight,
    saturation_weight,
)
from sonoptic.optical.pipeline import (
    CONTRAST_MODES,
    ENHANCE_PRESETS,
    FUSION_MODES,
    SHARPEN_MODES,
    EnhanceParams,
    enhance,
    enhance_stages,
)

__all__ = [
    "ALPHA_ARTICLE_RANGE",
    "BETA_ARTICLE_RANGE",
    "CONTRAST_MODES",
    "ENHANCE_PRESETS",
    "FUSION_MODES",
    "SHARPEN_MODES",
    "EnhanceParams",
    "clahe_luminance",
    "collapse_pyramid",
    "compensate_color",
    "enhance",
    "enhance_stages",
    "fuse_multiscale",
    "fuse_naive",
    "fusion_weights",
    "gaussian_pyramid",
    "gray_world",
    "laplacian_contrast_weight",
    "laplacian_pyramid",
    "normalized_unsharp_mask",
    "release_work_buffers",
    "saliency_weight",
    "saturation_weight",
    "stretch_channels",
    "unsharp_mask",
]
