"""Honest sigmas when a view's sonar corners share one error (a slightly wrong plate pose).

Observations are built from the simulator's exact corners (no detection): camera corners
plus independent noise; sonar corners of the true plate moved by a random rigid error per
pose (as a plate-fitting detector errs) plus a little independent noise. The sonar views
state only the independent sigma, or -- as a detector with a full covariance does -- the
covariance of the per-pose error too. Either way the reported sigma must cover the error.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sonoptic.calibration.model import CalibrationError, SonarCalibration
from sonoptic.calibration.pipeline import (
    CameraView,
    SonarView,
    View,
    _pose_effect_jacobian,
    calibrate_observations,
)
from sonoptic.calibration.truth import rig_calibration_from_truth
from sonoptic.sim import ARTICLE_POSES, Phantom, Scene
from sonoptic.sim.config import to_mapping
from sonoptic.sim.dataset import ground_truth
from sonoptic.sim.geometry import place_phantom

#: per-pose rigid error of the sonar's plate: rotation about x, y, z [deg], translation [m]
POSE_SIGMA = np.r_[np.radians([0.2, 0.3, 0.6]), 0.02, 0.015, 0.06]
NOISE_BEARING_RAD = math.radians(0.03)
NOISE_RANGE_M = 0.002
PARAMS = ("roll", "pitch", "yaw", "tx", "ty", "tz")


@pytest.fixture(scope="module")
def article_truth() -> dict:
    """A manifest of the 28 article poses with ground truth only (nothing rendered)."""
    scene = Scene()
    frames = [{"index": i, "pose": to_mapping(p),
               "truth": ground_truth(scene, place_phantom(scene.phantom, p, scene.rig))}
              for i, p in enumerate(ARTICLE_POSES)]
    return {"scene": {"rig": to_mapping(scene.rig), "phantom": to_mapping(scene.phantom)},
            "frames": frames}


def _polar(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.arctan2(p[:, 0], p[:, 1]), np.linalg.norm(p, axis=1)


def _rot(w: np.ndarray) -> np.ndarray:
    import cv2

    return np.asarray(cv2.Rodrigues(np.asarray(w, float))[0])


def pose_error_views(manifest: dict, seed: int, *, with_covariance: bool = False,
                     sigma_px: float = 0.3) -> list[View]:
    """Views whose sonar corners carry a per-pose rigid plate error (see module notes)."""
    rng = np.random.default_rng(seed)
    views = []
    for fr in manifest["frames"]:
        v = View(fr["index"], fr["pose"]["name"], truth=fr["truth"])
        corners = fr["truth"]["corners"]
        for cam in ("camera1", "camera2"):
            sel = [c for c in corners if c["optical"] and c["cameras"][cam]["visible"]]
            uv = np.array([c["cameras"][cam]["uv"] for c in sel], float)
            v.cameras[cam] = CameraView([c["id"] for c in sel],
                                        uv + rng.normal(0.0, sigma_px, uv.shape),
                                        np.full(len(sel), sigma_px), len(sel))
        ss = [c for c in corners if c["sonar"] and c["sonar_polar"]["visible"]]
        sp = [c["sonar_polar"] for c in ss]
        b, r, e = (np.array([q[k] for q in sp]) for k in ("bearing_rad", "range_m",
                                                          "elevation_rad"))
        p = np.c_[r * np.cos(e) * np.sin(b), r * np.cos(e) * np.cos(b), r * np.sin(e)]
        d = rng.normal(0.0, POSE_SIGMA)
        c0 = p.mean(axis=0)
        moved = (p - c0) @ _rot(d[:3]).T + c0 + d[3:]
        bb, rr = _polar(moved)
        n = len(ss)
        cov = None
        if with_covariance:  # what a detector's fit covariance would say
            g = _pose_effect_jacobian(p)
            cov = (g * POSE_SIGMA ** 2) @ g.T + np.diag(
                np.r_[np.full(n, NOISE_BEARING_RAD ** 2), np.full(n, NOISE_RANGE_M ** 2)])
        v.sonar = SonarView([c["id"] for c in ss],
                            bb + rng.normal(0.0, NOISE_BEARING_RAD, n),
                            rr + rng.normal(0.0, NOISE_RANGE_M, n),
                            np.full(n, NOISE_BEARING_RAD), np.full(n, NOISE_RANGE_M),
                            covariance=cov, in_aperture=False)
        views.append(v)
    return views


def _z_scores(manifest: dict, views: list[View], summary: dict | None = None) -> np.ndarray:
    truth = rig_calibration_from_truth(manifest)
    sonar = SonarCalibration(vertical_aperture_rad=math.radians(
        manifest["scene"]["rig"]["sonar"]["vertical_aperture_deg"]))
    intr = {c: truth.cameras[c].intrinsics for c in truth.cameras}
    sizes = {c: intr[c].image_size for c in intr}
    res = calibrate_observations(views, Phantom(), sizes, intrinsics=intr, sonar=sonar,
                                 truth=truth)
    if summary is not None:
        summary.update(res.to_json())
    z = []
    for cam, e in res.rig.cameras.items():
        t = truth.cameras[cam].camera_to_sonar
        a, ta = e.camera_to_sonar.rotation_deg(), t.rotation_deg()
        err = np.r_[[math.radians(a[k] - ta[k]) for k in ("roll", "pitch", "yaw")],
                    e.camera_to_sonar.translation_m - t.translation_m]
        cov = e.camera_to_sonar.covariance
        assert cov is not None
        z.append(np.abs(err) / np.sqrt(np.diag(cov)))
    return np.array(z)


def test_pose_error_model_jacobian_is_a_rigid_motion():
    p = np.array([[0.3, 5.0, 0.2], [-0.4, 5.2, -0.3], [0.1, 4.9, 0.5]])
    g = _pose_effect_jacobian(p)
    d = np.r_[1e-4, -2e-4, 3e-4, 1e-3, -2e-3, 5e-4]
    moved = (p - p.mean(axis=0)) @ _rot(d[:3]).T + p.mean(axis=0) + d[3:]
    b0, r0 = _polar(p)
    b1, r1 = _polar(moved)
    np.testing.assert_allclose(g @ d, np.r_[b1 - b0, r1 - r0], atol=2e-7)


def test_bad_sonar_covariance_is_refused(article_truth):
    manifest = article_truth
    views = pose_error_views(manifest, 0)
    s = views[2].sonar
    assert s is not None
    s.covariance = np.eye(3)
    with pytest.raises(CalibrationError, match=r"view 2 .*covariance.*\(3, 3\)"):
        _z_scores(manifest, views)


def test_one_pose_error_set_with_covariance_is_covered(article_truth):
    half = {**article_truth, "frames": article_truth["frames"][::2]}  # 14 poses: quicker
    js: dict = {}
    z = _z_scores(half, pose_error_views(half, 5, with_covariance=True), js)
    assert np.all(z < 3.0), z
    # the given covariance is honest: no extra per-pose error is found beside it
    pe = js["sonar"]["pose_error"]
    assert max(pe["translation_m"]) < 0.01 and max(pe["rotation_deg"]) < 0.3, pe
    assert 0.5 < pe["covariance_scale"] < 2.0, pe


@pytest.mark.slow
def test_sigma_covers_per_pose_errors_over_seeds(article_truth):
    """Without a covariance the per-pose error is estimated from the residual scatter;
    2-sigma coverage >= 90 % over seeds x cameras x parameters (the solver that took the
    corners as independent covered about a third, see docs/calibration.md)."""
    z = np.concatenate([_z_scores(article_truth, pose_error_views(article_truth, seed))
                        for seed in range(6)])
    within2 = (z <= 2.0).mean(axis=0)
    assert within2.mean() >= 0.9, dict(zip(PARAMS, within2.round(2), strict=True))
    assert within2.min() >= 0.75, dict(zip(PARAMS, within2.round(2), strict=True))
    # and the sigmas are not inflated out of all proportion
    assert (z <= 1.0).mean() >= 0.45


def test_active_aperture_constraint_does_not_shrink_pitch_sigma(article_truth):
    """The one-sided aperture constraint bounds the solution; it is no measurement, so an
    active constraint must not make pitch look better determined than without it."""
    half = {**article_truth, "frames": article_truth["frames"][::2]}
    truth = rig_calibration_from_truth(half)
    intr = {c: truth.cameras[c].intrinsics for c in truth.cameras}
    sizes = {c: intr[c].image_size for c in intr}
    sig = {}
    for on in (False, True):
        views = pose_error_views(half, 3)
        for v in views:
            assert v.sonar is not None
            v.sonar.in_aperture = on
        # an aperture a little narrower than the corners' elevations: the constraint bites
        el = max(abs(c["sonar_polar"]["elevation_rad"]) for fr in half["frames"]
                 for c in fr["truth"]["corners"] if c["sonar"] and c["sonar_polar"]["visible"])
        sonar = SonarCalibration(vertical_aperture_rad=2 * (el - math.radians(1.0)))
        res = calibrate_observations(views, Phantom(), sizes, intrinsics=intr, sonar=sonar)
        cov = res.rig.cameras["camera1"].camera_to_sonar.covariance
        assert cov is not None
        sig[on] = math.sqrt(cov[1, 1])
    assert sig[True] > 0.8 * sig[False], sig


def _sonar_and_elevations(view: View) -> tuple[SonarView, np.ndarray]:
    """A view's sonar corners and their true elevations (rad)."""
    s, truth = view.sonar, view.truth
    assert s is not None and truth is not None
    sp = {c["id"]: c["sonar_polar"] for c in truth["corners"]}
    return s, np.array([sp[i]["elevation_rad"] for i in s.ids])


