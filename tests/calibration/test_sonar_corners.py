"""Automatic sonar corners by the footprint-model fit: accuracy against ground truth,
honest sigmas, mirrored bearing tables, noise only, and the automatic calibration."""

from __future__ import annotations

import numpy as np
import pytest

from sonoptic.calibration.phantom import TargetModel
from sonoptic.calibration.pipeline import calibrate_dataset
from sonoptic.calibration.sonar_corners import detect_sonar_corners
from sonoptic.sim import Phantom, PhantomPose, Scene, simulate_pose


@pytest.fixture(scope="module")
def pings():
    scene = Scene()
    poses = [PhantomPose(depth_m=2.0, distance_m=4.5, rotation_deg=-15.0),
             PhantomPose(depth_m=2.2, distance_m=5.5, rotation_deg=30.0)]
    return [simulate_pose(scene, p, index=i, seed=11, camera_size=(320, 180),
                          n_elevation_samples=12) for i, p in enumerate(poses)]


@pytest.fixture(scope="module")
def found(pings):
    return [detect_sonar_corners(fr.sonar, phantom=Phantom()) for fr in pings]


def _errors(fr, res):
    truth = {c["id"]: c["sonar_polar"] for c in fr.truth["corners"]}
    db = np.array([res.bearing_rad[k] - truth[c]["bearing_rad"] for k, c in enumerate(res.ids)])
    dr = np.array([res.range_m[k] - truth[c]["range_m"] for k, c in enumerate(res.ids)])
    return db, dr


def test_sonar_corners_match_the_truth(pings, found):
    sonar_ids = {c for c, _i, _j in TargetModel(Phantom()).corner_nodes(sonar=True)}
    for fr, res in zip(pings, found, strict=True):
        assert res.found
        assert len(res.ids) >= 8 and set(res.ids) <= sonar_ids
        assert any(c.startswith("n") for c in res.ids) and any(c.startswith("f") for c in res.ids)
        truth = {c["id"]: c for c in fr.truth["corners"]}
        # every reported corner is a sonar corner the sonar sees: inside the fan, and
        # inside the vertical aperture up to the fit's elevation error (~1 deg at most;
        # corners near the aperture's edge are kept, they hold the elevation)
        half_ap = fr.sonar.vertical_aperture_rad / 2
        assert all(truth[c]["sonar"] and abs(truth[c]["sonar_polar"]["elevation_rad"])
                   <= half_ap + np.radians(1.5) for c in res.ids)
        assert np.mean([truth[c]["sonar_polar"]["visible"] for c in res.ids]) >= 0.85
        db, dr = _errors(fr, res)
        assert np.sqrt(np.mean(np.degrees(db) ** 2)) < 0.5
        assert np.sqrt(np.mean(dr ** 2)) < 0.04
        # sigmas are not overconfident by much: most errors within 3 sigma
        pull = np.hypot(db / res.sigma_bearing_rad, dr / res.sigma_range_m)
        assert np.mean(pull < 3.0) >= 0.7


def test_sonar_corners_covariance(pings, found):
    for fr, res in zip(pings, found, strict=True):
        n = len(res.ids)
        c = res.covariance
        assert c is not None and c.shape == (2 * n, 2 * n)
        assert np.allclose(c, c.T)
        assert np.linalg.eigvalsh(c).min() > 0
        assert np.allclose(np.diag(c), np.r_[res.sigma_bearing_rad, res.sigma_range_m] ** 2)
        # the corners share one fitted plate pose: their bearing errors are correlated
        sd = np.sqrt(np.diag(c))
        corr = c / np.outer(sd, sd)
        assert np.mean(corr[:n, :n][np.triu_indices(n, 1)]) > 0.1
        # the whole pose's error against the joint covariance (chi-square, 2n dof)
        db, dr = _errors(fr, res)
        e = np.r_[db, dr]
        assert float(e @ np.linalg.solve(c, e)) < 3.0 * 2 * n


