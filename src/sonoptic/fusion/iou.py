"""IoU of the phantom's optical and sonar pixels in the fused image (article Eq. 12), and
the table of it by distance and camera (the layout of the article's Table 4).

``IoU = A_o / A_u``: ``A_o`` the area of fan pixels that are phantom both in the sonar
(its echo footprint) and in the camera colours fused there, ``A_u`` the area that is
phantom in either. The optical phantom pixels are the camera's phantom mask carried
into the fan by the fusion maps, so the IoU measures how well fusion puts the camera's
view of the target where the sonar sees it.

References
----------
.. [1] "Underwater Optical-Sonar Image Fusion Systems", Sensors 22, 2022, Eq. 12, Table 4.
"""

from __future__ import annotations

import statistics
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sonoptic.fusion.geometry import FusionError
from sonoptic.fusion.maps import FusionMaps
from sonoptic.metrics.roi import iou

__all__ = ["fused_phantom_iou", "iou_table", "sonar_mask_in_fan"]


def sonar_mask_in_fan(maps: FusionMaps, sonar_mask: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """A polar ``(n_ranges, n_beams)`` mask drawn into the fan of ``maps`` (nearest cell)."""
    geo = maps.geometry
    m = np.asarray(sonar_mask, dtype=bool)
    if m.shape != (geo.ranges_m.size, geo.bearings_rad.size):
        raise FusionError(f"sonar mask shape {m.shape} does not match the sonar geometry "
                          f"({geo.ranges_m.size} bins x {geo.bearings_rad.size} beams)")
    return np.asarray(geo.warp(m.astype(np.uint8) * np.uint8(255), interpolation="nearest") > 0)


def fused_phantom_iou(maps: FusionMaps, camera_mask: NDArray[np.bool_],
                      sonar_mask: NDArray[np.bool_]) -> dict[str, float]:
    """Eq. 12 for one camera: ``{iou, optical_px, sonar_px, intersection_px}``.

    Parameters
    ----------
    maps : FusionMaps
        The fusion of this camera into the fan.
    camera_mask : bool array (H, W)
        Phantom pixels of the camera image.
    sonar_mask : bool array (n_ranges, n_beams)
        Phantom cells of the sonar frame.
    """
    o = maps.sample_mask(camera_mask)
    s = sonar_mask_in_fan(maps, sonar_mask)
    inter = int(np.count_nonzero(o & s))
    return {"iou": iou(o, s), "optical_px": int(o.sum()), "sonar_px": int(s.sum()),
            "intersection_px": inter}


def iou_table(rows: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """Per-pose IoUs ``{distance_m, camera, iou}`` averaged per distance and camera.

    Returns ``{"rows": [{distance_m, camera, iou, n}], "by_distance": [{distance_m,
    <camera>: iou, ..., "mean": iou}], "cameras": [...], "mean": float}``; ``mean`` is
    over every pose and camera.
    """
    rows = list(rows)
    if not rows:
        raise FusionError("iou_table: no IoU values")
    cams = sorted({str(r["camera"]) for r in rows})
    dists = sorted({float(r["distance_m"]) for r in rows})
    out_rows: list[dict[str, Any]] = []
    by_d: list[dict[str, Any]] = []
    for d in dists:
        line: dict[str, Any] = {"distance_m": d}
        vals_d: list[float] = []
        for c in cams:
            vals = [float(r["iou"]) for r in rows
                    if float(r["distance_m"]) == d and str(r["camera"]) == c]
            if vals:
                m = statistics.fmean(vals)
                out_rows.append({"distance_m": d, "camera": c, "iou": m, "n": len(vals)})
                line[c] = m
                vals_d.extend(vals)
        line["mean"] = statistics.fmean(vals_d)
        by_d.append(line)
    return {"rows": out_rows, "by_distance": by_d, "cameras": cams,
            "mean": statistics.fmean(float(r["iou"]) for r in rows)}