def _wrong_height(views: list[View], which: list[int], dz_m: float) -> None:
    """Move the sonar corners of views ``which`` as a plate fitted ``dz_m`` too high: the
    corners' bearings stay, their ranges are those of the plate lifted by ``dz_m``."""
    for k in which:
        s, e = _sonar_and_elevations(views[k])
        hor = s.range_m * np.cos(e)
        s.range_m = np.hypot(hor, s.range_m * np.sin(e) + dz_m)


def test_t_weights_single_out_a_wrong_height_view():
    """The E-step weight of the plate error: ~1 for a typical view, small for a view whose
    error is several sigmas along one component."""
    from sonoptic.calibration.pipeline import _PoseEffect, _t_weights

    p = np.array([[-0.5, 5.0, -0.2], [0.5, 5.0, -0.2], [0.5, 5.0, -1.0], [-0.5, 5.0, -1.0]])
    g = _pose_effect_jacobian(p)
    var = np.r_[np.zeros(5), 0.05 ** 2]
    c = np.diag(np.r_[np.full(4, 1e-6), np.full(4, 1e-6)])
    eff = _PoseEffect(1.0, var, 0.0, 5.0)
    blocks = [(g @ np.r_[np.zeros(5), dz], c, g) for dz in (0.03, 0.30)]
    lam = _t_weights(blocks, eff, np.array([5.0, 5.0]), np.ones((2, 6)), 4.0)
    assert 0.9 < lam[0, 5] < 1.3, lam
    assert lam[1, 5] < 0.3, lam
    np.testing.assert_allclose(lam[:, :5], 1.0)