def test_sonar_corners_on_another_sonar():
    """512 beams over 90 deg, a 14 deg aperture, tilted -12 deg, turbid water."""
    import dataclasses

    from sonoptic.sim.scene import WATER_PRESETS, Mount, Rig, Sonar

    sonar = Sonar(n_beams=512, fov_deg=90.0, vertical_aperture_deg=14.0,
                  mount=Mount((0.0, 0.0, 0.0), tilt_deg=-12.0), n_elevation_samples=12)
    scene = Scene(water=WATER_PRESETS["turbid"], rig=dataclasses.replace(Rig(), sonar=sonar))
    fr = simulate_pose(scene, PhantomPose(depth_m=1.9, distance_m=5.0, rotation_deg=-30.0),
                       seed=5, camera_size=(160, 90))
    res = detect_sonar_corners(fr.sonar, phantom=Phantom())
    assert res.found and len(res.ids) >= 4
    truth = {c["id"]: c for c in fr.truth["corners"]}
    assert all(abs(truth[c]["sonar_polar"]["elevation_rad"]) <= np.radians(7.0 + 1.5)
               for c in res.ids)
    db, dr = _errors(fr, res)
    # measured on 28 such pings (seed 2): 27 found, 0.33 deg / 6.2 cm RMS (one wrong fit)
    assert np.sqrt(np.mean(np.degrees(db) ** 2)) < 0.5
    assert np.sqrt(np.mean(dr ** 2)) < 0.04


def test_sonar_corners_with_a_mirrored_bearing_table(pings, found):
    sf = pings[0].sonar
    a = found[0]
    mirrored = sf.replace(intensity=np.ascontiguousarray(sf.intensity[:, ::-1]),
                          bearings_rad=sf.bearings_rad[::-1].copy(),
                          beam_widths_rad=None if sf.beam_widths_rad is None
                          else sf.beam_widths_rad[::-1].copy())
    b = detect_sonar_corners(mirrored)
    assert a.found and b.found and a.ids == b.ids
    assert np.all(np.abs(a.bearing_rad - b.bearing_rad) < a.sigma_bearing_rad)
    assert np.all(np.abs(a.range_m - b.range_m) < a.sigma_range_m)


def test_sonar_corners_not_found_in_noise(pings):
    sf = pings[0].sonar
    rng = np.random.default_rng(1)
    noise = sf.replace(intensity=rng.rayleigh(6.0, sf.intensity.shape).astype(np.uint8))
    res = detect_sonar_corners(noise)
    assert not res.found and not res.ids and {"f0", "f1", "f2", "f3"} <= set(res.missing)


