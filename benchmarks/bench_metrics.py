"""Quality-metric timings: UIQM and UCIQE per convention on a 1280x1024 image.

Budgets (issue 4): UIQM <= 40 ms and UCIQE <= 15 ms on 1280x1024 (lsui_25); the public
Python implementations take 1.1-1.3 s (UIQM) and 0.05-0.07 s (UCIQE), see
``../shared/data/optical/reference_timings.csv``. Uses the real image when
``../shared/data`` is present, else a synthetic textured image of the same size.
"""

from __future__ import annotations

import os
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from _util import median_ms, print_table  # noqa: E402
from sonoptic.metrics import (  # noqa: E402
    UCIQE_CONVENTIONS,
    UIQM_CONVENTIONS,
    cnr,
    iou,
    uciqe,
    uiqm,
)


def _image() -> tuple[np.ndarray, str]:
    data = Path(os.environ.get("SONOPTIC_SHARED_DATA", Path(__file__).parents[2] / "shared"
                                / "data"))
    path = data / "optical" / "images" / "lsui_25.jpg"
    if path.is_file():
        import cv2

        return np.ascontiguousarray(cv2.imread(str(path))[..., ::-1]), "lsui_25.jpg"
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:1024, 0:1280]
    base = np.stack([60 + 0.05 * xx, 110 + 0.05 * yy, 140 - 0.03 * xx], axis=-1)
    img = np.clip(base + rng.normal(0, 20, base.shape), 0, 255).astype(np.uint8)
    return img, "synthetic 1280x1024"


def main() -> None:
    img, label = _image()
    rows = []
    warnings.simplefilter("ignore")
    for conv in UIQM_CONVENTIONS:
        ms = median_ms(lambda c=conv: uiqm(img, convention=c), repeat=15, warmup=2)
        rows.append((f"uiqm[{conv}] 1280x1024", ms, f"budget 40 ms; {label}"))
    for conv in UCIQE_CONVENTIONS:
        ms = median_ms(lambda c=conv: uciqe(img, convention=c), repeat=15, warmup=2)
        rows.append((f"uciqe[{conv}] 1280x1024", ms, f"budget 15 ms; {label}"))
    small = img[:405, :720].copy()
    for conv in UIQM_CONVENTIONS:
        ms = median_ms(lambda c=conv: uiqm(small, convention=c), repeat=15, warmup=2)
        rows.append((f"uiqm[{conv}] 720x405", ms, "crop"))
    grey = img[..., 1].astype(np.float32)
    mask = np.zeros(grey.shape, bool)
    mask[100:300, 100:400] = True
    rows.append(("cnr masks 1280x1024", median_ms(lambda: cnr(grey, mask, ~mask)), ""))
    rows.append(("iou 1280x1024", median_ms(lambda: iou(mask, np.roll(mask, 5, axis=1))), ""))
    print_table("metrics (UIQM / UCIQE / CNR / IoU)", rows)


if __name__ == "__main__":
    main()