@pytest.mark.slow
def test_wrong_height_views_do_not_pull_tz(article_truth, monkeypatch):
    """Two of 14 views fitted 40 cm too high (the detector's wrong-height fits at far or
    rotated poses; the others' plate errors 6 cm in height): with the Student-t plate
    error their weight drops and tz stays closer to the truth than under the Gaussian
    model (nu = inf), which they pull; the sigma still covers the error."""
    from sonoptic.calibration import pipeline

    half = {**article_truth, "frames": article_truth["frames"][::2]}
    truth = rig_calibration_from_truth(half)
    err = {}
    nu_t = pipeline.PLATE_ERROR_NU
    for nu in (nu_t, math.inf):
        monkeypatch.setattr(pipeline, "PLATE_ERROR_NU", nu)
        views = pose_error_views(half, 11)
        _wrong_height(views, [3, 10], 0.40)
        js: dict = {}
        z = _z_scores(half, views, js)
        tz = [abs(js["camera_to_sonar"][c]["translation_m"][2]
                  - truth.cameras[c].camera_to_sonar.translation_m[2])
              for c in ("camera1", "camera2")]
        err[nu] = (max(tz), float(z[:, 5].max()))
    robust, gauss = err[nu_t], err[math.inf]
    # measured: 4.5 cm against 6.7 cm (sigma-z 1.3 and 1.5)
    assert robust[0] < 0.75 * gauss[0], err
    assert robust[1] < 2.5, err