@pytest.mark.slow
def test_fully_automatic_calibration(small_dataset, monkeypatch):
    import scipy.optimize

    from sonoptic.calibration import pipeline

    loaded: list = []
    load = pipeline.load_dataset_views

    def load_once(*a, **k):  # detect once, solve twice
        if not loaded:
            loaded.append(load(*a, **k))
        return loaded[0]

    monkeypatch.setattr(pipeline, "load_dataset_views", load_once)
    res = calibrate_dataset(small_dataset)
    js = res.to_json()
    # a weak set (10 poses, 640x360: the pitch/height valley is long and flat) must reach
    # its minimum within the solve's evaluation caps: eight times as many change nothing
    # (the sparse inner solve stopped at the caps there: 6.1 cm at 1x, 3.7 cm at 10x)
    plain = scipy.optimize.least_squares

    def longer(*a, **k):
        k["max_nfev"] = 8 * k["max_nfev"]
        return plain(*a, **k)

    monkeypatch.setattr(scipy.optimize, "least_squares", longer)
    js8 = calibrate_dataset(small_dataset).to_json()
    for cam in ("camera1", "camera2"):
        a, b = js["camera_to_sonar"][cam], js8["camera_to_sonar"][cam]
        assert np.allclose(a["translation_m"], b["translation_m"], atol=1e-3), (a, b)
        assert all(abs(a["rotation_deg"][k] - b["rotation_deg"][k]) < 0.01
                   for k in ("roll", "pitch", "yaw")), (a, b)
    # measured (10 poses, 640x360), converged: sonar found 100 %, errors 3.9 / 3.9 cm
    # (sigma 4.5 cm), roll 0.02 / 0.01 deg, pitch 0.03 / 0.15 deg, yaw 0.24 / 0.37 deg;
    # at 1080p on the 28 article poses 1.8-3.9 cm, pitch <= 0.15 deg, yaw <= 0.13 deg
    assert js["sonar"]["found_fraction"] >= 0.9
    assert js["sonar"]["rms_bearing_deg"] < 0.4 and js["sonar"]["rms_range_m"] < 0.04
    for cam in ("camera1", "camera2"):
        err = js["camera_to_sonar"][cam]["error"]
        assert err["translation_m"] < 0.08
        assert err["rotation_deg"]["roll"] < 0.3 and err["rotation_deg"]["yaw"] < 1.2
        assert err["rotation_deg"]["pitch"] < 1.5
        # the translation's sigma covers its error (the per-pose sonar error model)
        sig = np.linalg.norm(js["camera_to_sonar"][cam]["sigma"]["translation_m"])
        assert err["translation_m"] < 2.5 * sig


def test_sonar_corners_seeded_at_the_cameras_plate_pose(pings, found):
    """``plate_pose``: a camera-informed re-detection fits the ping's own footprint from
    the given pose (as accurate as the blind detection), a pose where the ping shows no
    plate gives nothing (never a guess), a malformed pose is an error."""
    from sonoptic.calibration.model import CalibrationError

    from .conftest import truth_plate_pose

    for fr, blind in zip(pings, found, strict=True):
        rot, t = truth_plate_pose(fr)
        # a start off by 5 cm in height and 3 deg about the vertical
        q = np.asarray(__import__("cv2").Rodrigues(np.array([0.0, 0.0, np.radians(3.0)]))[0])
        res = detect_sonar_corners(fr.sonar, phantom=Phantom(), plate_pose=(q @ rot,
                                                                            t + [0, 0, 0.05]))
        assert res.found and len(res.ids) >= 8
        db, dr = _errors(fr, res)
        db0, dr0 = _errors(fr, blind)
        assert np.sqrt(np.mean(np.degrees(db) ** 2)) < 0.5
        assert np.sqrt(np.mean(dr ** 2)) < max(0.04, 1.5 * np.sqrt(np.mean(dr0 ** 2)))
        assert res.covariance is not None and res.covariance.shape == (2 * len(res.ids),) * 2
    # 1.5 m to the side of the plate, in open water
    fr = pings[0]
    rot, t = truth_plate_pose(fr)
    empty = detect_sonar_corners(fr.sonar, phantom=Phantom(),
                                 plate_pose=(rot, t + np.array([1.5, 0.0, 0.0])))
    assert not empty.found and not empty.ids
    with pytest.raises(CalibrationError, match="plate_pose"):
        detect_sonar_corners(fr.sonar, phantom=Phantom(), plate_pose=(rot[:2], t))


