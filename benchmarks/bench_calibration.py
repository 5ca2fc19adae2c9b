"""Benchmarks of calibration: corner detection per 1080p frame, the whole 28-pose calibration,
and the honesty of the nonlinear method's uncertainties over many noise seeds.

    python benchmarks/bench_calibration.py [--dataset DIR] [--seeds N] [--skip-detect]
    python benchmarks/bench_calibration.py --auto-seeds N [--cache DIR]

Without ``--dataset`` the 28 article poses are simulated into a temporary folder
(1920x1080, ~40 s). The coverage study calibrates from the true corners plus picking
noise (0.3 px, 0.1 deg, 1 cm; a fresh noise seed each time) and counts how often the true
error of each parameter lies within 1 and 2 reported sigmas.

``--auto-seeds N`` measures the same coverage on the fully automatic path instead: the 28
poses simulated with seeds 0..N-1 (``sonoptic simulate --seed k``) into ``--cache``
(default ``/tmp/sonoptic-bench-calibration``), corners detected once per dataset and
kept there (``detections.pkl``, reused on the next run), then calibrated from them.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).parent.parent))

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from tests.calibration.conftest import truth_points  # noqa: E402

from _util import median_ms, print_table  # noqa: E402
from sonoptic.calibration.model import SonarCalibration  # noqa: E402
from sonoptic.calibration.optical_corners import detect_optical_corners  # noqa: E402
from sonoptic.calibration.pipeline import (  # noqa: E402
    calibrate_dataset,
    calibrate_observations,
    load_dataset_views,
)
from sonoptic.calibration.sonar_corners import detect_sonar_corners  # noqa: E402
from sonoptic.calibration.truth import load_manifest, rig_calibration_from_truth  # noqa: E402
from sonoptic.io.native import open_npz  # noqa: E402
from sonoptic.sim import ARTICLE_POSES, Scene, write_dataset  # noqa: E402

PARAMS = ("roll", "pitch", "yaw", "tx", "ty", "tz")


def _errors(res: dict, truth) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    out = {}
    for cam, e in res["camera_to_sonar"].items():
        t = truth.cameras[cam].camera_to_sonar
        tr, ta = t.translation_m, t.rotation_deg()
        err = np.r_[[e["rotation_deg"][k] - ta[k] for k in ("roll", "pitch", "yaw")],
                    np.asarray(e["translation_m"]) - tr]
        sig = np.r_[[e["sigma"]["rotation_deg"][k] for k in ("roll", "pitch", "yaw")],
                    e["sigma"]["translation_m"]]
        out[cam] = (err, sig)
    return out


def _coverage_table(title: str, results: list[dict], truth_of: list) -> None:
    within1 = {p: 0 for p in PARAMS}
    within2 = {p: 0 for p in PARAMS}
    worst = {p: 0.0 for p in PARAMS}
    n = 0
    for res, truth in zip(results, truth_of, strict=True):
        for _cam, (err, sig) in _errors(res, truth).items():
            n += 1
            z = np.abs(err) / sig
            for k, p in enumerate(PARAMS):
                within1[p] += int(z[k] <= 1)
                within2[p] += int(z[k] <= 2)
                worst[p] = max(worst[p], abs(err[k]) * (1 if k < 3 else 100))
    print(f"\n## {title} ({n} estimates per parameter)")
    print(f"{'param':<6} {'within 1 sigma':>15} {'within 2 sigma':>15} {'worst error':>12}")
    for p in PARAMS:
        unit = "deg" if p in ("roll", "pitch", "yaw") else "cm"
        print(f"{p:<6} {within1[p] / max(n, 1):>15.2f} {within2[p] / max(n, 1):>15.2f} "
              f"{worst[p]:>8.3f} {unit}")


def auto_coverage(n_seeds: int, cache: Path) -> None:
    """Coverage of the fully automatic path over simulated seeds (detections cached)."""
    import pickle

    results, truths = [], []
    for seed in range(n_seeds):
        ds = cache / f"article_seed{seed}"
        if not (ds / "manifest.json").is_file():
            t0 = time.perf_counter()
            write_dataset(ds, Scene(), list(ARTICLE_POSES), seed=seed)
            print(f"seed {seed}: simulated in {time.perf_counter() - t0:.0f} s", flush=True)
        det = ds / "detections.pkl"
        if det.is_file():
            views, sizes, phantom = pickle.loads(det.read_bytes())
        else:
            t0 = time.perf_counter()
            views, _m, phantom, sizes = load_dataset_views(ds, detect=True)
            det.write_bytes(pickle.dumps((views, sizes, phantom)))
            print(f"seed {seed}: corners detected in {time.perf_counter() - t0:.0f} s "
                  f"(cached in {det})", flush=True)
        manifest, _ = load_manifest(ds)
        truth = rig_calibration_from_truth(manifest)
        s = manifest["scene"]["rig"]["sonar"]
        sonar = SonarCalibration(name=s["name"],
                                 vertical_aperture_rad=math.radians(s["vertical_aperture_deg"]),
                                 n_beams=s["n_beams"], fov_rad=math.radians(s["fov_deg"]))
        t0 = time.perf_counter()
        res = calibrate_observations(views, phantom, sizes, sonar=sonar, truth=truth).to_json()
        dt = time.perf_counter() - t0
        results.append(res)
        truths.append(truth)
        print(f"seed {seed} ({dt:.1f} s): " + ", ".join(
            f"{c}: {np.linalg.norm(e[3:]) * 100:.2f} cm, r/p/y "
            f"{abs(e[0]):.3f}/{abs(e[1]):.3f}/{abs(e[2]):.3f} deg "
            f"(sigma t {np.linalg.norm(sg[3:]) * 100:.2f} cm, p {sg[1]:.3f} deg)"
            for c, (e, sg) in _errors(res, truth).items()), flush=True)
    _coverage_table(f"automatic path: coverage over {n_seeds} simulated seeds x 2 cameras",
                    results, truths)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", help="an existing 28-pose dataset folder")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--skip-detect", action="store_true")
    ap.add_argument("--auto-seeds", type=int, default=0,
                    help="coverage of the automatic path over this many simulated seeds")
    ap.add_argument("--cache", default="/tmp/sonoptic-bench-calibration",
                    help="folder for the --auto-seeds datasets and their cached detections")
    args = ap.parse_args()
    if args.auto_seeds:
        auto_coverage(args.auto_seeds, Path(args.cache))
        return
    tmp = None
    if args.dataset:
        ds = Path(args.dataset)
    else:
        tmp = tempfile.TemporaryDirectory()
        ds = Path(tmp.name) / "article"
        write_dataset(ds, Scene(), list(ARTICLE_POSES), seed=0)
    manifest, _ = load_manifest(ds)
    truth = rig_calibration_from_truth(manifest)
    rows: list[tuple[str, float, str]] = []
    img = cv2.imread(str(ds / manifest["frames"][7]["files"]["camera1"]))[..., ::-1].copy()
    rows.append(("optical corners 1920x1080", median_ms(lambda: detect_optical_corners(img),
                                                        repeat=10, warmup=1), "one frame"))
    src = open_npz(ds / "sonar.npz")
    frame = src[7]
    rows.append(("sonar corners 768x1500", median_ms(lambda: detect_sonar_corners(frame),
                                                     repeat=3, warmup=0), "one ping"))
    pts = truth_points(manifest, ds / "bench_points.csv", seed=0)
    t0 = time.perf_counter()
    calibrate_dataset(ds, points=pts, detect=False)
    rows.append(("calibrate 28 poses (points)", (time.perf_counter() - t0) * 1e3,
                 "nonlinear, hand-picked points, intrinsics in water"))
    if not args.skip_detect:
        t0 = time.perf_counter()
        res = calibrate_dataset(ds)
        rows.append(("calibrate 28 poses (detect)", (time.perf_counter() - t0) * 1e3,
                     "nonlinear, automatic corners"))
        print("automatic corners:", {c: (round(d["rms_px"], 3), round(d["found_fraction"], 3))
                                     for c, d in res.to_json()["cameras"].items()},
              res.to_json()["sonar"])
    print_table("calibration", rows)
    results = []
    for seed in range(1, args.seeds + 1):
        pts = truth_points(manifest, ds / "bench_points.csv", seed=seed)
        t0 = time.perf_counter()
        res = calibrate_dataset(ds, points=pts, detect=False).to_json()
        dt = time.perf_counter() - t0
        results.append(res)
        print(f"seed {seed} ({dt:.1f} s): " + ", ".join(
            f"{c}: {np.linalg.norm(e[3:]) * 100:.2f} cm, r/p/y "
            f"{abs(e[0]):.3f}/{abs(e[1]):.3f}/{abs(e[2]):.3f} deg"
            for c, (e, _s) in _errors(res, truth).items()), flush=True)
    _coverage_table(f"coverage over {args.seeds} seeds x 2 cameras", results,
                    [truth] * len(results))
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
