"""Shared simulated datasets for the calibration tests (rendered once per session)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from sonoptic.calibration.points import PickedPoint, write_points
from sonoptic.calibration.truth import plate_pose_from_truth
from sonoptic.sim import PhantomPose, Scene, write_dataset

#: 10 poses spanning the article's distances and rotations (fewer than 28 to keep it short).
POSES = [PhantomPose(depth_m=z, distance_m=d, rotation_deg=a)
         for z, d, a in ((2.0, 4.5, 0.0), (2.0, 4.5, -30.0), (2.0, 4.5, 45.0),
                         (2.2, 5.0, 15.0), (2.2, 5.0, -45.0), (2.2, 5.5, 0.0),
                         (2.2, 5.5, 30.0), (2.2, 6.0, -15.0), (2.2, 6.0, 45.0),
                         (2.2, 5.0, -30.0))]


def truth_points(manifest: dict, path: Path, *, seed: int = 0, sigma_px: float = 0.3,
                 sigma_bearing_deg: float = 0.1, sigma_range_m: float = 0.01) -> Path:
    """A hand-picked points file: the true corners plus Gaussian picking noise."""
    rng = np.random.default_rng(seed)
    pts = []
    for fr in manifest["frames"]:
        for c in fr["truth"]["corners"]:
            for cam, o in c["cameras"].items():
                if c["optical"] and o["visible"]:
                    u, v = np.asarray(o["uv"]) + rng.normal(0.0, sigma_px, 2)
                    pts.append(PickedPoint(fr["index"], cam, c["id"], float(u), float(v),
                                           sigma_px=sigma_px))
            sp = c["sonar_polar"]
            if c["sonar"] and sp["visible"]:
                pts.append(PickedPoint(
                    fr["index"], "sonar", c["id"],
                    bearing_deg=math.degrees(sp["bearing_rad"]) + rng.normal(0, sigma_bearing_deg),
                    range_m=sp["range_m"] + rng.normal(0, sigma_range_m),
                    sigma_bearing_deg=sigma_bearing_deg, sigma_range_m=sigma_range_m))
    return write_points(path, pts)


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """10 poses of the default rig and tank water at 640x360 (intrinsics scaled)."""
    out = tmp_path_factory.mktemp("calib_ds")
    write_dataset(out, Scene(), POSES, seed=3, camera_size=(640, 360))
    return out


@pytest.fixture(scope="session")
def other_rig_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Another rig in turbid water: other intrinsics, a 0.9 m baseline, yawed and rolled
    camera mounts, a 90 deg / 14 deg sonar tilted differently; 8 poses at 640x360."""
    import dataclasses

    from sonoptic.sim.scene import WATER_PRESETS, Camera, Mount, Rig, Sonar

    cams = (Camera(name="camera1", fx=1200.0, fy=1195.0, cx=955.0, cy=545.0,
                   distortion=(0.05, -0.02, 0.0002, 0.0001, 0.0),
                   mount=Mount((-0.45, 0.08, 0.10), yaw_deg=4.0, tilt_deg=-20.0, roll_deg=1.5)),
            Camera(name="camera2", fx=1210.0, fy=1212.0, cx=963.0, cy=536.0,
                   distortion=(0.06, -0.03, -0.0002, 0.0002, 0.0),
                   mount=Mount((0.45, 0.08, 0.10), yaw_deg=-4.0, tilt_deg=-15.0, roll_deg=-1.0)))
    sonar = Sonar(n_beams=256, fov_deg=90.0, vertical_aperture_deg=14.0,
                  mount=Mount((0.0, 0.0, 0.0), tilt_deg=-12.0), n_elevation_samples=6)
    rig = dataclasses.replace(Rig(), cameras=cams, sonar=sonar)
    scene = Scene(water=WATER_PRESETS["turbid"], rig=rig)
    poses = [PhantomPose(depth_m=1.8, distance_m=d, rotation_deg=a)
             for d, a in ((4.5, 0.0), (4.5, 30.0), (5.0, -30.0), (5.0, 45.0), (5.5, -15.0),
                          (5.5, 15.0), (6.0, -45.0), (6.0, 0.0))]
    out = tmp_path_factory.mktemp("calib_other")
    write_dataset(out, scene, poses, seed=4, camera_size=(640, 360))
    return out


def truth_plate_pose(fr) -> tuple[np.ndarray, np.ndarray]:
    """The plate's pose in the sonar frame from the simulator's corner truth."""
    return plate_pose_from_truth(fr.truth)
