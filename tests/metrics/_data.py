"""Helpers shared by the metric tests: the real optical images and their reference values."""

from __future__ import annotations

import csv
from functools import cache, lru_cache
from pathlib import Path

import cv2
import numpy as np

#: The 30 files of ../shared/data/optical/images, in the order of reference_metrics.csv.
IMAGES = (
    "lsui_25.jpg", "lsui_30.jpg", "lsui_35.jpg", "lsui_45.jpg", "lsui_53.jpg", "lsui_56.jpg",
    "lsui_62.jpg", "lsui_74.jpg", "lsui_81.jpg", "lsui_89.jpg", "lsui_94.jpg", "lsui_100.jpg",
    "lsui_467.jpg", "lsui_482.jpg", "lsui_492.jpg", "lsui_494.jpg", "euvp_2.jpg", "euvp_4.jpg",
    "euvp_5.jpg", "euvp_9.jpg", "euvp_15.jpg", "euvp_16.jpg", "euvp_19.jpg", "euvp_22.jpg",
    "suim_d_r_47_.jpg", "suim_d_r_598_.jpg", "suim_f_r_1965_.jpg", "suim_n_l_12_.jpg",
    "suim_n_l_52_.jpg", "suim_w_r_147_.jpg",
)


@cache
def reference(data: Path) -> dict[str, dict[str, float]]:
    """``reference_metrics.csv`` as {file: {column: value}}."""
    with open(data / "optical" / "reference_metrics.csv", newline="") as fh:
        return {
            row["file"]: {k: float(v) for k, v in row.items() if k != "file"}
            for row in csv.DictReader(fh)
        }


@lru_cache(maxsize=8)
def load_rgb(data: Path, name: str) -> np.ndarray:
    """Decode like the reference runs (OpenCV decodes to Pillow's pixels), as RGB."""
    bgr = cv2.imread(str(data / "optical" / "images" / name), cv2.IMREAD_COLOR)
    assert bgr is not None, name
    return np.ascontiguousarray(bgr[..., ::-1])
