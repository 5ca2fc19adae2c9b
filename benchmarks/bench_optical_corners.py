"""Automatic optical corners against ground truth on a simulated dataset folder.

    python benchmarks/bench_optical_corners.py DATASET [--enhance] [--linearize G] [-v]

Prints, per class of corner (interior plate nodes, nodes on the mosaic border, the frame's
outer corners f0..f3), the fraction of the *visible* corners found, the RMS error against
the truth, how many were more than 3 px off, how many were reported although not
visible, the share of the coordinates within 1 and 2 ``sigma_px`` of the truth, and the
median CPU time per frame (``time.process_time``: set
``OMP_NUM_THREADS=1`` for one-thread figures). ``--enhance`` runs the detector on
``sonoptic.optical.enhance(frame)``. Visible = the manifest's ``truth.corners[].cameras.
<camera>.visible``; views where the phantom is visible = views with at least 4 visible
corners.

Visibility in the water: the geometric flag says nothing about whether the water lets one
see a corner, so every corner is also scored by
``sonoptic.calibration.optical_lowcontrast.corner_visibility`` (the integrated
contrast-to-noise ratio of its two edges within half a plate, measured in the frame at
the true corner positions; Rose's criterion: visible when >= 5, ``--min-visibility``).
The summary gives the found fraction over the corners visible in that sense and over all
geometric ones, per pose distance. ``--low-contrast`` adds the (slow, opt-in) turbid-water
fallback of ``detect_optical_corners``.

Visibility by the bound (``--bound FILE.json``): a corner counts as "visible at 0.3 px"
when the Cramer-Rao bound of its position with blur, lighting and colours known
(``known`` of ``benchmarks/bound_optical_corners.py``: the information the frame itself
holds about the corner) is <= 0.3 px, i.e. when an unbiased detector *could* place it
within the target's accuracy; also at 0.15 px. ``FILE.json`` is a cache of the bound
script's per-corner rows (``bound_optical_corners.py DATASET --out FILE.json`` writes
one); views it lacks are left out of these figures (their number is printed), or are
computed and added to it with ``--bound-compute`` (~10 s per 1080p view). Both
definitions are printed: the Rose one (generous: it asks whether the two sides of an
edge differ) and the bound one (whether the frame allows the target's accuracy).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).parent.parent / "src"))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from sonoptic.calibration.optical_corners import detect_optical_corners  # noqa: E402
from sonoptic.calibration.optical_lowcontrast import ROSE_K, corner_visibility  # noqa: E402
from sonoptic.calibration.phantom import TargetModel  # noqa: E402
from sonoptic.sim.config import from_mapping  # noqa: E402
from sonoptic.sim.scene import Phantom  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset")
    ap.add_argument("--enhance", action="store_true")
    ap.add_argument("--enhance-set", action="append", default=[], metavar="NAME=VALUE",
                    help="with --enhance: an EnhanceParams field (repeatable), e.g. "
                         "pyramid_levels=1 or fusion=naive")
    ap.add_argument("--gain", type=float, default=None,
                    help="multiply the 8-bit frame by this and clip at 255 (an "
                         "overexposure: affine in linear light but for the clipping)")
    ap.add_argument("--linearize", type=float, default=None)
    ap.add_argument("--frames", type=int, default=None, help="only the first N frames")
    ap.add_argument("-v", "--verbose", action="store_true")
    ap.add_argument("--straight-lines", action="store_true",
                    help="straight grid lines in the distorted image (the old, radially "
                         "biased fit)")
    ap.add_argument("--no-quadratic", action="store_true",
                    help="straight grid lines after the undistortion")
    ap.add_argument("--max-offset-px", type=float, default=3.0)
    ap.add_argument("--min-snr", type=float, default=None,
                    help="detect_optical_corners' min_snr (default: its own)")
    ap.add_argument("--min-visibility", type=float, default=ROSE_K,
                    help="edge CNR a corner needs to count as visible in the water")
    ap.add_argument("--low-contrast", action="store_true",
                    help="the photometric fallback for low-contrast (turbid) frames")
    ap.add_argument("--bound", default=None, metavar="FILE.json",
                    help="per-corner Cramer-Rao bounds (bound_optical_corners.py --out): "
                         "adds the visibility by the bound (known-nuisance bound <= 0.3 "
                         "and <= 0.15 px)")
    ap.add_argument("--bound-compute", action="store_true",
                    help="with --bound: compute the views the file lacks and add them")
    a = ap.parse_args()
    root = Path(a.dataset)
    m = json.loads((root / "manifest.json").read_text())
    overrides: dict[str, object] = {}
    for kv in a.enhance_set:
        name, _, value = kv.partition("=")
        try:
            overrides[name] = json.loads(value)
        except json.JSONDecodeError:
            overrides[name] = value  # a mode name such as naive
    scene = m.get("scene", {})
    ph = from_mapping(Phantom, scene["phantom"]) if "phantom" in scene else Phantom()
    model = TargetModel(ph)
    ni, nj = model.node_shape
    cls = {}
    for c, i, j in model.corner_nodes():
        cls[c] = "frame" if c[0] == "f" else (
            "border" if i in (1, ni - 2) or j in (1, nj - 2) else "interior")
    err: dict[str, list[float]] = {k: [] for k in ("interior", "border", "frame")}
    vis = dict.fromkeys(err, 0)
    times, wrong, false_pos, views, views_found = [], 0, 0, 0, 0
    pulls: list[float] = []
    by_dist: dict[float, list[int]] = {}  # distance -> [found, visible-in-water, geometric]
    err_wv: list[float] = []
    by_dist_err: dict[float, list[float]] = {}
    not_wv_reported = 0
    bound = _load_bounds(root, m, a) if a.bound else None
    # per bound threshold: [visible, found] and the errors of the found ones
    by_bound: dict[float, list[int]] = {0.3: [0, 0], 0.15: [0, 0]}
    err_b: dict[float, list[float]] = {0.3: [], 0.15: []}
    views_b = 0
    for fr in m["frames"][:a.frames]:
        for cam in fr["files"]:
            if cam.endswith(("_mask", "_labels")) or cam.startswith("sonar"):
                continue
            img = cv2.imread(str(root / fr["files"][cam]))[..., ::-1].copy()
            if a.gain is not None:
                img = np.clip(np.rint(img * a.gain), 0, 255).astype(np.uint8)
            if a.enhance:
                from sonoptic.optical import enhance

                img = enhance(img, **overrides)
            lin = a.linearize if a.linearize is not None else 2.2
            t = time.process_time()
            res = detect_optical_corners(img, ph, linearize=lin,
                                         quadratic=not (a.no_quadratic or a.straight_lines),
                                         undistort=not a.straight_lines,
                                         max_offset_px=a.max_offset_px,
                                         low_contrast=a.low_contrast,
                                         **({} if a.min_snr is None else
                                            {"min_snr": a.min_snr}))
            times.append(time.process_time() - t)
            truth = {c["id"]: c for c in fr["truth"]["corners"]}
            got = res.as_dict()
            sig_of = dict(zip(res.ids, res.sigma_px, strict=True))
            wvis = corner_visibility(img, {c["id"]: c["cameras"][cam]["uv"]
                                           for c in truth.values() if c["optical"]}, ph)
            dist = float(fr["pose"].get("distance_m", float("nan")))
            row = by_dist.setdefault(dist, [0, 0, 0])
            for c in truth.values():
                if not (c["optical"] and c["cameras"][cam]["visible"]):
                    continue
                row[2] += 1
                in_water = wvis.get(c["id"], 0.0) >= a.min_visibility
                row[1] += in_water
                if c["id"] in got:
                    e_c = float(np.linalg.norm(got[c["id"]] - np.asarray(c["cameras"][cam]["uv"])))
                    if in_water:
                        row[0] += 1
                        err_wv.append(e_c)
                        by_dist_err.setdefault(dist, []).append(e_c)
                    else:
                        not_wv_reported += 1
            kb = None if bound is None else bound.get((int(fr["index"]), cam))
            if kb is not None:
                views_b += 1
                for cid, kn in kb.items():
                    for thr, row_b in by_bound.items():
                        if kn <= thr:
                            row_b[0] += 1
                            if cid in got:
                                row_b[1] += 1
                                err_b[thr].append(float(np.linalg.norm(
                                    got[cid] - np.asarray(truth[cid]["cameras"][cam]["uv"]))))
            false_pos += sum(1 for c in got if not truth[c]["cameras"][cam]["visible"])
            here = []
            nvis = 0
            for c in truth.values():
                if not (c["optical"] and c["cameras"][cam]["visible"]):
                    continue
                nvis += 1
                vis[cls[c["id"]]] += 1
                if c["id"] in got:
                    e = float(np.linalg.norm(got[c["id"]] - np.asarray(c["cameras"][cam]["uv"])))
                    err[cls[c["id"]]].append(e)
                    d_uv = np.abs(got[c["id"]] - np.asarray(c["cameras"][cam]["uv"]))
                    pulls.extend((d_uv / sig_of[c["id"]]).tolist())
                    here.append((c["id"], e))
                    wrong += e > 3
            if nvis >= 4:
                views += 1
                views_found += bool(res.ids)
            if a.verbose:
                worst = sorted(here, key=lambda x: -x[1])[:3]
                print(fr["index"], fr["pose"]["name"], cam, f"visible {nvis} found {len(here)}",
                      "worst", [(i, round(e, 2)) for i, e in worst],
                      f"{times[-1] * 1e3:.0f} ms", flush=True)
    for k, e_ in err.items():
        e = np.asarray(e_)
        rms = float(np.sqrt(np.mean(e ** 2))) if e.size else float("nan")
        print(f"{k:9s} found {e.size}/{vis[k]} = {e.size / max(vis[k], 1):.3f}  rms {rms:.3f}"
              f"  max {e.max() if e.size else float('nan'):.2f}")
    alle = np.concatenate([np.asarray(v) for v in err.values()])
    nv = sum(vis.values())
    rms = float(np.sqrt(np.mean(alle ** 2))) if alle.size else float("nan")
    print(f"ALL found {alle.size / max(nv, 1):.3f} rms {rms:.3f} wrong>3px {wrong} "
          f"reported-but-invisible {false_pos} views with a detection {views_found}/{views} "
          f"median CPU ms {np.median(times) * 1e3:.1f}")
    pl = np.abs(np.asarray(pulls))
    print(f"coordinates within 1/2 sigma_px: {np.mean(pl <= 1):.3f} / {np.mean(pl <= 2):.3f}")
    fw = sum(r[0] for r in by_dist.values())
    nw = sum(r[1] for r in by_dist.values())
    ng = sum(r[2] for r in by_dist.values())
    ew = np.asarray(err_wv)
    print(f"VISIBLE-IN-WATER (edge CNR >= {a.min_visibility:g}): {nw}/{ng} geometric corners; "
          f"found {fw}/{nw} = {fw / max(nw, 1):.3f} (of all geometric {fw / max(ng, 1):.3f}) "
          f"rms {float(np.sqrt(np.mean(ew ** 2))) if ew.size else float('nan'):.3f}; "
          f"reported although not visible in the water {not_wv_reported}")
    for dist in sorted(by_dist):
        r = by_dist[dist]
        e = np.asarray(by_dist_err.get(dist, []))
        print(f"  distance {dist:g} m: found {r[0]}/{r[1]} visible-in-water "
              f"({r[0] / max(r[1], 1):.3f}), {r[1]}/{r[2]} geometric visible in the water, rms "
              f"{float(np.sqrt(np.mean(e ** 2))) if e.size else float('nan'):.3f}")


    if bound is not None:
        n_views = sum(1 for fr in m["frames"][:a.frames] for cam in fr["files"]
                      if not (cam.endswith(("_mask", "_labels")) or cam.startswith("sonar")))
        for thr, (nv_b, nf_b) in by_bound.items():
            e = np.asarray(err_b[thr])
            rms_b = float(np.sqrt(np.mean(e ** 2))) if e.size else float("nan")
            print(f"VISIBLE-BY-BOUND (known-nuisance CRLB <= {thr:g} px; {views_b}/{n_views} "
                  f"views with a bound): {nv_b} corners; found {nf_b}/{nv_b} = "
                  f"{nf_b / max(nv_b, 1):.3f} rms {rms_b:.3f} "
                  f"(<= 0.3 px: {float(np.mean(e <= 0.3)) if e.size else float('nan'):.3f})")


def _load_bounds(root: Path, m: dict[str, Any], a: argparse.Namespace
                 ) -> dict[tuple[int, str], dict[str, float]]:
    """``{(frame, camera): {corner id: known-nuisance bound (px)}}`` from the ``--bound``
    cache; with ``--bound-compute`` the views it lacks computed (``bound_optical_corners.
    view_bound``) and written back."""
    path = Path(a.bound)
    rows: list[dict[str, Any]] = []
    if path.is_file():
        try:
            rows = json.loads(path.read_text())
            out = {(int(r["frame"]), str(r["camera"])): {} for r in rows}
            for r in rows:
                out[(int(r["frame"]), str(r["camera"]))][str(r["id"])] = float(r["known"])
        except (ValueError, KeyError, TypeError) as exc:
            raise SystemExit(f"{path}: not a bound_optical_corners.py --out file ({exc})"
                             ) from exc
    else:
        out = {}
    if a.bound_compute:
        sys.path.insert(0, str(Path(__file__).parent))
        from bound_optical_corners import view_bound  # the bound script's machinery
        from sonoptic.sim.scene import PhantomPose, Scene

        scene = from_mapping(Scene, m["scene"])
        added = 0
        for fr in m["frames"][:a.frames]:
            pose = from_mapping(PhantomPose, fr["pose"])
            truth = {c["id"]: c for c in fr["truth"]["corners"]}
            for cam in scene.rig.cameras:
                key = (int(fr["index"]), cam.name)
                if key in out:
                    continue
                vb = view_bound(scene, pose, cam)
                out[key] = {}
                for cid, b in vb.items():
                    tc = truth.get(cid)
                    if tc is None or not tc["cameras"][cam.name]["visible"]:
                        continue
                    out[key][cid] = float(b["known"])
                    rows.append({"frame": key[0], "camera": cam.name, "id": cid,
                                 "distance_m": float(fr["pose"].get("distance_m", "nan")),
                                 **{k: float(v) for k, v in b.items()}})
                added += 1
        if added:
            path.write_text(json.dumps(rows, indent=0))
            print(f"{path}: {added} views' bounds added", flush=True)
    return out


if __name__ == "__main__":
    main()
