"""Camera-informed footprint refinement of the camera -> sonar translation: a common
height error of the plate poses is taken out by the raw pings' footprints."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from sonoptic.calibration.model import CalibrationError
from sonoptic.calibration.sonar_direct import fit_footprint_correction
from sonoptic.sim import Phantom, PhantomPose, Scene, simulate_pose


def _truth_pose(fr) -> tuple[np.ndarray, np.ndarray]:
    """The plate's pose in the sonar frame from the simulator's corner truth."""
    pts, rows = [], []
    for c in fr.truth["corners"]:
        sp = c.get("sonar_polar")
        if not sp:
            continue
        r, b, e = sp["range_m"], sp["bearing_rad"], sp["elevation_rad"]
        pts.append([r * math.cos(e) * math.sin(b), r * math.cos(e) * math.cos(b),
                    r * math.sin(e)])
        rows.append([1.0, *c["uv"]])
    coef, *_ = np.linalg.lstsq(np.array(rows), np.array(pts), rcond=None)
    a = coef[1] / np.linalg.norm(coef[1])
    b = coef[2] / np.linalg.norm(coef[2])
    return np.c_[a, b, np.cross(a, b)], coef[0]


@pytest.fixture(scope="module")
def pings():
    scene = Scene()
    poses = [PhantomPose(depth_m=2.0 + 0.2 * (i % 2), distance_m=4.5 + 0.5 * (i // 4),
                         rotation_deg=(-30.0, -15.0, 15.0, 30.0)[i % 4]) for i in range(10)]
    return [simulate_pose(scene, p, index=i, seed=5, camera_size=(160, 90),
                          n_elevation_samples=24) for i, p in enumerate(poses)]


def test_footprint_correction_removes_a_common_height_error(pings):
    frames = [fr.sonar for fr in pings]
    truth = [_truth_pose(fr) for fr in pings]
    shift = np.array([0.01, -0.005, 0.05])  # the first solve's translation error
    poses = [(r, t + shift) for r, t in truth]
    corr = fit_footprint_correction(frames, poses, phantom=Phantom())
    assert corr.n_pings == len(pings)
    assert not corr.free[:3].any() and corr.free[3:].all()
    err = shift + corr.translation_m
    sd = np.sqrt(np.diag(corr.covariance))
    # the 5 cm height error is mostly taken out (10 pings: sigma ~1.5 cm), within 3 sigma
    assert abs(err[2]) < 0.025, err
    assert np.all(np.abs(err) < 3 * sd + 0.002), (err, sd)
    assert corr.cost < corr.cost_start
    assert corr.lever.shape == (3, 3) and np.all(np.isfinite(corr.lever))


def test_footprint_correction_checks_its_input(pings):
    frames = [fr.sonar for fr in pings]
    poses = [_truth_pose(fr) for fr in pings]
    with pytest.raises(CalibrationError, match="same number"):
        fit_footprint_correction(frames[:2], poses[:3])
    with pytest.raises(CalibrationError, match="free"):
        fit_footprint_correction(frames, poses, free=(False,) * 6)
    with pytest.raises(CalibrationError, match=r"poses\[1\]"):
        fit_footprint_correction(frames[:2], [poses[0], (np.eye(2), np.zeros(3))])
    far = [(r, t + np.array([0.0, 30.0, 0.0])) for r, t in poses]  # beyond the fan
    with pytest.raises(CalibrationError, match="in the fan"):
        fit_footprint_correction(frames, far)


@pytest.fixture(scope="module")
def twelve():
    from sonoptic.calibration.pipeline import MIN_VIEWS_ROBUST, SonarView, View

    scene = Scene()
    poses = [PhantomPose(depth_m=2.0 + 0.2 * (i % 2), distance_m=4.5 + 0.5 * (i // 4),
                         rotation_deg=(-30.0, -15.0, 15.0, 30.0)[i % 4])
             for i in range(MIN_VIEWS_ROBUST)]
    sims = [simulate_pose(scene, p, index=i, seed=9, camera_size=(160, 90),
                          n_elevation_samples=24) for i, p in enumerate(poses)]
    views = []
    for i, fr in enumerate(sims):
        v = View(i, f"p{i}")
        v.sonar = SonarView([], np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0),
                            frame=fr.sonar)
        views.append(v)
    return views, [_truth_pose(fr) for fr in sims]


def test_pipeline_footprint_refine_corrects_the_translation(twelve):
    """The calibration's second pass: a first solve 4 cm off in tz (plate poses and
    transform alike) is brought back by the pings; its covariance holds the held
    rotation's share (through the lever), and too few pings leave it alone."""
    from sonoptic.calibration.model import Extrinsics
    from sonoptic.calibration.pipeline import MIN_VIEWS_ROBUST, _footprint_refine

    views, truth = twelve
    shift = np.array([0.0, 0.0, 0.04])
    ph = {i: (r, t + shift) for i, (r, t) in enumerate(truth)}
    t_true = np.array([0.3, 0.1, -0.05])
    cov = np.diag(np.r_[np.radians([0.1, 0.25, 0.2]) ** 2, np.full(3, 0.02 ** 2)])
    ext = Extrinsics.from_camera_euler(0.0, 0.0, 0.0, t_true + shift, cov)
    out = _footprint_refine({"cam": ext}, ph, views, Phantom())
    assert out is not None
    exts, ph2, info = out
    e = exts["cam"]
    err = e.translation_m - t_true
    assert abs(err[2]) < 0.02 and np.all(np.abs(err[:2]) < 0.01), err
    np.testing.assert_allclose(e.rotation, ext.rotation, atol=1e-12)  # rotation held
    np.testing.assert_allclose(ph2[0][1] - ph[0][1], info["translation_m"])
    c = e.covariance
    assert c is not None and np.all(np.linalg.eigvalsh(c) > 0)
    np.testing.assert_allclose(c[:3, :3], cov[:3, :3], rtol=1e-6)
    sd = np.sqrt(np.diag(c))
    # the held rotation's 0.1-0.25 deg moves the plates ~5 m away: tx's sigma holds it
    assert sd[3] > 2 * info["sigma"]["tx"]
    assert sd[5] >= info["sigma"]["tz"]
    assert abs(err[2]) < 3 * sd[5]
    assert info["free"] == ["tx", "ty", "tz"] and info["n_pings"] == MIN_VIEWS_ROBUST
    # fewer pings than MIN_VIEWS_ROBUST: the first solve stays
    assert _footprint_refine({"cam": ext}, ph, views[:-1], Phantom()) is None