def test_pipeline_recheck_replaces_a_noise_fit(pings, found):
    """The calibration's camera-informed check of the sonar corners (``_recheck_sonar``):
    a view whose corners are a wrong fit (here 6 deg and 40 cm off the plate the cameras
    place) is re-detected at that plate and gets corners near the truth; a good view is
    left as it is; a view whose ping shows no plate where the cameras put it loses its
    sonar corners (excluded, not guessed); with ``recover`` a ping the blind detector
    found no plate in is tried at the cameras' plate."""
    from sonoptic.calibration.phantom import TargetModel
    from sonoptic.calibration.pipeline import RECHECK_Z, SonarView, View, _recheck_sonar

    from .conftest import truth_plate_pose

    views, ph = [], {}
    for i, (fr, det) in enumerate(zip(pings, found, strict=True)):
        v = View(i, f"p{i}")
        v.sonar = SonarView.from_detection(det, fr.sonar)
        views.append(v)
        ph[i] = truth_plate_pose(fr)
    # view 0: a wrong fit; view 1 good; view 2: view 1's ping, but the cameras place the
    # plate 1.5 m to the side (open water)
    sv = views[0].sonar
    views[0].sonar = SonarView(sv.ids, sv.bearing_rad + np.radians(6.0), sv.range_m + 0.4,
                               sv.sigma_bearing_rad, sv.sigma_range_m, sv.covariance,
                               frame=sv.frame)
    views.append(View(2, "p2", sonar=views[1].sonar))
    ph[2] = (ph[1][0], ph[1][1] + np.array([1.5, 0.0, 0.0]))
    out, info = _recheck_sonar(views, ph, TargetModel(Phantom()), Phantom())
    assert info["replaced"] == [0] and info["excluded"] == [2], info
    assert info["z"][0] > RECHECK_Z and 1 not in info["z"]
    assert out[1] is views[1] and out[2].sonar is None
    new = out[0].sonar
    assert new is not None and new.frame is pings[0].sonar
    db, dr = _errors(pings[0], new)
    assert np.sqrt(np.mean(np.degrees(db) ** 2)) < 0.5 and np.sqrt(np.mean(dr ** 2)) < 0.04
    # the caller's views are not changed
    assert views[0].sonar is not new and views[2].sonar is views[1].sonar
    # a ping the blind detector found nothing in (kept as ``sonar_ping``): tried at the
    # cameras' plate only with ``recover``
    lost = [View(3, "p3", sonar_ping=pings[1].sonar)]
    ph[3] = ph[1]
    same, info = _recheck_sonar(lost, ph, TargetModel(Phantom()), Phantom())
    assert same[0] is lost[0] and not info["recovered"]
    got, info = _recheck_sonar(lost, ph, TargetModel(Phantom()), Phantom(), recover=True)
    assert info["recovered"] == [3] and got[0].sonar is not None and got[0].sonar_ping is None
    db, dr = _errors(pings[1], got[0].sonar)
    assert np.sqrt(np.mean(np.degrees(db) ** 2)) < 0.5 and np.sqrt(np.mean(dr ** 2)) < 0.04


@pytest.mark.slow
def test_calibration_rechecks_a_wrong_sonar_fit(small_dataset):
    """End to end: one view's detected sonar corners replaced by a wrong fit (6 deg and
    40 cm off) is caught by the camera-informed check after the first solve, re-detected
    at the cameras' plate and the solve run again: the result is that of the clean
    corners (within 1 cm), the sonar found fraction unchanged; without the check the
    wrong corners stay in (the Student-t weights do not remove them)."""
    import dataclasses
    import math

    from sonoptic.calibration.model import SonarCalibration
    from sonoptic.calibration.pipeline import SonarView, calibrate_observations, load_dataset_views
    from sonoptic.calibration.truth import rig_calibration_from_truth

    views, manifest, phantom, sizes = load_dataset_views(small_dataset, detect=True)
    truth = rig_calibration_from_truth(manifest)
    s = manifest["scene"]["rig"]["sonar"]
    sonar = SonarCalibration(name=s["name"], n_beams=s["n_beams"],
                             fov_rad=math.radians(s["fov_deg"]),
                             vertical_aperture_rad=math.radians(s["vertical_aperture_deg"]))

    def run(vs, **k):
        return calibrate_observations(vs, phantom, sizes, sonar=sonar, truth=truth,
                                      footprint_refine=False, **k).to_json()

    clean = run(views)
    assert clean["sonar"]["recheck"] == {"replaced": [], "excluded": [], "recovered": [],
                                         "z": {}}
    k = next(i for i, v in enumerate(views) if v.sonar is not None and len(v.sonar.ids) >= 6)
    sv = views[k].sonar
    bad = list(views)
    bad[k] = dataclasses.replace(views[k], sonar=SonarView(
        sv.ids, sv.bearing_rad + np.radians(6.0), sv.range_m + 0.4, sv.sigma_bearing_rad,
        sv.sigma_range_m, sv.covariance, frame=sv.frame))
    fixed = run(bad)
    kept = run(bad, sonar_recheck=False)
    assert fixed["sonar"]["recheck"]["replaced"] == [views[k].index]
    assert fixed["sonar"]["found_fraction"] == clean["sonar"]["found_fraction"]
    assert "recheck" not in kept["sonar"]
    for cam in ("camera1", "camera2"):
        a = np.array(clean["camera_to_sonar"][cam]["translation_m"])
        b = np.array(fixed["camera_to_sonar"][cam]["translation_m"])
        c = np.array(kept["camera_to_sonar"][cam]["translation_m"])
        # (measured: 0.4 cm -- the seeded corners of that ping are not the blind ones --
        # against 4.3 cm with the wrong corners kept)
        assert np.linalg.norm(b - a) < 0.01 and np.linalg.norm(c - a) > 0.025, (a, b, c)


