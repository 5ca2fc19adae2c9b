"""Fixtures: one simulated pose at a small camera size with its exact calibration."""

from __future__ import annotations

import pytest

from sonoptic.calibration.truth import rig_calibration_from_truth
from sonoptic.sim import PhantomPose, Scene, place_phantom, simulate_pose, sonar_pose


def truth_plane(scene, pose):
    from sonoptic.fusion import ScenePlane

    pl = place_phantom(scene.phantom, pose, scene.rig)
    sp = sonar_pose(scene.rig)
    return ScenePlane.from_point_normal(sp.to_sensor(pl.centre), sp.rotation.T @ pl.n)


@pytest.fixture(scope="session")
def sim_pose():
    scene = Scene()
    pose = PhantomPose(depth_m=2.2, distance_m=5.0, rotation_deg=15.0)
    fr = simulate_pose(scene, pose, index=3, camera_size=(960, 540))
    calib = rig_calibration_from_truth(fr)
    return scene, fr, calib, truth_plane(scene, pose)