def test_pipeline_footprint_refine_fits_a_weak_yaw(twelve):
    """A first solve whose yaw is weak (sigma 1 deg) and 0.4 deg off: the footprints
    hold the rotation about the sonar's vertical better, so it is fitted too."""
    from sonoptic.calibration.model import Extrinsics
    from sonoptic.calibration.pipeline import _footprint_refine

    views, truth = twelve
    q = np.asarray(cv2.Rodrigues(np.array([0.0, 0.0, np.radians(0.4)]))[0])
    ph = {i: (q @ r, q @ t) for i, (r, t) in enumerate(truth)}
    t_true = np.array([0.3, 0.1, -0.05])
    r_true = Extrinsics.from_camera_euler(0.0, 0.0, 0.0, t_true).rotation
    cov = np.diag(np.r_[np.radians([1.0, 1.0, 1.0]) ** 2, np.full(3, 0.02 ** 2)])
    ext = Extrinsics(q @ r_true, q @ t_true, cov)
    out = _footprint_refine({"cam": ext}, ph, views, Phantom())
    assert out is not None
    exts, ph2, info = out
    assert info["free"] == ["rz", "tx", "ty", "tz"]
    e = exts["cam"]
    rv = np.asarray(cv2.Rodrigues(e.rotation @ r_true.T)[0]).reshape(3)
    sd_rz = info["sigma"]["rz"]
    assert abs(np.degrees(rv[2])) < 0.3 and abs(np.degrees(rv[2])) < 3 * sd_rz, (info, rv)
    sd = np.sqrt(np.diag(e.covariance))
    err = e.translation_m - t_true
    assert np.all(np.abs(err) < 3 * sd[3:]), (err, sd)
    assert np.degrees(sd[:3]).min() < 0.5  # the fitted yaw's sigma, not the solve's 1 deg
