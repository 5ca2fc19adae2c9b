"""The footprint refinement at the TRUE plate poses: its own error and its bound.

    python benchmarks/bound_footprint.py DATASET [DATASET ...] [--camera NAME]
                                         [--threshold-cm 1.5] [--out F.jsonl]

For every simulated dataset (``sonoptic simulate``; only ``manifest.json`` and
``sonar.npz`` are read, so ``--size 96x54`` renders are enough) the camera-informed
footprint refinement of the calibration (``sonar_direct.fit_footprint_correction``, with
the pipeline's free components -- the rotation about the sonar's z axis and the
translation -- and its re-centrings, ``pipeline.FOOTPRINT_RECENTRE``) is started from
each view's TRUE plate pose (from the manifest's sonar-frame corners) instead of the
solve's. Its result is then what the pings' footprints alone say, with a perfect camera
side and a perfect start; in the calibration the same estimator starts from the solve.

Printed per dataset, for the camera ``--camera`` (its camera -> sonar translation error
is ``Q t_c + tau - t_c`` for the fitted correction ``(Q, tau)``):

* the fitted yaw (deg) and the camera's translation error (cm);
* the estimator's speckle-correlated sandwich (the detector's HAC estimate, *without*
  the x2 mismatch factor and the re-centred fits' scatter the calibration adds): a
  Cramer-Rao-type bound of this estimator at these pings;
* ``P(>thr)``: the probability that a Gaussian error with that covariance exceeds
  ``--threshold-cm`` in norm (Monte Carlo, 2e5 draws).

The summary gives the errors' scatter, their RMS pulls per axis against the sandwich,
how many datasets exceed the threshold, the mean ``P(>thr)`` under the sandwich and under
the sandwich scaled per axis by the observed RMS pulls (the efficient estimator's miss
rate if the sandwich is right, and with the realised scatter).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from sonoptic.calibration.pipeline import FOOTPRINT_RECENTRE
from sonoptic.calibration.sonar_direct import INFLATION, fit_footprint_correction
from sonoptic.calibration.truth import (
    load_manifest,
    plate_pose_from_truth,
    rig_calibration_from_truth,
)
from sonoptic.io.native import open_npz
from sonoptic.sim.config import from_mapping
from sonoptic.sim.scene import Phantom

FREE = (False, False, True, True, True, True)  # the pipeline's default ("refit")


def true_plate_pose(frame: dict) -> tuple[np.ndarray, np.ndarray]:
    """A view's plate pose in the sonar frame (target -> sonar, the target plane z = 0
    centred at the origin) from its truth corners' sonar-frame positions."""
    return plate_pose_from_truth(frame["truth"])


def p_exceed(cov: np.ndarray, thr: float, rng: np.random.Generator, n: int = 200_000) -> float:
    z = rng.multivariate_normal(np.zeros(3), cov, n)
    return float(np.mean(np.linalg.norm(z, axis=1) > thr))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("datasets", nargs="+", type=Path)
    ap.add_argument("--camera", default="camera1")
    ap.add_argument("--threshold-cm", type=float, default=1.5)
    ap.add_argument("--out", type=Path, help="append one JSON line per dataset")
    args = ap.parse_args()
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    thr = args.threshold_cm / 100.0
    errs, covs, probs = [], [], []
    for ds in args.datasets:
        manifest, _ = load_manifest(ds)
        src = open_npz(ds / manifest["sonar_file"])
        frames = [src[k] for k in range(len(manifest["frames"]))]
        poses = [true_plate_pose(fr) for fr in manifest["frames"]]
        phantom = from_mapping(Phantom, manifest["scene"]["phantom"])
        truth = rig_calibration_from_truth(manifest)
        if args.camera not in truth.cameras:
            print(f"{ds}: no camera {args.camera!r} (has {sorted(truth.cameras)})",
                  file=sys.stderr)
            return 2
        tc = truth.cameras[args.camera].camera_to_sonar.translation_m
        corr = fit_footprint_correction(frames, poses, phantom=phantom, free=FREE,
                                        recentre=FOOTPRINT_RECENTRE)
        q = Rotation.from_rotvec(corr.params[:3]).as_matrix()
        err = q @ tc + corr.params[3:] - tc
        sw = corr.sandwich(FREE) / INFLATION ** 2  # (rz, tx, ty, tz), x1
        lever = np.zeros((3, 4))
        lever[:, 0] = [-tc[1], tc[0], 0.0]  # d(camera position) / d(rz)
        lever[:, 1:] = np.eye(3)
        cov_t = lever @ sw @ lever.T
        p = p_exceed(cov_t, thr, rng)
        errs.append(err)
        covs.append(cov_t)
        probs.append(p)
        sd = np.sqrt(np.diag(cov_t)) * 100
        print(f"{ds.name}: yaw {math.degrees(corr.params[2]):+.3f} deg "
              f"(sd {math.degrees(math.sqrt(sw[0, 0])):.3f}), t error cm "
              f"{np.array2string(err * 100, precision=2)} |t| {np.linalg.norm(err) * 100:.2f}, "
              f"sd x1 {np.array2string(sd, precision=2)}, P(>{args.threshold_cm:g} cm) "
              f"{p:.3f}", flush=True)
        if args.out is not None:
            with args.out.open("a") as fh:
                fh.write(json.dumps({"dataset": str(ds), "params": corr.params.tolist(),
                                     "camera_t_error_m": err.tolist(),
                                     "sandwich_x1": sw.tolist(),
                                     "camera_t_cov_x1": cov_t.tolist(), "p_exceed": p})
                         + "\n")
    e = np.array(errs)
    var = np.array([np.diag(c) for c in covs])
    pull = np.sqrt(np.mean(e ** 2, axis=0) / np.mean(var, axis=0))
    scaled = [p_exceed(np.diag(pull) @ c @ np.diag(pull), thr, rng) for c in covs]
    n = np.linalg.norm(e, axis=1)
    print(f"\n{len(e)} datasets, camera {args.camera}: |t| mean {n.mean() * 100:.2f} cm, "
          f"max {n.max() * 100:.2f}; > {args.threshold_cm:g} cm: {int(np.sum(n > thr))}")
    print(f"errors cm mean {np.array2string(e.mean(0) * 100, precision=2)} "
          f"sd {np.array2string(e.std(0) * 100, precision=2)}; sandwich x1 sd "
          f"{np.array2string(np.sqrt(var.mean(0)) * 100, precision=2)}; RMS pulls "
          f"{np.array2string(pull, precision=2)}")
    print(f"P(|t| > {args.threshold_cm:g} cm) per dataset: sandwich {np.mean(probs):.3f} "
          f"({min(probs):.3f}-{max(probs):.3f}), scaled by the RMS pulls "
          f"{np.mean(scaled):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
