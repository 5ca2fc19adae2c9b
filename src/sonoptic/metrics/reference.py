"""Full-reference quality scores against a paired reference image: PSNR, SSIM, CIEDE2000.

Every score is computed by scikit-image; :data:`FULL_REFERENCE_IMPLEMENTATIONS` names the
function behind each, and :func:`full_reference` returns those names with the values so a
table of numbers always says what made it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["FULL_REFERENCE_IMPLEMENTATIONS", "FullReferenceResult", "full_reference"]

#: The scikit-image function behind each score, and how it is called.
FULL_REFERENCE_IMPLEMENTATIONS: dict[str, str] = {
    "psnr": "skimage.metrics.peak_signal_noise_ratio(ref, img, data_range=255) on uint8 RGB",
    "ssim": (
        "skimage.metrics.structural_similarity(ref, img, channel_axis=2, data_range=255) "
        "on uint8 RGB (7x7 uniform window, mean over the three channels)"
    ),
    "ciede2000": (
        "mean of skimage.color.deltaE_ciede2000(rgb2lab(ref), rgb2lab(img)) "
        "(sRGB, D65, kL = kC = kH = 1)"
    ),
}


@dataclass(frozen=True)
class FullReferenceResult:
    """Scores of an image against its reference.

    Attributes
    ----------
    psnr : float
        Peak signal-to-noise ratio in dB (``inf`` for identical images); higher is better.
    ssim : float
        Structural similarity over RGB, in [-1, 1]; higher is better.
    ciede2000 : float
        Mean CIEDE2000 colour difference; lower is better.
    implementations : dict of str to str
        :data:`FULL_REFERENCE_IMPLEMENTATIONS`.
    """

    psnr: float
    ssim: float
    ciede2000: float
    implementations: dict[str, str]

    def as_dict(self) -> dict[str, float]:
        """The three scores keyed ``psnr``, ``ssim``, ``ciede2000``."""
        return {"psnr": self.psnr, "ssim": self.ssim, "ciede2000": self.ciede2000}


def _as_u8(image: ArrayLike, name: str) -> NDArray[np.uint8]:
    arr = np.asarray(image)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.shape[0] < 7 or arr.shape[1] < 7:
        raise ValueError(
            f"{name} must be an RGB image of shape (H, W, 3) with H, W >= 7 (the SSIM "
            f"window), got shape {arr.shape}"
        )
    if arr.dtype == np.uint8:
        return arr
    if arr.dtype.kind == "f":
        if not np.all(np.isfinite(arr)) or arr.min() < 0.0 or arr.max() > 1.0:
            raise ValueError(f"{name}: float images must hold finite values in [0, 1]")
        return np.rint(arr * 255.0).astype(np.uint8)
    raise ValueError(f"{name} must be uint8 or float in [0, 1], got dtype {arr.dtype}")


def full_reference(image: ArrayLike, reference: ArrayLike) -> FullReferenceResult:
    """PSNR, SSIM (over RGB) and mean CIEDE2000 of ``image`` against ``reference``.

    Parameters
    ----------
    image, reference : ndarray, shape (H, W, 3)
        RGB images of the same shape, uint8 or float in [0, 1] (float images are rounded
        to 8 bits first, so both kinds score the same).

    Returns
    -------
    FullReferenceResult

    Raises
    ------
    ValueError
        Not an RGB image, shapes that differ, a side below 7 pixels, or bad values.

    References
    ----------
    .. [1] Z. Wang, A. C. Bovik, H. R. Sheikh, E. P. Simoncelli, "Image quality
           assessment: from error visibility to structural similarity", IEEE TIP 13(4),
           600-612, 2004.
    .. [2] G. Sharma, W. Wu, E. N. Dalal, "The CIEDE2000 color-difference formula",
           Color Res. Appl. 30(1), 21-30, 2005.

    Examples
    --------
    >>> import numpy as np
    >>> ref = np.full((16, 16, 3), 100, np.uint8)
    >>> r = full_reference(ref + 10, ref)
    >>> round(r.psnr, 2), round(r.ssim, 3)
    (28.13, 0.995)
    """
    from skimage.color import deltaE_ciede2000, rgb2lab
    from skimage.metrics import peak_signal_noise_ratio, structural_similarity

    img = _as_u8(image, "image")
    ref = _as_u8(reference, "reference")
    if img.shape != ref.shape:
        raise ValueError(
            f"image shape {img.shape} differs from the reference's {ref.shape}"
        )
    if np.array_equal(img, ref):
        psnr = float("inf")
    else:
        psnr = float(peak_signal_noise_ratio(ref, img, data_range=255))
    ssim = float(structural_similarity(ref, img, channel_axis=2, data_range=255))
    de: Any = deltaE_ciede2000(rgb2lab(ref), rgb2lab(img))
    return FullReferenceResult(psnr=psnr, ssim=ssim, ciede2000=float(np.mean(de)),
                               implementations=dict(FULL_REFERENCE_IMPLEMENTATIONS))
