"""Calibration on rigs and waters other than the article's, both methods side by side.

    python benchmarks/bench_calibration_rigs.py [--rigs NAME,...] [--cache DIR] [--seed S]
                                                [--size WxH]

Each rig is simulated once into ``--cache`` (default ``/tmp/sonoptic-bench-rigs``; 28 poses
at 1920x1080, ~1 min each) and calibrated fully automatically (corners detected in
every frame and ping) with the nonlinear method and the article's (Eq. 7-8). Printed per
rig and camera: the optical corners found among the visible ones and their RMS against
the simulator's truth, the sonar corners' found fraction and accuracy, the reprojection
RMS, and the camera-to-sonar errors of both methods with the nonlinear method's sigmas.
When the automatic optical corners miss more than 10 % of the visible ones, the
rig is also calibrated from hand-picked optical corners (truth + 0.3 px noise) and the
automatic sonar corners, as a user would.

Rigs (``--rigs``):

``article``
    the article's rig and poses in the default tank water;
``wide-harbour``
    0.9 m baseline, other focal lengths and distortion, yawed/rolled camera mounts, a
    512-beam 90 deg sonar with a 14 deg aperture tilted -12 deg, greener hazier water;
``toe-in-turbid``
    0.5 m toed-in cameras, a sonar 0.22 m above them tilted -20 deg, the ``turbid``
    preset; the phantom 2.5-4 m away (beyond that turbid water hides it).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).parent.parent / "src"))

import numpy as np  # noqa: E402

from sonoptic.calibration.model import SonarCalibration  # noqa: E402
from sonoptic.calibration.pipeline import (  # noqa: E402
    FOOTPRINT_YAW_DEFAULT,
    FOOTPRINT_YAW_MODES,
    CameraView,
    View,
    calibrate_observations,
    load_dataset_views,
)
from sonoptic.calibration.truth import rig_calibration_from_truth  # noqa: E402
from sonoptic.sim import (  # noqa: E402
    ARTICLE_POSES,
    WATER_PRESETS,
    PhantomPose,
    Rig,
    Scene,
    Water,
    write_dataset,  # noqa: E402
)
from sonoptic.sim.scene import Camera, Mount, Sonar  # noqa: E402

#: Greener and hazier than the tank, clearer than ``turbid``.
HARBOUR = Water(attenuation_per_m_rgb=(0.70, 0.20, 0.30),
                backscatter_per_m_rgb=(0.40, 0.22, 0.28),
                veiling_light_rgb=(0.03, 0.32, 0.24), downwelling_per_m_rgb=(0.6, 0.15, 0.25),
                forward_scatter_mrad_per_m=1.0, volume_backscatter=0.004,
                sound_speed_mps=1505.0)

ROTATIONS = (0.0, -15.0, -30.0, -45.0, 15.0, 30.0, 45.0)


def _wide_harbour() -> tuple[Scene, list[PhantomPose]]:
    cams = (Camera(name="camera1", fx=1200.0, fy=1195.0, cx=955.0, cy=545.0,
                   distortion=(0.05, -0.02, 0.0002, 0.0001, 0.0),
                   mount=Mount((-0.45, 0.08, 0.10), yaw_deg=4.0, tilt_deg=-18.0,
                               roll_deg=1.5)),
            Camera(name="camera2", fx=1210.0, fy=1212.0, cx=963.0, cy=536.0,
                   distortion=(0.06, -0.03, -0.0002, 0.0002, 0.0),
                   mount=Mount((0.45, 0.08, 0.10), yaw_deg=-4.0, tilt_deg=-15.0,
                               roll_deg=-1.0)))
    sonar = Sonar(n_beams=512, fov_deg=90.0, vertical_aperture_deg=14.0,
                  mount=Mount((0.0, 0.0, 0.0), tilt_deg=-12.0))
    rig = dataclasses.replace(Rig(), cameras=cams, sonar=sonar)
    poses = [PhantomPose(depth_m=1.9, distance_m=d, rotation_deg=a)
             for d in (4.5, 5.0, 5.5, 6.0) for a in ROTATIONS]
    return Scene(water=HARBOUR, rig=rig), poses


def _toe_in_turbid() -> tuple[Scene, list[PhantomPose]]:
    cams = (Camera(name="camera1", fx=1300.0, fy=1300.0,
                   mount=Mount((-0.25, 0.0, 0.0), -2.0, -18.0, 0.0)),
            Camera(name="camera2", fx=1310.0, fy=1305.0, cx=955.0, cy=542.0,
                   distortion=(0.08, -0.04, 0.0, 0.0, 0.0),
                   mount=Mount((0.25, 0.0, 0.0), 2.0, -18.0, 0.0)))
    base = Rig()
    sonar = dataclasses.replace(base.sonar, mount=Mount((0.0, 0.02, 0.22), 0.0, -20.0, 0.0))
    rig = dataclasses.replace(base, cameras=cams, sonar=sonar)
    poses = [PhantomPose(depth_m=1.6, distance_m=d, rotation_deg=a)
             for d in (2.5, 3.0, 3.5, 4.0) for a in ROTATIONS]
    return Scene(water=WATER_PRESETS["turbid"], rig=rig), poses


RIGS = {
    "article": lambda: (Scene(), list(ARTICLE_POSES)),
    "wide-harbour": _wide_harbour,
    "toe-in-turbid": _toe_in_turbid,
}


def _optical_accuracy(views: list[View], cam: str) -> tuple[int, int, float, int]:
    """(found, visible, RMS px against the truth, views with a detection)."""
    found = vis = with_det = 0
    err: list[float] = []
    for v in views:
        truth = {c["id"]: c for c in (v.truth or {}).get("corners", [])}
        cv_ = v.cameras.get(cam)
        got = dict(zip(cv_.ids, cv_.uv, strict=True)) if cv_ is not None else {}
        with_det += bool(got)
        for cid, c in truth.items():
            if not (c["optical"] and c["cameras"][cam]["visible"]):
                continue
            vis += 1
            if cid in got:
                found += 1
                err.append(float(np.linalg.norm(got[cid] - np.asarray(c["cameras"][cam]["uv"]))))
    rms = float(np.sqrt(np.mean(np.square(err)))) if err else math.nan
    return found, vis, rms, with_det


def _sonar_accuracy(views: list[View]) -> tuple[int, float, float]:
    """(pings with corners, bearing RMS deg, range RMS cm) against the truth."""
    db: list[float] = []
    dr: list[float] = []
    n = 0
    for v in views:
        if v.sonar is None:
            continue
        n += 1
        truth = {c["id"]: c["sonar_polar"] for c in (v.truth or {}).get("corners", [])}
        for i, cid in enumerate(v.sonar.ids):
            db.append(math.degrees(v.sonar.bearing_rad[i] - truth[cid]["bearing_rad"]))
            dr.append(100 * (v.sonar.range_m[i] - truth[cid]["range_m"]))
    return (n, float(np.sqrt(np.mean(np.square(db)))) if db else math.nan,
            float(np.sqrt(np.mean(np.square(dr)))) if dr else math.nan)


def _picked_optical(views: list[View], cams: list[str], seed: int) -> list[View]:
    """The views with the optical corners replaced by truth + 0.3 px noise."""
    rng = np.random.default_rng(seed)
    out = []
    for v in views:
        nv = View(v.index, v.name, dict(v.cameras), v.sonar, v.truth)
        for cam in cams:
            ids, uv = [], []
            for c in (v.truth or {}).get("corners", []):
                if c["optical"] and c["cameras"][cam]["visible"]:
                    ids.append(c["id"])
                    uv.append(np.asarray(c["cameras"][cam]["uv"]) + rng.normal(0, 0.3, 2))
            if ids:
                nv.cameras[cam] = CameraView(ids, np.array(uv), np.full(len(ids), 0.3))
        out.append(nv)
    return out


def _row(label: str, res: dict[str, Any], cam: str) -> str:
    e = res["camera_to_sonar"][cam]
    err, sig = e.get("error", {}), e.get("sigma")
    r = err.get("rotation_deg", {})
    line = (f"  {label:<22} reproj {res['cameras'][cam]['rms_px']:.3f} px  "
            f"t err {100 * err.get('translation_m', math.nan):5.2f} cm  "
            f"roll {r.get('roll', math.nan):.3f} pitch {r.get('pitch', math.nan):.3f} "
            f"yaw {r.get('yaw', math.nan):.3f} deg")
    if sig:
        sr = sig["rotation_deg"]
        line += (f"  (sigma t {100 * float(np.linalg.norm(sig['translation_m'])):.2f} cm, "
                 f"r/p/y {sr['roll']:.3f}/{sr['pitch']:.3f}/{sr['yaw']:.3f})")
    return line


def run(name: str, cache: Path, seed: int, size: tuple[int, int] | None,
        dump: bool = False, footprint_yaw: str = FOOTPRINT_YAW_DEFAULT) -> None:
    scene, poses = RIGS[name]()
    ds = cache / (f"{name}_seed{seed}" + ("" if size is None else f"_{size[0]}x{size[1]}"))
    if not (ds / "manifest.json").is_file():
        t0 = time.perf_counter()
        write_dataset(ds, scene, poses, seed=seed, camera_size=size)
        print(f"{name}: simulated {len(poses)} poses in {time.perf_counter() - t0:.0f} s",
              flush=True)
    t0 = time.perf_counter()
    views, manifest, phantom, sizes = load_dataset_views(ds, detect=True)
    t_detect = time.perf_counter() - t0
    if dump:
        import pickle

        (ds / "views.pkl").write_bytes(pickle.dumps((views, manifest, phantom, sizes)))
    truth = rig_calibration_from_truth(manifest)
    s = manifest["scene"]["rig"]["sonar"]
    sonar = SonarCalibration(name=s["name"],
                             vertical_aperture_rad=math.radians(s["vertical_aperture_deg"]),
                             n_beams=s["n_beams"], fov_rad=math.radians(s["fov_deg"]))
    cams = sorted(sizes)
    n_s, rb, rr = _sonar_accuracy(views)
    print(f"\n## {name} ({len(views)} poses, {manifest['scene']['water']['attenuation_per_m_rgb']}"
          f" attenuation; detection {t_detect:.1f} s)")
    print(f"sonar corners: {n_s}/{len(views)} pings, bearing RMS {rb:.3f} deg, "
          f"range RMS {rr:.2f} cm")
    covered = {}
    for cam in cams:
        f, nv, rms, wd = _optical_accuracy(views, cam)
        covered[cam] = f / max(nv, 1)
        print(f"{cam}: optical corners {f}/{nv} visible = {f / max(nv, 1):.3f}, RMS {rms:.3f} px"
              f", {wd}/{len(views)} views with corners")
    sets = [("automatic", views)]
    if min(covered.values()) < 0.9:
        sets.append(("picked optical + auto sonar", _picked_optical(views, cams, seed)))
    for label, vs in sets:
        out = {}
        for method in ("nonlinear", "article"):
            t0 = time.perf_counter()
            try:
                out[method] = (calibrate_observations(vs, phantom, sizes, sonar=sonar,
                                                      truth=truth, method=method,
                                                      footprint_yaw=footprint_yaw).to_json(),
                               time.perf_counter() - t0)
            except Exception as exc:  # noqa: BLE001 - a benchmark reports and goes on
                print(f"  {label}, {method}: {type(exc).__name__}: {exc}")
        if "nonlinear" in out:
            js = out["nonlinear"][0]["sonar"]
            rc = js.get("recheck")
            print(f"{label}: sonar found {js['found_fraction']:.3f}"
                  + (f", re-detected {rc['replaced']}, left out {rc['excluded']}, found at "
                     f"the cameras' plate {rc.get('recovered', [])}" if rc else ""))
        for cam in cams:
            print(f"{cam}, {label}:")
            for method, (res, dt) in out.items():
                print(_row(f"{method} ({dt:.1f} s)", res, cam))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rigs", default="article,wide-harbour,toe-in-turbid")
    ap.add_argument("--cache", default="/tmp/sonoptic-bench-rigs")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--size", default=None, help="camera size WxH (default: the rig's)")
    ap.add_argument("--dump", action="store_true",
                    help="keep the detected views in DATASET/views.pkl (for profiling)")
    ap.add_argument("--footprint-yaw", default=FOOTPRINT_YAW_DEFAULT, choices=FOOTPRINT_YAW_MODES,
                    help="the footprint refinement's yaw: fitted (refit, the default), held "
                         "unless the solve's is weak (ratio) or combined with the solve's "
                         "(combine)")
    a = ap.parse_args()
    size = tuple(int(x) for x in a.size.split("x")) if a.size else None
    for name in a.rigs.split(","):
        if name not in RIGS:
            ap.error(f"--rigs: unknown rig {name!r}; expected some of {sorted(RIGS)}")
        run(name, Path(a.cache), a.seed, size, a.dump,  # type: ignore[arg-type]
            a.footprint_yaw)


if __name__ == "__main__":
    main()
