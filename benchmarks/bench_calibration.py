"""Benchmarks of calibration: corner detection per 1080p frame, the whole 28-pose calibration,
and the honesty of the nonlinear method's uncertainties over many noise seeds.

    python benchmarks/bench_calibration.py [--dataset DIR] [--seeds N] [--skip-detect]
                                           [--sonar-only]
    python benchmarks/bench_calibration.py --auto-seeds N [--cache DIR] [--no-footprint]
                                           [--footprint-yaw refit|ratio|combine]
                                           [--poses article|spread|FILE]

Without ``--dataset`` the 28 article poses are simulated into a temporary folder
(1920x1080, ~40 s). The coverage study calibrates from the true corners plus picking
noise (0.3 px, 0.1 deg, 1 cm; a fresh noise seed each time) and counts how often the true
error of each parameter lies within 1 and 2 reported sigmas. ``--sonar-only`` times the
sonar corner detector on every ping of the dataset (median wall and CPU time, found
fraction, bearing/range RMS against the truth) and stops.

``--auto-seeds N`` measures the same coverage on the fully automatic path instead: the 28
poses simulated with seeds 0..N-1 (``sonoptic simulate --seed k``) into ``--cache``
(default ``/tmp/sonoptic-bench-calibration``), corners detected once per dataset and
kept there (``detections.pkl``, reused on the next run), then calibrated from them, with
the raw pings read from each dataset for the camera-informed footprint refinement
(``--no-footprint``: the corners-only solve). ``--poses`` picks the pose plan simulated
(``sonoptic simulate --poses``; default the article's): ``spread`` renders into
``--cache``/``spread_seedK`` instead of ``article_seedK`` (a file into ``<stem>_seedK``).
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
    FOOTPRINT_YAW_DEFAULT,
    FOOTPRINT_YAW_MODES,
    calibrate_dataset,
    calibrate_observations,
    load_dataset_views,
)
from sonoptic.calibration.sonar_corners import detect_sonar_corners  # noqa: E402
from sonoptic.calibration.truth import load_manifest, rig_calibration_from_truth  # noqa: E402
from sonoptic.io.native import open_npz  # noqa: E402
from sonoptic.sim import ARTICLE_POSES, POSE_PLANS, Scene, load_poses, write_dataset  # noqa: E402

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


def _sonar_pings(ds: Path, manifest: dict) -> None:
    """Sonar corner detection on every ping: median wall / CPU ms, found, accuracy."""
    from sonoptic.sim.config import from_mapping
    from sonoptic.sim.scene import Phantom

    phantom = from_mapping(Phantom, manifest["scene"]["phantom"])
    src = open_npz(ds / "sonar.npz")
    detect_sonar_corners(src[0], phantom=phantom)  # warm-up (imports, texture)
    wall, cpu, eb, er, found = [], [], [], [], 0
    z_pose: list[tuple[float, float]] = []  # pose-level: mean error / its sigma
    for k, fr in enumerate(manifest["frames"]):
        ping = src[k]
        t0, c0 = time.perf_counter(), time.process_time()
        res = detect_sonar_corners(ping, phantom=phantom)
        wall.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
        truth = {c["id"]: c["sonar_polar"] for c in fr["truth"]["corners"]}
        found += int(res.found)
        db = np.array([res.bearing_rad[i] - truth[c]["bearing_rad"]
                       for i, c in enumerate(res.ids)])
        d_r = np.array([res.range_m[i] - truth[c]["range_m"] for i, c in enumerate(res.ids)])
        eb += list(np.degrees(db))
        er += list(d_r)
        if res.found and res.covariance is not None:
            n = len(res.ids)
            w = np.full(n, 1.0 / n)
            cov = res.covariance
            z_pose.append((float(db.mean() / math.sqrt(w @ cov[:n, :n] @ w)),
                           float(d_r.mean() / math.sqrt(w @ cov[n:, n:] @ w))))
    src.close()
    n = len(wall)
    print_table("sonar corners per ping", [
        ("wall, median", float(np.median(wall)), f"{n} pings, max {max(wall):.0f} ms"),
        ("CPU, median", float(np.median(cpu)), "process time, one thread"),
    ])
    e_b, e_r = np.asarray(eb), np.asarray(er)
    print(f"found {found}/{n}; bearing RMS {np.sqrt(np.mean(e_b ** 2)):.3f} deg "
          f"(mean {e_b.mean():+.3f}), range RMS {np.sqrt(np.mean(e_r ** 2)) * 100:.2f} cm "
          f"(mean {e_r.mean() * 100:+.2f})")
    z = np.abs(np.asarray(z_pose))
    if z.size:
        print(f"pose-level errors (mean over a ping's corners, against the covariance) within "
              f"2 sigma: bearing {np.mean(z[:, 0] <= 2):.2f}, range {np.mean(z[:, 1] <= 2):.2f}; "
              f"within 1 sigma: {np.mean(z[:, 0] <= 1):.2f}, {np.mean(z[:, 1] <= 1):.2f}")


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


def auto_coverage(n_seeds: int, cache: Path, footprint: bool = True,
                  footprint_yaw: str = FOOTPRINT_YAW_DEFAULT, sonar_recover: bool = False,
                  poses: str = "article") -> None:
    """Coverage of the fully automatic path over simulated seeds (detections cached)."""
    import pickle

    plan = poses if poses in POSE_PLANS else Path(poses).stem
    results, truths = [], []
    for seed in range(n_seeds):
        ds = cache / f"{plan}_seed{seed}"
        if not (ds / "manifest.json").is_file():
            t0 = time.perf_counter()
            write_dataset(ds, Scene(), load_poses(poses), seed=seed)
            print(f"seed {seed}: simulated in {time.perf_counter() - t0:.0f} s", flush=True)
        det = ds / "detections.pkl"
        if det.is_file():
            views, sizes, phantom = pickle.loads(det.read_bytes())
        else:
            t0 = time.perf_counter()
            views, _m, phantom, sizes = load_dataset_views(ds, detect=True)
            for v in views:  # the raw pings are re-read from the dataset, not cached
                if v.sonar is not None:
                    v.sonar.frame = None
                v.sonar_ping = None
            det.write_bytes(pickle.dumps((views, sizes, phantom)))
            print(f"seed {seed}: corners detected in {time.perf_counter() - t0:.0f} s "
                  f"(cached in {det})", flush=True)
        manifest, _ = load_manifest(ds)
        if footprint:
            # the raw pings for the camera-informed footprint refinement (not pickled)
            from sonoptic.io.native import open_npz

            src = open_npz(ds / manifest["sonar_file"])
            for k, v in enumerate(views):
                if v.sonar is not None and k < len(src):
                    v.sonar.frame = src[k]
                elif k < len(src):  # no plate found: kept for the seeded re-detection
                    v.sonar_ping = src[k]
            src.close()
        truth = rig_calibration_from_truth(manifest)
        s = manifest["scene"]["rig"]["sonar"]
        sonar = SonarCalibration(name=s["name"],
                                 vertical_aperture_rad=math.radians(s["vertical_aperture_deg"]),
                                 n_beams=s["n_beams"], fov_rad=math.radians(s["fov_deg"]))
        t0 = time.perf_counter()
        res = calibrate_observations(views, phantom, sizes, sonar=sonar, truth=truth,
                                     footprint_refine=footprint,
                                     footprint_yaw=footprint_yaw,
                                     sonar_recover=sonar_recover).to_json()
        dt = time.perf_counter() - t0
        results.append(res)
        truths.append(truth)
        print(f"seed {seed} ({dt:.1f} s): " + ", ".join(
            f"{c}: {np.linalg.norm(e[3:]) * 100:.2f} cm, r/p/y "
            f"{abs(e[0]):.3f}/{abs(e[1]):.3f}/{abs(e[2]):.3f} deg "
            f"(sigma t {np.linalg.norm(sg[3:]) * 100:.2f} cm, p {sg[1]:.3f} deg)"
            for c, (e, sg) in _errors(res, truth).items()), flush=True)
        rc = res["sonar"].get("recheck")
        print(f"  sonar found {res['sonar']['found_fraction']:.3f}"
              + (f", re-detected {rc['replaced']}, left out {rc['excluded']}, found at the "
                 f"cameras' plate {rc.get('recovered', [])}" if rc else ""),
              flush=True)
    _coverage_table(f"automatic path ({plan} poses): coverage over {n_seeds} simulated "
                    "seeds x 2 cameras",
                    results, truths)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", help="an existing 28-pose dataset folder")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--skip-detect", action="store_true")
    ap.add_argument("--sonar-only", action="store_true",
                    help="time the sonar corner detector on every ping and stop")
    ap.add_argument("--no-footprint", action="store_true",
                    help="--auto-seeds without the camera-informed footprint refinement of "
                         "the translation (the corners-only solve)")
    ap.add_argument("--footprint-yaw", default=FOOTPRINT_YAW_DEFAULT, choices=FOOTPRINT_YAW_MODES,
                    help="--auto-seeds: the footprint refinement's yaw: fitted (refit, the "
                         "default), held unless the solve's is weak (ratio) or combined "
                         "with the solve's (combine)")
    ap.add_argument("--sonar-recover", action="store_true",
                    help="--auto-seeds: also try the pings the sonar detector found no plate "
                         "in at the cameras' plate pose (calibrate_observations sonar_recover)")
    ap.add_argument("--auto-seeds", type=int, default=0,
                    help="coverage of the automatic path over this many simulated seeds")
    ap.add_argument("--cache", default="/tmp/sonoptic-bench-calibration",
                    help="folder for the --auto-seeds datasets and their cached detections")
    ap.add_argument("--poses", default="article", metavar="article|spread|FILE",
                    help="--auto-seeds: the pose plan simulated (sonoptic simulate --poses)")
    args = ap.parse_args()
    if args.auto_seeds:
        auto_coverage(args.auto_seeds, Path(args.cache), footprint=not args.no_footprint,
                      footprint_yaw=args.footprint_yaw, sonar_recover=args.sonar_recover,
                      poses=args.poses)
        return
    tmp = None
    if args.dataset:
        ds = Path(args.dataset)
    else:
        tmp = tempfile.TemporaryDirectory()
        ds = Path(tmp.name) / "article"
        write_dataset(ds, Scene(), list(ARTICLE_POSES), seed=0)
    manifest, _ = load_manifest(ds)
    if args.sonar_only:
        _sonar_pings(ds, manifest)
        return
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
