"""The rig-calibration model: angle convention, transforms, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sonoptic.calibration import (
    CalibrationError,
    CameraCalibration,
    CameraIntrinsics,
    Extrinsics,
    RigCalibration,
    euler_to_matrix,
    matrix_to_euler,
)
from sonoptic.sim import Rig, camera_pose, sonar_pose
from sonoptic.sim.geometry import camera_matrix


@pytest.mark.parametrize("angles", [(0.1, -0.3, 0.7), (-0.5, 0.2, -2.5), (0.0, 0.0, 0.0)])
def test_euler_round_trip(angles):
    assert np.allclose(matrix_to_euler(euler_to_matrix(*angles)), angles, atol=1e-12)


def _truth(rig: Rig, name: str) -> Extrinsics:
    cam, son = camera_pose(rig, name), sonar_pose(rig)
    r = son.rotation.T @ cam.rotation
    return Extrinsics(r, son.rotation.T @ (cam.translation - son.translation))


def test_rotation_deg_matches_the_simulator_mounts():
    rig = Rig()
    for cam in rig.cameras:
        ext = _truth(rig, cam.name)
        ang = ext.rotation_deg()
        # same yaw/roll mounts as the sonar in the default rig: the angles are tilt differences
        assert ang["pitch"] == pytest.approx(cam.mount.tilt_deg - rig.sonar.mount.tilt_deg,
                                             abs=1e-9)
        assert ang["yaw"] == pytest.approx(cam.mount.yaw_deg - rig.sonar.mount.yaw_deg, abs=1e-9)
        back = Extrinsics.from_camera_euler(*(math.radians(ang[k]) for k in
                                              ("roll", "pitch", "yaw")), ext.translation_m)
        assert np.allclose(back.rotation, ext.rotation, atol=1e-12)


def test_sonar_to_pixels_matches_the_simulator_projection():
    from sonoptic.sim.geometry import project_camera

    rig = Rig()
    cam = rig.cameras[0]
    calib = CameraCalibration(cam.name, CameraIntrinsics(camera_matrix(cam), cam.distortion,
                                                         (cam.width, cam.height)),
                              _truth(rig, cam.name))
    son = sonar_pose(rig)
    pts_s = np.array([[0.3, 5.0, -0.4], [-0.6, 4.5, 0.2], [0.0, 6.0, 0.0]])
    uv, front = calib.sonar_to_pixels(pts_s)
    ref_uv, _ = project_camera(son.to_world(pts_s), cam, camera_pose(rig, cam))
    assert front.all()
    assert np.allclose(uv, ref_uv, atol=1e-6)


def test_bad_values_are_named():
    with pytest.raises(CalibrationError, match="camera_matrix"):
        CameraIntrinsics(np.eye(2), np.zeros(5), (10, 10))
    with pytest.raises(CalibrationError, match="dist_coeffs"):
        CameraIntrinsics(np.eye(3), [np.nan] * 5, (10, 10))
    with pytest.raises(CalibrationError, match="rotation"):
        Extrinsics(np.diag([1.0, 1.0, -1.0]), np.zeros(3))
    rig = RigCalibration(cameras={})
    with pytest.raises(CalibrationError, match="'camera9'"):
        rig.camera("camera9")