def test_a_recheck_that_leaves_too_few_views_keeps_the_first_solve(small_dataset, tmp_path,
                                                                    monkeypatch):
    """When the camera-informed check leaves out so many sonar views that the minimums of
    a calibration no longer hold, the second solve is not run: the first solve stands,
    the summary says why (``sonar.recheck.second_solve``) and a warning names the views
    left out -- the calibration does not die after a first solve that succeeded."""
    import dataclasses
    import math

    from sonoptic.calibration import pipeline as pl
    from sonoptic.calibration.model import SonarCalibration
    from sonoptic.calibration.truth import load_manifest, rig_calibration_from_truth

    from .conftest import truth_points

    manifest, _ = load_manifest(small_dataset)
    pts = truth_points(manifest, tmp_path / "p.csv", seed=2)
    views, manifest, phantom, sizes = pl.load_dataset_views(small_dataset, points=pts,
                                                            detect=False)
    truth = rig_calibration_from_truth(manifest)
    s = manifest["scene"]["rig"]["sonar"]
    sonar = SonarCalibration(name=s["name"], n_beams=s["n_beams"],
                             fov_rad=math.radians(s["fov_deg"]),
                             vertical_aperture_rad=math.radians(s["vertical_aperture_deg"]))
    keep = next(v.index for v in views if v.sonar is not None)

    def leave_out_all_but_one(vs, ph, model, phantom_, recover):
        out = [v if v.sonar is None or v.index == keep else dataclasses.replace(v, sonar=None)
               for v in vs]
        gone = [v.index for v in vs if v.sonar is not None and v.index != keep]
        return out, {"replaced": [], "excluded": gone, "recovered": [], "z": {}}

    def run():
        return pl.calibrate_observations(views, phantom, sizes, sonar=sonar, truth=truth,
                                         footprint_refine=False).to_json()

    first = run()
    monkeypatch.setattr(pl, "_recheck_sonar", leave_out_all_but_one)
    with pytest.warns(UserWarning) as caught:
        got = run()
    said = [str(w.message) for w in caught]
    assert any("left out" in m for m in said) and any("first solve stands" in m for m in said)
    assert got["sonar"]["recheck"]["second_solve"].startswith("not used (only 1 view(s)")
    assert any("first solve stands" in w for w in got["warnings"])
    for cam in ("camera1", "camera2"):
        assert got["camera_to_sonar"][cam]["translation_m"] == pytest.approx(
            first["camera_to_sonar"][cam]["translation_m"], abs=1e-9)
