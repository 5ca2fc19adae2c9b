"""Side-by-side comparison sheets of enhanced photographs (raw | article | default | reference)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from sonoptic.optical._image import check_rgb_shape

__all__ = ["SHEET_LABEL_HEIGHT", "comparison_panels", "side_by_side"]

#: Height in pixels of the label band above each panel.
SHEET_LABEL_HEIGHT = 22
_GAP = 4


def side_by_side(
    panels: Sequence[tuple[str, NDArray[np.uint8]]], *, height: int = 256
) -> NDArray[np.uint8]:
    """Panels scaled to one height, side by side, each under a label band.

    Parameters
    ----------
    panels : sequence of (str, ndarray)
        ``(label, image)`` pairs; images are uint8 RGB of any size.
    height : int, optional
        Height in pixels of every scaled image (at least 16); widths keep the aspect
        ratio.

    Returns
    -------
    ndarray, uint8, shape (height + label band, W, 3)
        The sheet on a white background.

    Raises
    ------
    ValueError
        No panels, a panel that is not uint8 RGB, or a bad height.
    """
    if not panels:
        raise ValueError("side_by_side needs at least one (label, image) panel")
    if isinstance(height, bool) or not isinstance(height, int) or height < 16:
        raise ValueError(f"height must be an integer >= 16, got {height!r}")
    scaled: list[tuple[str, NDArray[Any]]] = []
    for label, img in panels:
        check_rgb_shape(img, name=f"panel {label!r}")
        if img.dtype != np.uint8:
            raise ValueError(f"panel {label!r} must be uint8, got {img.dtype}")
        h, w = img.shape[:2]
        width = max(1, round(w * height / h))
        interp = cv2.INTER_AREA if height < h else cv2.INTER_LINEAR
        scaled.append((label, cv2.resize(img, (width, height), interpolation=interp)))
    total_w = sum(s.shape[1] for _, s in scaled) + _GAP * (len(scaled) - 1)
    sheet = np.full((height + SHEET_LABEL_HEIGHT, total_w, 3), 255, np.uint8)
    x = 0
    for label, s in scaled:
        sheet[SHEET_LABEL_HEIGHT:, x:x + s.shape[1]] = s
        cv2.putText(sheet, label, (x + 4, SHEET_LABEL_HEIGHT - 6), cv2.FONT_HERSHEY_SIMPLEX,
                    0.5, (0, 0, 0), 1, cv2.LINE_AA)
        x += s.shape[1] + _GAP
    return sheet


def comparison_panels(
    raw: NDArray[np.uint8], reference: NDArray[np.uint8] | None = None
) -> list[tuple[str, NDArray[np.uint8]]]:
    """The panels raw | article | default (| reference) of one photograph.

    ``article`` is :func:`~sonoptic.optical.enhance` with ``preset="article"``,
    ``default`` with the default preset; ``reference`` is added when given.
    """
    from sonoptic.optical.pipeline import enhance

    panels = [("raw", raw), ("article", enhance(raw, preset="article")),
              ("default", enhance(raw))]
    if reference is not None:
        panels.append(("reference", reference))
    return panels
