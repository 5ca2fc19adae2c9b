"""The calibration chain on simulated datasets: accuracy, honesty, degenerate input, CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sonoptic.calibration import CalibrationError, load_rig_calibration, save_camera_info
from sonoptic.calibration.pipeline import (
    CameraView,
    SonarView,
    View,
    calibrate_dataset,
    calibrate_observations,
)
from sonoptic.calibration.truth import load_manifest, rig_calibration_from_truth
from sonoptic.cli import main
from sonoptic.sim import Phantom

from .conftest import truth_points


@pytest.fixture(scope="session")
def picked(small_dataset, tmp_path_factory):
    manifest, _ = load_manifest(small_dataset)
    return truth_points(manifest, tmp_path_factory.mktemp("pts") / "points.csv", seed=1)


@pytest.fixture(scope="session")
def nonlinear(small_dataset, picked):
    return calibrate_dataset(small_dataset, points=picked, detect=False)


def test_nonlinear_recovers_the_rig(nonlinear):
    j = nonlinear.to_json()
    assert j["method"] == "nonlinear"
    for cam in ("camera1", "camera2"):
        c = j["cameras"][cam]
        assert c["rms_px"] < 0.6 and c["found_fraction"] == pytest.approx(1.0)
        e = j["camera_to_sonar"][cam]
        assert set(e) >= {"translation_m", "rotation_deg", "sigma", "error"}
        assert set(e["rotation_deg"]) == {"roll", "pitch", "yaw"}
        assert len(e["sigma"]["translation_m"]) == 3
        err = e["error"]
        # 640x360 and 10 poses: looser than the 1080p / 28-pose figures in the note
        assert err["translation_m"] < 0.03
        assert err["rotation_deg"]["roll"] < 0.3 and err["rotation_deg"]["yaw"] < 0.8
        assert err["rotation_deg"]["pitch"] < 1.5
        sig = e["sigma"]["rotation_deg"]
        for k in ("roll", "pitch", "yaw"):  # the reported sigma covers the error
            assert err["rotation_deg"][k] < 3 * sig[k]
    s = j["sonar"]
    assert s["found_fraction"] == pytest.approx(1.0)
    assert s["rms_bearing_deg"] < 0.2 and s["rms_range_m"] < 0.02


def test_article_method_is_worse_on_the_same_data(small_dataset, picked, nonlinear):
    art = calibrate_dataset(small_dataset, points=picked, detect=False, method="article")
    ja, jn = art.to_json(), nonlinear.to_json()
    assert ja["method"] == "article"
    for cam in ("camera1", "camera2"):
        assert (ja["camera_to_sonar"][cam]["error"]["translation_m"]
                > jn["camera_to_sonar"][cam]["error"]["translation_m"])
        assert art.rig.cameras[cam].plane_homographies  # Eq. 8 per view
    # a plane homography maps a camera corner to the sonar's (x, y) of that corner
    manifest, _ = load_manifest(small_dataset)
    fr = manifest["frames"][0]
    key = next(k for k in art.rig.cameras["camera1"].plane_homographies if k.startswith("0000"))
    h = art.rig.cameras["camera1"].plane_homographies[key]
    c = next(c for c in fr["truth"]["corners"] if c["id"] == "f0")
    uv1 = np.r_[c["cameras"]["camera1"]["uv"], 1.0]
    xy = h @ uv1
    xy = xy[:2] / xy[2]
    sp = c["sonar_polar"]
    assert math.atan2(xy[0], xy[1]) == pytest.approx(sp["bearing_rad"], abs=math.radians(1.0))


def test_mislabelled_corner_does_not_spoil_it(small_dataset, picked, nonlinear, tmp_path):
    lines = picked.read_text().splitlines()
    # swap the ids of two sonar corners of frame 0
    idx = [k for k, ln in enumerate(lines) if ln.startswith("0,sonar,")]
    a, b = lines[idx[0]].split(","), lines[idx[-1]].split(",")
    a[2], b[2] = b[2], a[2]
    lines[idx[0]], lines[idx[-1]] = ",".join(a), ",".join(b)
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines) + "\n")
    res = calibrate_dataset(small_dataset, points=bad, detect=False).to_json()
    assert res["outliers"]["sonar"] >= 1
    good = nonlinear.to_json()
    for cam in ("camera1", "camera2"):
        assert (res["camera_to_sonar"][cam]["error"]["translation_m"]
                < good["camera_to_sonar"][cam]["error"]["translation_m"] + 0.01)


def test_given_intrinsics_and_refusal_of_another_size(small_dataset, picked, tmp_path):
    truth = rig_calibration_from_truth(small_dataset)
    p = save_camera_info(tmp_path / "c1.yaml", truth.cameras["camera1"].intrinsics,
                         camera_name="camera1")
    res = calibrate_dataset(small_dataset, points=picked, detect=False, intrinsics=p)
    k = res.rig.cameras["camera1"].intrinsics.camera_matrix
    assert np.array_equal(k, truth.cameras["camera1"].intrinsics.camera_matrix)
    from sonoptic.calibration import CameraIntrinsics

    other = CameraIntrinsics(truth.cameras["camera1"].intrinsics.camera_matrix,
                             truth.cameras["camera1"].intrinsics.dist_coeffs, (1920, 1080))
    q = save_camera_info(tmp_path / "big.yaml", other, camera_name="camera1")
    with pytest.raises(CalibrationError, match=r"1920x1080.*640x360"):
        calibrate_dataset(small_dataset, points=picked, detect=False, intrinsics=q)


def _views_from(nonlinear_truth_ds):
    return nonlinear_truth_ds


def test_degenerate_inputs_are_refused(small_dataset, picked, tmp_path):
    from sonoptic.calibration.pipeline import load_dataset_views

    views, manifest, phantom, sizes = load_dataset_views(small_dataset, points=picked,
                                                         detect=False)
    with pytest.raises(CalibrationError, match="method"):
        calibrate_observations(views, phantom, sizes, method="magic")
    # one pose only
    with pytest.raises(CalibrationError, match="at least 3 views|one pose only"):
        calibrate_observations(views[:1], phantom, sizes)
    # NaN
    v0 = views[0]
    cv0 = v0.cameras["camera1"]
    nan_uv = cv0.uv.copy()
    nan_uv[0] = np.nan
    broken = [View(v0.index, v0.name, {**v0.cameras, "camera1": CameraView(
        cv0.ids, nan_uv, cv0.sigma_px)}, v0.sonar)] + views[1:]
    with pytest.raises(CalibrationError, match="NaN"):
        calibrate_observations(broken, phantom, sizes)
    # fewer than 6 sonar correspondences (2 per view in two views)
    few = []
    for v in views[:2]:
        s = v.sonar
        assert s is not None
        few.append(View(v.index, v.name, v.cameras, SonarView(
            s.ids[:2], s.bearing_rad[:2], s.range_m[:2], s.sigma_bearing_rad[:2],
            s.sigma_range_m[:2])))
    few += [View(v.index, v.name, v.cameras, None) for v in views[2:]]
    with pytest.raises(CalibrationError, match="at least 2 views with sonar"):
        calibrate_observations(few, phantom, sizes)
    # collinear corners only: no intrinsics can come from them
    line = []
    for v in views:
        cv_ = v.cameras["camera1"]
        keep = [k for k, i in enumerate(cv_.ids) if i.startswith("n0")]
        line.append(View(v.index, v.name, {"camera1": CameraView(
            [cv_.ids[k] for k in keep], cv_.uv[keep], cv_.sigma_px[keep])}, v.sonar))
    with pytest.raises(CalibrationError, match="non-collinear"):
        calibrate_observations(line, phantom, {"camera1": sizes["camera1"]})


def test_mismatched_image_sizes_are_refused(small_dataset, tmp_path):
    import shutil

    import cv2

    ds = tmp_path / "ds"
    shutil.copytree(small_dataset, ds)
    manifest, _ = load_manifest(ds)
    rel = manifest["frames"][1]["files"]["camera1"]
    img = cv2.imread(str(ds / rel))
    cv2.imwrite(str(ds / rel), cv2.resize(img, (320, 180)))
    with pytest.raises(CalibrationError, match=r"320x180 differs"):
        calibrate_dataset(ds)


def test_cli_json_and_files(small_dataset, picked, tmp_path, capsys):
    out = tmp_path / "rig_calibration.yaml"
    rc = main(["calibrate", str(small_dataset), "-o", str(out), "--points", str(picked),
               "--no-detect", "--json"])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["method"] == "nonlinear"
    for cam in ("camera1", "camera2"):
        assert {"rms_px", "found_fraction"} <= set(doc["cameras"][cam])
        e = doc["camera_to_sonar"][cam]
        assert len(e["translation_m"]) == 3
        assert set(e["sigma"]["rotation_deg"]) == {"roll", "pitch", "yaw"}
        assert set(e["error"]["rotation_deg"]) == {"roll", "pitch", "yaw"}
        assert isinstance(e["error"]["translation_m"], float)
        assert (tmp_path / f"rig_calibration.{cam}.camera_info.yaml").is_file()
        assert (tmp_path / f"rig_calibration.{cam}.opencv.yaml").is_file()
    assert {"rms_bearing_deg", "rms_range_m", "found_fraction"} <= set(doc["sonar"])
    manifest, _ = load_manifest(small_dataset)
    from sonoptic.calibration import rig_name_for

    rig = load_rig_calibration(out, expect_rig=rig_name_for(manifest["scene"]["rig"]),
                               expect_image_sizes=(640, 360))
    assert rig.cameras["camera1"].camera_to_sonar.covariance is not None
    rc = main(["calibrate", str(small_dataset), "-o", str(out), "--points", str(picked),
               "--no-detect", "--method", "article"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "camera1 -> sonar" in text and "view" in text.splitlines()[0]


def test_cli_bad_points_line_is_named(small_dataset, tmp_path, capsys):
    p = tmp_path / "p.csv"
    p.write_text("frame,sensor,id,u_px,v_px,bearing_deg,range_m\n0,camera1,n11,1,2,,\n"
                 "0,camera1,n12,abc,2,,\n")
    rc = main(["calibrate", str(small_dataset), "-o", str(tmp_path / "x.yaml"), "--points",
               str(p), "--no-detect"])
    assert rc == 1
    assert "line 3" in capsys.readouterr().err


def test_truth_rig_has_phantom():
    assert Phantom().shape == (4, 4)


def test_another_rig_in_turbid_water(other_rig_dataset, tmp_path):
    manifest, _ = load_manifest(other_rig_dataset)
    pts = truth_points(manifest, tmp_path / "p.csv", seed=2)
    j = calibrate_dataset(other_rig_dataset, points=pts, detect=False).to_json()
    art = calibrate_dataset(other_rig_dataset, points=pts, detect=False,
                            method="article").to_json()
    for cam in ("camera1", "camera2"):
        err = j["camera_to_sonar"][cam]["error"]
        sig = j["camera_to_sonar"][cam]["sigma"]
        assert err["translation_m"] < 0.04
        assert err["rotation_deg"]["roll"] < 0.4 and err["rotation_deg"]["yaw"] < 1.0
        for k in ("roll", "pitch", "yaw"):
            assert err["rotation_deg"][k] < 3 * sig["rotation_deg"][k]
        assert (art["camera_to_sonar"][cam]["error"]["translation_m"] > err["translation_m"])


def test_sparse_sonar_corners_warn(small_dataset, picked):
    from sonoptic.calibration.pipeline import load_dataset_views

    views, _m, phantom, sizes = load_dataset_views(small_dataset, points=picked, detect=False)
    half = [v if k % 2 == 0 else View(v.index, v.name, v.cameras, None)
            for k, v in enumerate(views)]
    with pytest.warns(UserWarning, match="sonar corners in only 50%"):
        res = calibrate_observations(half, phantom, sizes)
    assert res.to_json()["warnings"]


def test_views_detected_on_several_threads_are_those_of_one(small_dataset, monkeypatch):
    """``load_dataset_views`` detects the views on ``DETECT_WORKERS`` threads: the same
    corners, in the same view order, as one thread."""
    from sonoptic.calibration import pipeline as pl

    monkeypatch.setattr(pl, "DETECT_WORKERS", 1)
    one, *_ = pl.load_dataset_views(small_dataset)
    monkeypatch.setattr(pl, "DETECT_WORKERS", 3)
    many, *_ = pl.load_dataset_views(small_dataset)
    assert [v.index for v in many] == [v.index for v in one]
    for a, b in zip(one, many, strict=True):
        assert sorted(a.cameras) == sorted(b.cameras)
        for cam in a.cameras:
            assert a.cameras[cam].ids == b.cameras[cam].ids
            np.testing.assert_array_equal(a.cameras[cam].uv, b.cameras[cam].uv)
        assert (a.sonar is None) == (b.sonar is None)
        if a.sonar is not None and b.sonar is not None:
            assert a.sonar.ids == b.sonar.ids
            np.testing.assert_array_equal(a.sonar.range_m, b.sonar.range_m)
