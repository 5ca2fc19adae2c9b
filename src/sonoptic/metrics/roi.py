"""Region measures of the article: contrast-to-noise ratio (Eq. 11) and IoU (Eq. 12)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sonoptic.sonar.frame import SonarFrame

__all__ = ["Roi", "cnr", "iou", "roi_mask"]

#: A region of interest: a boolean mask of the image's (rows, cols) shape, or a
#: half-open rectangle ``(row0, col0, row1, col1)`` (rows ``row0 .. row1-1``).
Roi = ArrayLike | tuple[int, int, int, int]


def roi_mask(roi: Roi, shape: tuple[int, int], *, name: str = "roi") -> NDArray[np.bool_]:
    """The boolean mask of ``roi`` on an image of ``shape`` = (rows, cols).

    Parameters
    ----------
    roi : bool array of ``shape`` or tuple ``(row0, col0, row1, col1)``
        A mask, or a half-open rectangle in pixel indices (``row1``/``col1`` excluded).
        Rectangles must lie inside the image and hold at least one pixel.
    shape : tuple of int
        (rows, cols) of the image.
    name : str
        Name used in error messages.

    Raises
    ------
    ValueError
        Wrong mask shape or dtype, a rectangle that is empty or leaves the image, or
        an empty mask.
    """
    if isinstance(roi, tuple) and len(roi) == 4 and all(
        isinstance(v, (int, np.integer)) for v in roi
    ):
        r0, c0, r1, c1 = (int(v) for v in roi)
        if not (0 <= r0 < r1 <= shape[0] and 0 <= c0 < c1 <= shape[1]):
            raise ValueError(
                f"{name} rectangle (row0, col0, row1, col1) = {roi} is empty or outside the "
                f"image of shape {shape} (half-open: 0 <= row0 < row1 <= {shape[0]}, "
                f"0 <= col0 < col1 <= {shape[1]})"
            )
        mask = np.zeros(shape, dtype=bool)
        mask[r0:r1, c0:c1] = True
        return mask
    arr = np.asarray(roi)
    if arr.dtype != np.bool_:
        raise ValueError(
            f"{name} must be a boolean mask or a (row0, col0, row1, col1) tuple of ints, "
            f"got an array of dtype {arr.dtype} and shape {arr.shape}"
        )
    if arr.shape != tuple(shape):
        raise ValueError(f"{name} mask has shape {arr.shape}, the image has shape {tuple(shape)}")
    if not arr.any():
        raise ValueError(f"{name} mask selects no pixel")
    return arr


def _as_2d(image: ArrayLike | SonarFrame) -> NDArray[np.float64]:
    data: Any = image.intensity if isinstance(image, SonarFrame) else image
    arr = np.asarray(data)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[..., 0]
    if arr.ndim != 2:
        raise ValueError(
            f"image must be 2-D (a polar sonar frame or a grey fan image), got shape "
            f"{arr.shape}; convert colour images to grey first"
        )
    if arr.dtype.kind not in "uif":
        raise ValueError(f"image has non-numeric dtype {arr.dtype}")
    return arr.astype(np.float64, copy=False)


def cnr(
    image: ArrayLike | SonarFrame,
    target_roi: Roi,
    background_roi: Roi,
) -> float:
    """Contrast-to-noise ratio between a target and a background region (Eq. 11).

    ``CNR = |S_a - S_b| / sigma`` with, as in the article, ``S_a`` the mean of the
    background region, ``S_b`` the mean of the target (phantom) region and ``sigma``
    the (population) standard deviation of the background region.

    Parameters
    ----------
    image : 2-D array or SonarFrame
        A polar sonar frame ``(n_ranges, n_beams)``, a grey fan image, or a
        :class:`~sonoptic.sonar.frame.SonarFrame` (its ``intensity`` is used). Values
        are used as they are (no rescaling), so CNR is scale-free.
    target_roi, background_roi : bool mask or (row0, col0, row1, col1)
        Regions as boolean masks of the image shape, or half-open rectangles (see
        :func:`roi_mask`). For fan images pass ``FanGeometry.mask & my_mask`` to keep
        the region inside the fan. NaN pixels inside a region are refused.

    Returns
    -------
    float
        The CNR (>= 0).

    Raises
    ------
    ValueError
        Bad ROI, non-finite values inside a region, or a background with zero
        standard deviation (CNR would be infinite or undefined; the error names the
        background ROI).

    References
    ----------
    .. [1] "Underwater Optical-Sonar Image Fusion Systems", Sensors 22, 2022, Eq. 11.

    Examples
    --------
    >>> import numpy as np
    >>> img = np.zeros((10, 10))
    >>> img[:, 5:] = 4.0
    >>> img[0::2, :5] += 1.0  # background alternating 0/1: mean 0.5, std 0.5
    >>> round(cnr(img, (0, 5, 10, 10), (0, 0, 10, 5)), 6)
    7.0
    """
    arr = _as_2d(image)
    shape = (arr.shape[0], arr.shape[1])
    t = arr[roi_mask(target_roi, shape, name="target_roi")]
    b = arr[roi_mask(background_roi, shape, name="background_roi")]
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(b))):
        raise ValueError("target_roi or background_roi contains NaN or infinite pixels")
    sigma = float(np.std(b))
    if not sigma > 0:
        raise ValueError(
            f"background_roi has zero standard deviation (all {b.size} pixels equal "
            f"{float(b[0])!r}); CNR is undefined"
        )
    return float(abs(float(np.mean(t)) - float(np.mean(b))) / sigma)


def iou(mask_a: ArrayLike, mask_b: ArrayLike) -> float:
    """Intersection over union of two boolean masks (Eq. 12).

    ``IoU = |A and B| / |A or B|``, e.g. of the target's optical and sonar pixels in a
    fused image.

    Parameters
    ----------
    mask_a, mask_b : bool arrays of the same shape
        Non-boolean arrays are refused rather than thresholded silently.

    Returns
    -------
    float
        In [0, 1]. Two empty masks agree perfectly: 1.0.

    Raises
    ------
    ValueError
        Different shapes or non-boolean dtypes.

    References
    ----------
    .. [1] "Underwater Optical-Sonar Image Fusion Systems", Sensors 22, 2022, Eq. 12.

    Examples
    --------
    >>> import numpy as np
    >>> a = np.zeros((4, 4), bool); a[:2] = True
    >>> b = np.zeros((4, 4), bool); b[1:3] = True
    >>> iou(a, b)
    0.3333333333333333
    """
    a = np.asarray(mask_a)
    b = np.asarray(mask_b)
    for nm, m in (("mask_a", a), ("mask_b", b)):
        if m.dtype != np.bool_:
            raise ValueError(f"{nm} must be a boolean mask, got dtype {m.dtype}")
    if a.shape != b.shape:
        raise ValueError(f"mask_a has shape {a.shape} but mask_b has shape {b.shape}")
    union = int(np.count_nonzero(a | b))
    if union == 0:
        return 1.0
    return int(np.count_nonzero(a & b)) / union
