"""Calibration files: rig YAML, ROS camera_info, OpenCV FileStorage; the truth oracle."""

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
    SonarCalibration,
)
from sonoptic.calibration.io import (
    load_camera_info,
    load_intrinsics,
    load_opencv_yaml,
    load_rig_calibration,
    save_camera_info,
    save_opencv_yaml,
    save_rig_calibration,
)
from sonoptic.calibration.truth import rig_calibration_from_truth, rig_name_for
from sonoptic.sim import PhantomPose, Rig, Scene, camera_pose, simulate_pose, sonar_pose


def _intr(w: int = 1920, h: int = 1080) -> CameraIntrinsics:
    k = np.array([[1450.123456789, 0.0, 959.5 + 1e-7], [0.0, 1449.87654321, 539.5], [0, 0, 1]])
    return CameraIntrinsics(k, np.array([0.1, -0.05, 4e-4, -3e-4, 1e-3 / 3]), (w, h),
                            {"fx": 0.5, "fy": 0.25})


def _rig() -> RigCalibration:
    rng = np.random.default_rng(1)
    a = rng.normal(size=(6, 6))
    cov = a @ a.T * 1e-6
    ext1 = Extrinsics.from_camera_euler(0.01, -0.02, 0.003, [-0.3, 0.05, 0.12], cov)
    ext2 = Extrinsics.from_camera_euler(-0.001, 0.02, -0.003, [0.3, 0.05, 0.1])
    cams = {"camera1": CameraCalibration("camera1", _intr(), ext1,
                                         {"0000_d4.5": rng.normal(size=(3, 3))}),
            "camera2": CameraCalibration("camera2", _intr(), ext2)}
    return RigCalibration(cams, SonarCalibration(n_beams=768, fov_rad=math.radians(130)),
                          "nonlinear", "rig-abc", {"camera1": {"rms_px": 0.21}},
                          {"date": "2026-12-16T18:00:00+00:00", "note": "x"})


def test_rig_yaml_round_trip(tmp_path):
    rig = _rig()
    p = save_rig_calibration(tmp_path / "rig.yaml", rig)
    back = load_rig_calibration(p, expect_rig="rig-abc",
                                expect_image_sizes={"camera1": (1920, 1080)})
    assert back.rig_name == "rig-abc" and back.method == "nonlinear"
    for n, cam in rig.cameras.items():
        b = back.cameras[n]
        assert np.array_equal(b.intrinsics.camera_matrix, cam.intrinsics.camera_matrix)
        assert np.array_equal(b.intrinsics.dist_coeffs, cam.intrinsics.dist_coeffs)
        assert b.intrinsics.sigma == cam.intrinsics.sigma
        assert np.array_equal(b.camera_to_sonar.rotation, cam.camera_to_sonar.rotation)
        assert np.array_equal(b.camera_to_sonar.translation_m, cam.camera_to_sonar.translation_m)
        if cam.camera_to_sonar.covariance is None:
            assert b.camera_to_sonar.covariance is None
        else:
            assert np.array_equal(b.camera_to_sonar.covariance, cam.camera_to_sonar.covariance)
        assert set(b.plane_homographies) == set(cam.plane_homographies)
        for k, h in cam.plane_homographies.items():
            assert np.array_equal(b.plane_homographies[k], h)
    assert back.sonar == rig.sonar
    assert back.residuals == rig.residuals
    assert back.meta["date"] == "2026-12-16T18:00:00+00:00"
    assert back.meta["software_version"]
    text = p.read_text()
    for key in ("schema: sonoptic.rig_calibration/1", "rotation_deg", "sigma", "software"):
        assert key in text


def test_rig_yaml_refuses_another_rig_or_size(tmp_path):
    p = save_rig_calibration(tmp_path / "rig.yaml", _rig())
    with pytest.raises(CalibrationError, match=r"rig 'rig-abc', not for rig 'other'"):
        load_rig_calibration(p, expect_rig="other")
    with pytest.raises(CalibrationError, match=r"camera 'camera1'.*1920x1080.*1280x720"):
        load_rig_calibration(p, expect_image_sizes=(1280, 720))
    with pytest.raises(CalibrationError, match=r"no camera 'camera3'"):
        load_rig_calibration(p, expect_image_sizes={"camera3": (1920, 1080)})


