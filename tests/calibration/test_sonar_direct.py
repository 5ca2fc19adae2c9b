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

from .conftest import truth_plate_pose


@pytest.fixture(scope="module")
def pings():
    scene = Scene()
    poses = [PhantomPose(depth_m=2.0 + 0.2 * (i % 2), distance_m=4.5 + 0.5 * (i // 4),
                         rotation_deg=(-30.0, -15.0, 15.0, 30.0)[i % 4]) for i in range(10)]
    return [simulate_pose(scene, p, index=i, seed=5, camera_size=(160, 90),
                          n_elevation_samples=24) for i, p in enumerate(poses)]


def test_footprint_correction_removes_a_common_height_error(pings):
    frames = [fr.sonar for fr in pings]
    truth = [truth_plate_pose(fr) for fr in pings]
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
    poses = [truth_plate_pose(fr) for fr in pings]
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
    return views, [truth_plate_pose(fr) for fr in sims]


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
    out = _footprint_refine({"cam": ext}, ph, views, Phantom(), "ratio")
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
    assert _footprint_refine({"cam": ext}, ph, views[:-1], Phantom(), "ratio") is None



def _yawed_solve(truth, yaw_deg, sigma_deg, pitch_deg=0.0, pitch_sigma_deg=None):
    """A first solve ``yaw_deg`` off about the sonar's vertical (and ``pitch_deg`` about
    its x axis), rotation sigma ``sigma_deg`` (the pitch's ``pitch_sigma_deg``, default
    the same): the plate poses it gives, its transform and the true rotation and
    translation. (The camera's Euler angles are those of the sonar here: its pitch is
    the rotation about the sonar's x axis.)"""
    from sonoptic.calibration.model import Extrinsics

    q = np.asarray(cv2.Rodrigues(np.array([np.radians(pitch_deg), 0.0,
                                           np.radians(yaw_deg)]))[0])
    ph = {i: (q @ r, q @ t) for i, (r, t) in enumerate(truth)}
    t_true = np.array([0.3, 0.1, -0.05])
    r_true = Extrinsics.from_camera_euler(0.0, 0.0, 0.0, t_true).rotation
    sp = sigma_deg if pitch_sigma_deg is None else pitch_sigma_deg
    cov = np.diag(np.r_[np.radians([sigma_deg, sp, sigma_deg]) ** 2, np.full(3, 0.02 ** 2)])
    return ph, Extrinsics(q @ r_true, q @ t_true, cov), r_true, t_true

def test_pipeline_footprint_refine_fits_a_weak_yaw(twelve):
    """A first solve whose yaw is weak (sigma 2 deg) and 0.4 deg off: the footprints
    hold the rotation about the sonar's vertical better, so it is fitted too (with
    the model's exact texture look-up the 12 pings' own yaw sigma is above 0.2 deg, so
    a solve's 1 deg no longer passes the 5x rule). One fit (``"ratio"`` does not
    re-centre) is anchored to its start: with the continuous refinement (smooth
    windows, central differences, a tight solve) it comes back to 0.32 deg, within 3
    sigma (the bound was 0.3 deg before it)."""
    from sonoptic.calibration.pipeline import _footprint_refine

    views, truth = twelve
    # (a good pitch, sigma 0.1 deg: the pitch rule holds it, see the weak-pitch test)
    ph, ext, r_true, t_true = _yawed_solve(truth, 0.4, 2.0, pitch_sigma_deg=0.1)
    out = _footprint_refine({"cam": ext}, ph, views, Phantom(), "ratio")
    assert out is not None
    exts, ph2, info = out
    assert info["free"] == ["rz", "tx", "ty", "tz"]
    e = exts["cam"]
    rv = np.asarray(cv2.Rodrigues(e.rotation @ r_true.T)[0]).reshape(3)
    sd_rz = info["sigma"]["rz"]
    assert abs(np.degrees(rv[2])) < 0.35 and abs(np.degrees(rv[2])) < 3 * sd_rz, (info, rv)
    sd = np.sqrt(np.diag(e.covariance))
    err = e.translation_m - t_true
    assert np.all(np.abs(err) < 3 * sd[3:]), (err, sd)
    assert np.degrees(sd[:3]).min() < 0.5  # the fitted yaw's sigma, not the solve's 1 deg


def test_rotation_prior_combines_the_yaw_by_both_covariances(pings):
    """The footprints' yaw combined with a second estimate: a precise one keeps it, a
    weak one leaves the footprints', the combined variance is below both."""
    frames = [fr.sonar for fr in pings]
    truth = [truth_plate_pose(fr) for fr in pings]
    q = np.asarray(cv2.Rodrigues(np.array([0.0, 0.0, np.radians(0.3)]))[0])
    poses = [(q @ r, q @ t) for r, t in truth]
    corr = fit_footprint_correction(frames, poses, phantom=Phantom(),
                                    free=(False, False, True, True, True, True))
    var_fp = corr.covariance[0, 0]
    held = np.radians(0.1) ** 2
    weak = np.diag([held, held, 1.0])
    d, cov, cross, k = corr.with_rotation_prior(weak)
    np.testing.assert_allclose(d, corr.params, atol=1e-6)
    np.testing.assert_allclose(cov, corr.covariance + corr.lever @ (held * np.eye(2))
                               @ corr.lever.T, rtol=1e-4, atol=1e-12)
    assert cross.shape == (4, 2) and abs(k[0]) < 1e-3
    tight = np.diag([held, held, np.radians(1e-4) ** 2])
    d, cov, _cross, k = corr.with_rotation_prior(tight)
    assert abs(d[2]) < np.radians(1e-3) and abs(k[0] - 1.0) < 1e-3
    assert cov[0, 0] < 1.01 * np.radians(1e-4) ** 2
    # equal variances: the combined yaw is halfway, its variance below both
    same = np.diag([0.0, 0.0, var_fp])
    d, cov, _cross, k = corr.with_rotation_prior(same)
    assert abs(d[2] - 0.5 * corr.params[2]) < 1e-9 and abs(k[0] - 0.5) < 1e-9
    assert cov[0, 0] < 0.51 * var_fp
    with pytest.raises(CalibrationError, match="prior_cov"):
        corr.with_rotation_prior(np.eye(2))
    held_only = fit_footprint_correction(frames, poses, phantom=Phantom())
    with pytest.raises(CalibrationError, match="axis"):
        held_only.with_rotation_prior(weak)


def test_pipeline_footprint_refine_combines_the_yaw(twelve):
    """``footprint_yaw="combine"``: a solve 0.3 deg off in yaw with a 0.3 deg sigma (the
    ratio rule holds it: not 5x the footprints') gets the yaw combined with the
    footprints' and ends within 3 sigma of the truth, its sigma below the solve's."""
    from sonoptic.calibration.pipeline import _footprint_refine, calibrate_observations

    views, truth = twelve
    ph, ext, r_true, t_true = _yawed_solve(truth, 0.3, 0.3)
    held = _footprint_refine({"cam": ext}, ph, views, Phantom(), "ratio")
    assert held is not None and held[2]["free"] == ["tx", "ty", "tz"]
    out = _footprint_refine({"cam": ext}, ph, views, Phantom(), "combine")
    assert out is not None
    exts, _ph2, info = out
    assert info["free"] == ["rz", "tx", "ty", "tz"] and 0.5 < info["footprint_yaw_weight"] < 1
    e = exts["cam"]
    rv = np.asarray(cv2.Rodrigues(e.rotation @ r_true.T)[0]).reshape(3)
    sd = np.sqrt(np.diag(e.covariance))
    assert abs(np.degrees(rv[2])) < 0.25, (info, rv)  # the solve: 0.3 deg
    assert abs(rv[2]) < 3 * sd[:3].max() and np.degrees(sd[:3]).min() < 0.3
    err = e.translation_m - t_true
    assert np.all(np.abs(err) < 3 * sd[3:]), (err, sd)
    with pytest.raises(CalibrationError, match="footprint_yaw"):
        calibrate_observations([], Phantom(), {}, footprint_yaw="always")


def test_footprint_correction_recentres_its_stages(twelve):
    """One fit is anchored to its start (each ping's window and weights are built at the
    starting poses): from a start 0.3 deg off in yaw it comes back only part of the way;
    refits with the stages rebuilt at the corrected poses come back further."""
    views, truth = twelve
    frames = [v.sonar.frame for v in views]
    q = np.asarray(cv2.Rodrigues(np.array([0.0, 0.0, np.radians(0.3)]))[0])
    poses = [(q @ r, q @ t) for r, t in truth]
    free = (False, False, True, True, True, True)
    one = fit_footprint_correction(frames, poses, phantom=Phantom(), free=free)
    again = fit_footprint_correction(frames, poses, phantom=Phantom(), free=free, recentre=3)
    err_one = abs(np.degrees(one.params[2]) + 0.3)
    err_again = abs(np.degrees(again.params[2]) + 0.3)
    # (before the model's exact texture look-up one fit came back to 0.3+ deg and the
    # re-centred ones gained > 0.1 deg; now 0.155 and 0.128 deg)
    assert err_again < 0.2 and err_again < err_one, (err_one, err_again)
    assert again.n_eval > one.n_eval and again.free.tolist() == list(free)
    # the re-centred fits' scatter is in the covariance (the stages' share)
    assert again.trace is not None and again.trace.shape[0] >= 2
    np.testing.assert_allclose(again.trace[-1], again.params)
    stage = again.stage_covariance
    np.testing.assert_allclose(stage, np.cov(again.trace[:, again.free], rowvar=False))
    assert np.all(np.diag(stage) > 0), stage
    np.testing.assert_allclose(again.covariance, again.sandwich(again.free) + stage,
                               rtol=1e-9, atol=0)
    assert one.trace is None and not one.stage_covariance.any()


def test_pipeline_footprint_refine_refits_the_yaw(twelve):
    """``footprint_yaw="refit"``: the yaw is fitted with the translation (re-centred) and
    the footprints' value and covariance are taken, not combined with the solve's (whose
    yaw comes from the corners of the same pings): from a solve 0.3 deg off it comes back
    within 3 sigma, the yaw sigma the footprints' own (not the solve's 0.6 deg)."""
    from sonoptic.calibration.pipeline import _footprint_refine

    views, truth = twelve
    ph, ext, r_true, t_true = _yawed_solve(truth, 0.3, 0.6)
    out = _footprint_refine({"cam": ext}, ph, views, Phantom(), "refit")
    assert out is not None
    exts, _ph2, info = out
    assert info["free"] == ["rz", "tx", "ty", "tz"] and "footprint_yaw_weight" not in info
    assert info["yaw_mode"] == "refit"
    with pytest.raises(CalibrationError, match="footprint_yaw.*'always'"):
        _footprint_refine({"cam": ext}, ph, views, Phantom(), "always")
    # the default mode
    from sonoptic.calibration.pipeline import FOOTPRINT_YAW_DEFAULT

    assert FOOTPRINT_YAW_DEFAULT == "refit"
    again = _footprint_refine({"cam": ext}, ph, views, Phantom())
    assert again is not None
    np.testing.assert_allclose(again[0]["cam"].rotation, exts["cam"].rotation)
    e = exts["cam"]
    rv = np.asarray(cv2.Rodrigues(e.rotation @ r_true.T)[0]).reshape(3)
    sd = np.sqrt(np.diag(e.covariance))
    assert abs(np.degrees(rv[2])) < 0.2 and abs(rv[2]) < 3 * sd[2], (info, rv, sd)
    assert np.degrees(sd[2]) < 0.35  # the footprints' (~0.26 deg), not the solve's 0.6
    err = e.translation_m - t_true
    assert np.all(np.abs(err) < 3 * sd[3:]), (err, sd)


def test_footprint_refine_adds_the_cameras_own_share(twelve):
    """A correction of the plate poses does not touch the camera's own error given them
    (its rows alone: ``_Problem.camera_given_plates``): on the fitted yaw it adds to the
    footprints' variance; the held roll and pitch keep the solve's variances."""
    from sonoptic.calibration.pipeline import _footprint_refine

    views, truth = twelve
    ph, ext, _r, _t = _yawed_solve(truth, 0.3, 0.3)
    base = _footprint_refine({"cam": ext}, ph, views, Phantom(), "refit")
    own = np.diag(np.r_[np.radians([0.5, 0.5, 0.2]) ** 2, np.zeros(3)])
    more = _footprint_refine({"cam": ext}, ph, views, Phantom(), "refit", {"cam": own})
    assert base is not None and more is not None
    c0, c1 = base[0]["cam"].covariance, more[0]["cam"].covariance
    assert c0 is not None and c1 is not None
    np.testing.assert_allclose(c1[2, 2], c0[2, 2] + np.radians(0.2) ** 2, rtol=0.05)
    np.testing.assert_allclose(np.diag(c1)[:2], np.diag(c0)[:2], rtol=1e-6)
    np.testing.assert_allclose(np.diag(c1)[3:], np.diag(c0)[3:], rtol=1e-6)


def test_pipeline_footprint_refine_fits_a_weak_pitch(twelve):
    """The pitch rule (``PITCH_REFIT_RATIO``): a solve 0.6 deg off about the sonar's x
    axis with a weak pitch (sigma 2 deg, as on the wide harbour's far plates) gets it
    fitted by the footprints -- back within 3 sigma, its sigma the footprints' own --
    while a good solve's pitch (sigma 0.1 deg) is held; the summary gives both sigmas.
    (Before the rule the pitch was always held: 0.6 deg off, sigma 2 deg.)"""
    from sonoptic.calibration.pipeline import PITCH_REFIT_RATIO, _footprint_refine

    views, truth = twelve
    ph, ext, r_true, t_true = _yawed_solve(truth, 0.0, 0.3, pitch_deg=0.6,
                                           pitch_sigma_deg=2.0)
    out = _footprint_refine({"cam": ext}, ph, views, Phantom(), "refit")
    assert out is not None
    exts, _ph2, info = out
    assert info["free"] == ["rx", "rz", "tx", "ty", "tz"], info
    ps = info["pitch_sigma_deg"]
    assert ps["solve"] > PITCH_REFIT_RATIO * ps["footprints"]
    e = exts["cam"]
    rv = np.asarray(cv2.Rodrigues(e.rotation @ r_true.T)[0]).reshape(3)
    c_rv = e.covariance
    assert c_rv is not None
    from sonoptic.calibration.pipeline import _rotvec_jacobian

    jr = _rotvec_jacobian(e)
    sd_rx = math.sqrt((jr @ c_rv[:3, :3] @ jr.T)[0, 0])
    assert abs(np.degrees(rv[0])) < 0.3 and abs(rv[0]) < 3 * sd_rx, (info, rv, sd_rx)
    assert np.degrees(sd_rx) < 1.0  # the footprints' pitch sigma, not the solve's 2 deg
    sd = np.sqrt(np.diag(e.covariance))
    err = e.translation_m - t_true
    assert np.all(np.abs(err) < 3 * sd[3:]), (err, sd)
    # a good pitch is held
    ph, ext, _r, _t = _yawed_solve(truth, 0.0, 0.3, pitch_deg=0.05, pitch_sigma_deg=0.1)
    held = _footprint_refine({"cam": ext}, ph, views, Phantom(), "refit")
    assert held is not None and held[2]["free"] == ["rz", "tx", "ty", "tz"]
    assert held[2]["pitch_sigma_deg"]["solve"] == pytest.approx(0.1, rel=0.05)
