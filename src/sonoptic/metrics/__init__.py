"""Image quality measures: UIQM and UCIQE under named conventions, CNR and IoU, and
full-reference PSNR, SSIM and CIEDE2000 (scikit-image) against a paired reference.

Every UIQM/UCIQE result carries the name of the convention that produced it; the
popular public implementations are reproduced value for value as named conventions,
and ``"sonoptic"`` is the documented default (see :func:`uiqm` and :func:`uciqe`).
"""

from sonoptic._work import release_scratch as release_work_buffers
from sonoptic.metrics._common import MetricBlowUpWarning
from sonoptic.metrics.reference import (
    FULL_REFERENCE_IMPLEMENTATIONS,
    FullReferenceResult,
    full_reference,
)
from sonoptic.metrics.roi import cnr, iou, roi_mask
from sonoptic.metrics.uciqe import UCIQE_CONVENTIONS, UCIQEResult, uciqe
from sonoptic.metrics.uiqm import UIQM_CONVENTIONS, UIQMResult, uiqm

__all__ = [
    "FULL_REFERENCE_IMPLEMENTATIONS",
    "UCIQE_CONVENTIONS",
    "UIQM_CONVENTIONS",
    "FullReferenceResult",
    "MetricBlowUpWarning",
    "UCIQEResult",
    "UIQMResult",
    "cnr",
    "full_reference",
    "iou",
    "release_work_buffers",
    "roi_mask",
    "uciqe",
    "uiqm",
]