def _wrong_yaw(views: list[View], which: list[int], angle_rad: float) -> None:
    """Rotate the sonar corners of views ``which`` about their plate's vertical (a plate
    fitted turned by ``angle_rad``: a detector's heavy-tailed plate-rotation error)."""
    for k in which:
        s, e = _sonar_and_elevations(views[k])
        b, r = s.bearing_rad, s.range_m
        p = np.c_[r * np.cos(e) * np.sin(b), r * np.cos(e) * np.cos(b), r * np.sin(e)]
        c0 = p.mean(axis=0)
        moved = (p - c0) @ _rot(np.r_[0.0, 0.0, angle_rad]).T + c0
        s.bearing_rad, s.range_m = _polar(moved)


def test_yaw_sigma_is_not_set_by_pooled_plate_rotations(article_truth):
    """A few views whose plate is fitted turned by 4 deg (the rest 0.6 deg): the
    Student-t plate error weighs them down, and the covariance floor pools as Gaussian
    only the plate errors the detector does not measure (tilt, height) -- pooled, those
    views' rotation put the yaw sigma at ~2x the weighted estimate's own, which the yaw's
    actual error (well inside it) does not support. tz keeps its pooled floor."""
    from sonoptic.calibration import pipeline

    half = {**article_truth, "frames": article_truth["frames"][::2]}
    views = pose_error_views(half, 7)
    _wrong_yaw(views, [2, 6, 11], math.radians(4.0))
    cap: dict = {}
    orig = pipeline._solve_nonlinear

    def keep(*a, **k):
        cap["out"] = orig(*a, **k)
        return cap["out"]

    pipeline._solve_nonlinear = keep  # type: ignore[assignment]
    try:
        js: dict = {}
        z = _z_scores(half, views, js)
    finally:
        pipeline._solve_nonlinear = orig  # type: ignore[assignment]
    prob = cap["out"][2]
    terms = prob.cov_terms
    final = np.array([js["camera_to_sonar"][c]["sigma"]["rotation_deg"]["yaw"]
                      for c in ("camera1", "camera2")])
    own = np.degrees(np.sqrt([terms["model"][pipeline._NP * i + 2] for i in range(2)]))
    assert np.all(final < 1.3 * own), (final, own)
    assert np.all(z[:, 2] < 2.5), z
    # the floor still holds for the height: the pooled sandwich binds there (it exceeds
    # the weighted estimate's own variance) and sets tz's sigma
    tz = [pipeline._NP * i + 5 for i in range(2)]
    tz_var = np.array([terms["gaussian_sandwich"][i] for i in tz])
    assert np.all(tz_var > 1.2 * np.array([terms["model"][i] for i in tz])), (tz_var, terms)
    tz_sd = np.array([js["camera_to_sonar"][c]["sigma"]["translation_m"][2]
                      for c in ("camera1", "camera2")])
    np.testing.assert_allclose(tz_sd, np.sqrt(tz_var), rtol=1e-3)


def test_a_grossly_wrong_view_does_not_trap_the_error_model(article_truth):
    """One of 28 views detected 7 deg off in bearing (ranges off by ~40 cm; the
    wide-harbour rig's ping 27): the plate-error REML started only from ~0 error stopped
    at a local optimum with the per-view error ~0 and the scale absorbing that view
    (measured: translation 3.3 cm); started also from a moderate error it finds the
    per-view error and the translation stays within 2.5 cm (measured 1.6 cm)."""
    views = pose_error_views(article_truth, 0, with_covariance=True)
    s = views[27].sonar
    assert s is not None
    s.bearing_rad = s.bearing_rad + math.radians(7.0)
    s.range_m = s.range_m + np.random.default_rng(0).normal(0.0, 0.4, s.range_m.size)
    js: dict = {}
    z = _z_scores(article_truth, views, js)
    err = [js["camera_to_sonar"][c]["error"]["translation_m"] for c in ("camera1", "camera2")]
    assert max(err) < 0.025, err
    assert np.all(z < 3.0), z
