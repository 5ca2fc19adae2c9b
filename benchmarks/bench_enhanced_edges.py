"""How far each stage of the optical enhancement moves the phantom's edges.

    python benchmarks/bench_enhanced_edges.py DATASET [--frames N] [--linearize G]
        [--variant NAME ...]

For every frame of a simulated dataset folder (manifest ``sonoptic.sim/1`` with ground
truth) the detector's own edge-profile fits (``optical_corners._grid_profiles``) are run
on the *true* grid lines (a homography through the true corners) of the raw frame and of
``enhance(frame, **variant)`` for a few variants that switch one stage of the default
enhancement off. The true edge position of a profile is where its normal crosses the
polyline through the true corners of its grid line. Printed per class of grid line
(``frame``: the frame's outer edge, ``border``: the mosaic border, ``interior``: plate
edges): the median absolute edge error and its mean signed towards the brighter side
(of the raw frame) -- positive: the edge is found inside the brighter cell.

This is a diagnostic (no assertion); ``docs/calibration.md`` quotes its figures.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).parent.parent / "src"))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from sonoptic.calibration import optical_corners as oc  # noqa: E402
from sonoptic.calibration.phantom import TargetModel  # noqa: E402
from sonoptic.optical import enhance  # noqa: E402
from sonoptic.sim.config import from_mapping  # noqa: E402
from sonoptic.sim.scene import Phantom  # noqa: E402

VARIANTS: dict[str, dict[str, Any] | None] = {
    "raw": None,
    "default": {},
    "no_tails": {"output_tail_percent": 0.0},
    "no_output_stretch": {"output_stretch_percent": 0.0},
    "no_tails_no_output_stretch": {"output_tail_percent": 0.0, "output_stretch_percent": 0.0},
    "naive_fusion": {"fusion": "naive"},
    "near_uniform_weights": {"weight_regularization": 10.0},
    "gamma_input_1": {"contrast_gamma": 1.0},
    "no_denoise": {"denoise_sigma": 0.0},
    "no_colour_balance": {"alpha": 0.0, "stretch_percent": 0.0, "gray_world": False},
    # not an enhancement: the raw frame x 1.5 clipped at 255 (an overexposure, affine
    # in linear light but for the clipping)
    "raw_gain_1.5_clipped": None,
}
CLASSES = ("frame", "border", "interior")


def _true_offset(poly: Any, c: Any, nv: Any) -> float | None:
    """Signed distance along ``nv`` from ``c`` to the polyline ``poly`` (nearest segment,
    extended at the ends)."""
    best: tuple[float, float] | None = None
    for a0, a1 in zip(poly[:-1], poly[1:], strict=True):
        m = np.array([nv, -(a1 - a0)]).T
        if abs(np.linalg.det(m)) < 1e-9:
            continue
        t, u = np.linalg.solve(m, a0 - c)
        if best is None or abs(u - 0.5) < best[0]:
            best = (abs(u - 0.5), float(t))
    return None if best is None else best[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset")
    ap.add_argument("--frames", type=int, default=None, help="only the first N frames")
    ap.add_argument("--linearize", type=float, default=2.2)
    ap.add_argument("--variant", action="append", choices=sorted(VARIANTS), default=None)
    a = ap.parse_args()
    root = Path(a.dataset)
    m = json.loads((root / "manifest.json").read_text())
    scene = m.get("scene", {})
    model = TargetModel(from_mapping(Phantom, scene["phantom"]) if "phantom" in scene
                        else Phantom())
    lines = oc._grid_runs(model)
    node_id = {(i, j): c for c, i, j in model.corner_nodes()}
    names = a.variant or list(VARIANTS)
    err: dict[str, dict[str, list[float]]] = {k: {c: [] for c in CLASSES} for k in names}
    signed: dict[str, dict[str, list[float]]] = {k: {c: [] for c in CLASSES} for k in names}
    for fr in m["frames"][:a.frames]:
        for cam in fr["files"]:
            if cam.endswith(("_mask", "_labels")) or cam.startswith("sonar"):
                continue
            img = cv2.imread(str(root / fr["files"][cam]))[..., ::-1].copy()
            truth = {c["id"]: np.asarray(c["cameras"][cam]["uv"]) for c in fr["truth"]["corners"]
                     if c["optical"] and c["cameras"][cam]["visible"]}
            src = [model.node_uv(i, j) for c, i, j in model.corner_nodes() if c in truth]
            dst = [truth[c] for c, _i, _j in model.corner_nodes() if c in truth]
            if len(src) < 8:
                continue
            hom = np.asarray(cv2.findHomography(np.array(src), np.array(dst), 0)[0])
            plate = oc._plate_px(model, hom)
            cap = float(np.clip(0.12 * plate, 4.0, 12.0))
            margin = float(np.clip(0.08 * plate, 3.0, 9.0))
            polys = {}
            for li, (axis, idx, _runs) in enumerate(lines):
                keys = [(idx, k) if axis == 0 else (k, idx) for k in range(model.node_shape[0])]
                polys[li] = np.array([truth[node_id[k]] for k in keys
                                      if node_id.get(k) in truth])
            luma = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).astype(np.float64)
            h, w = luma.shape
            for name in names:
                kw = VARIANTS[name]
                if name == "raw_gain_1.5_clipped":
                    im = np.clip(np.rint(img * 1.5), 0, 255).astype(np.uint8)
                else:
                    im = img if kw is None else enhance(img, **kw)
                prof = oc._grid_profiles(model, oc._as_float_rgb(im, a.linearize), hom, lines,
                                         cap=cap, margin=margin)
                ok = np.isfinite(prof.offset) & (prof.snr >= 6.0) & (prof.se < 1.0)
                for q in np.flatnonzero(ok):
                    poly = polys[int(prof.line[q])]
                    if len(poly) < 2:
                        continue
                    c, nv = prof.centre[q], prof.normal[q]
                    t = _true_offset(poly, c, nv)
                    if t is None:
                        continue
                    e = float(prof.offset[q] - t)
                    pa = np.clip(np.rint(c + nv * (t + 4.0)), 0, [w - 1, h - 1]).astype(int)
                    pb = np.clip(np.rint(c + nv * (t - 4.0)), 0, [w - 1, h - 1]).astype(int)
                    sgn = 1.0 if luma[pa[1], pa[0]] >= luma[pb[1], pb[0]] else -1.0
                    idx = lines[int(prof.line[q])][1]
                    last = model.node_shape[0] - 1
                    cls = ("frame" if idx in (0, last) else
                           "border" if idx in (1, last - 1) else "interior")
                    err[name][cls].append(abs(e))
                    signed[name][cls].append(sgn * e)
    print("median |edge error| px (mean signed towards the brighter cell), profiles")
    for name in names:
        cells = []
        for cls in CLASSES:
            e = np.asarray(err[name][cls])
            s = np.asarray(signed[name][cls])
            cells.append(f"{cls} {np.median(e) if e.size else np.nan:.2f} "
                         f"({np.mean(s) if s.size else np.nan:+.2f}) n={e.size}")
        print(f"{name:28s} " + "  ".join(cells), flush=True)


if __name__ == "__main__":
    main()