@pytest.mark.parametrize(("old", "new", "match"), [
    ("schema: sonoptic.rig_calibration/1", "schema: x/1", "schema"),
    ("image_width: 1920", "image_width: -3", "image_width"),
    ("translation_m: [-0.3,", "translation_m: [.nan,", "translation_m"),
    ("method: nonlinear", "method: 7", "method"),
])
def test_rig_yaml_bad_values_are_named(tmp_path, old, new, match):
    p = save_rig_calibration(tmp_path / "rig.yaml", _rig())
    text = p.read_text()
    assert old in text
    p.write_text(text.replace(old, new, 1))
    with pytest.raises(CalibrationError, match=match):
        load_rig_calibration(p)


def test_rig_yaml_missing_and_garbage(tmp_path):
    with pytest.raises(CalibrationError, match="no such"):
        load_rig_calibration(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("a: [1, 2\n")
    with pytest.raises(CalibrationError, match="not valid YAML"):
        load_rig_calibration(bad)


def test_camera_info_round_trip(tmp_path):
    intr = _intr(1280, 720)
    p = save_camera_info(tmp_path / "c.yaml", intr, camera_name="camera2")
    text = p.read_text()
    for key in ("image_width", "image_height", "camera_name", "camera_matrix",
                "distortion_model", "distortion_coefficients", "rectification_matrix",
                "projection_matrix"):
        assert key in text
    back, name = load_camera_info(p)
    assert name == "camera2" and back.image_size == (1280, 720)
    assert np.array_equal(back.camera_matrix, intr.camera_matrix)
    assert np.array_equal(back.dist_coeffs, intr.dist_coeffs)
    assert load_intrinsics(p)["camera2"].image_size == (1280, 720)
    p.write_text(text.replace("  cols: 3\n", "  cols: 2\n", 1))
    with pytest.raises(CalibrationError, match="camera_matrix"):
        load_camera_info(p)


def test_opencv_yaml_round_trip(tmp_path):
    intr = _intr()
    ext = _rig().cameras["camera1"].camera_to_sonar
    p = save_opencv_yaml(tmp_path / "c.yml", intr, camera_to_sonar=ext, camera_name="camera1")
    assert p.read_text().startswith("%YAML")
    back, bext = load_opencv_yaml(p)
    assert np.array_equal(back.camera_matrix, intr.camera_matrix)
    assert np.array_equal(back.dist_coeffs, intr.dist_coeffs)
    assert bext is not None and np.array_equal(bext.rotation, ext.rotation)
    assert np.array_equal(bext.translation_m, ext.translation_m)
    assert set(load_intrinsics(p)) == {"camera1"}


def test_load_intrinsics_from_rig_file_and_refusal(tmp_path):
    p = save_rig_calibration(tmp_path / "rig.yaml", _rig())
    assert set(load_intrinsics(p)) == {"camera1", "camera2"}
    other = tmp_path / "x.yaml"
    other.write_text("foo: 1\n")
    with pytest.raises(CalibrationError, match="not an intrinsics file"):
        load_intrinsics(other)


def test_truth_oracle_matches_simulator_poses():
    scene = Scene()
    fr = simulate_pose(scene, PhantomPose(), camera_size=(320, 180), noise=False,
                       n_elevation_samples=4)
    calib = rig_calibration_from_truth(fr)
    rig = Rig()
    for cam in rig.cameras:
        c, s = camera_pose(rig, cam.name), sonar_pose(rig)
        ext = calib.cameras[cam.name].camera_to_sonar
        assert np.allclose(ext.rotation, s.rotation.T @ c.rotation, atol=1e-12)
        assert np.allclose(ext.translation_m, s.rotation.T @ (c.translation - s.translation))
        assert calib.cameras[cam.name].intrinsics.image_size == (320, 180)
    assert calib.sonar.n_beams == rig.sonar.n_beams
    assert calib.sonar.vertical_aperture_rad == pytest.approx(math.radians(20))
    # the oracle maps a true corner to its true pixel
    corner = fr.truth["corners"][6]
    ps = sonar_pose(rig).to_sensor(np.array(corner["world_m"]))
    uv, front = calib.cameras["camera1"].sonar_to_pixels(ps)
    assert front and np.allclose(uv, corner["cameras"]["camera1"]["uv"], atol=1e-6)


def test_rig_name_is_stable_and_distinguishes_rigs():
    import dataclasses

    a, b = Rig(), Rig()
    assert rig_name_for(a) == rig_name_for(b)
    c = dataclasses.replace(a, cameras=(a.cameras[0],))
    assert rig_name_for(c) != rig_name_for(a)
