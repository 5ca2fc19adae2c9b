"""ROS 2 bag input of ``sonoptic calibrate``: topics, pairing, still views, end to end."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from sonoptic.calibration import CalibrationError
from sonoptic.calibration.bag import (
    DEFAULT_STILL_THRESHOLD,
    SELECTIONS,
    calibrate_bag,
    is_bag,
    load_bag_views,
    load_phantom,
    pair_by_time,
    record_phantom_bag,
    select_still,
)
from sonoptic.calibration.io import save_rig_calibration
from sonoptic.calibration.points import PickedPoint, write_points
from sonoptic.cli import main
from sonoptic.sim import PhantomPose, Scene
from sonoptic.sim.dataset import ground_truth
from sonoptic.sim.geometry import place_phantom

SIZE = (960, 540)
POSES = [PhantomPose(depth_m=z, distance_m=d, rotation_deg=a)
         for z, d, a in ((2.0, 4.5, 0.0), (2.2, 5.0, -30.0), (2.2, 5.5, 45.0),
                         (2.2, 5.0, 30.0), (2.2, 6.0, -45.0), (2.0, 4.5, -15.0))]
HOLD, MOVE = 4, 2


@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """6 poses held 4 frames each, 2 moving frames between, raw images, and the truth."""
    out = tmp_path_factory.mktemp("calbag")
    truth = record_phantom_bag(out / "session", POSES, camera_size=SIZE, hold_frames=HOLD,
                               move_frames=MOVE, seed=1, n_elevation_samples=8)  # fast
    ref = save_rig_calibration(out / "truth.yaml", truth)
    return out / "session", Path(ref)


def _hold_middles() -> list[int]:
    """The middle frame of every hold (each hold is one still segment)."""
    return [k * (HOLD + MOVE) + (HOLD - 1) // 2 for k in range(len(POSES))]


def test_constants_match_the_command() -> None:
    from sonoptic.commands import calibrate as cmd

    assert cmd.SELECTIONS == SELECTIONS
    assert cmd.DEFAULT_STILL_THRESHOLD == DEFAULT_STILL_THRESHOLD


def test_pair_by_time_nearest_within_tolerance() -> None:
    ref = [100, 200, 300, 1000]
    got = pair_by_time(ref, {"a": [90, 205, 260], "b": [0, 1010]}, tolerance_ns=20)
    assert got == [{"a": 0}, {"a": 1}, {}, {"b": 1}]
    # a tie goes to the earlier frame
    assert pair_by_time([150], {"a": [100, 200]}, tolerance_ns=60) == [{"a": 0}]


def test_select_still_takes_the_middle_of_long_runs() -> None:
    s = [None, 1, 1, 1, 2, 3, None, 4, 4, 4, 4, None]
    assert select_still(s, min_run=3) == [2, 8]
    assert select_still(s, min_run=1) == [2, 4, 5, 8]
    assert select_still([], min_run=1) == []
    assert select_still([None, None], min_run=1) == []
    assert select_still([(("a", 1),)] * 3, min_run=3) == [1]


def test_is_bag(bag, tmp_path) -> None:
    path, _ = bag
    assert is_bag(path)
    assert not is_bag(tmp_path)
    (tmp_path / "manifest.json").write_text("{}")
    assert not is_bag(tmp_path)


def test_phantom_file(tmp_path) -> None:
    f = tmp_path / "ph.yaml"
    f.write_text("layout: [GARB, AAGR, RBAA, BGRA]\nplate_size_m: 0.35\n")
    ph = load_phantom(f)
    assert ph.layout == ("GARB", "AAGR", "RBAA", "BGRA") and ph.plate_size_m == 0.35
    (tmp_path / "scene.json").write_text(json.dumps({"phantom": {"frame_size_m": 1.6}}))
    assert load_phantom(tmp_path / "scene.json").frame_size_m == 1.6
    f.write_text("layot: [GARB]\n")
    with pytest.raises(CalibrationError, match=r"ph\.yaml.*layot"):
        load_phantom(f)
    with pytest.raises(CalibrationError, match="no such phantom file"):
        load_phantom(tmp_path / "missing.yaml")


def test_still_views_are_the_held_poses(bag) -> None:
    path, _ = bag
    bv = load_bag_views(path, detect=False)
    assert bv.topics == {"cameras": {"camera1": "/camera1/image_raw",
                                     "camera2": "/camera2/image_raw"}, "sonar": "/sonar/image"}
    n = (HOLD + MOVE) * (len(POSES) - 1) + HOLD
    assert bv.pairs == n  # the sonar pings 10 ms after the cameras, within the tolerance
    assert bv.selected == _hold_middles()
    assert bv.image_sizes == {"camera1": SIZE, "camera2": SIZE}
    assert bv.sonar.name == "sonar" and bv.sonar.n_beams and bv.rig_name == "simulated-phantom"
    # one still segment per hold, moving frames alone in theirs
    seg = bv.segments["camera1"]
    for k in range(len(POSES)):
        hold = seg[k * (HOLD + MOVE): k * (HOLD + MOVE) + HOLD]
        assert len(set(hold)) == 1 and seg.count(hold[0]) == HOLD, (k, seg)
    m = np.array(bv.motion["camera1"][1:HOLD])
    assert np.all(m < DEFAULT_STILL_THRESHOLD)  # held frames differ by about the noise
    every = load_bag_views(path, detect=False, select="every", every=7)
    assert every.selected == list(range(0, n, 7))
    assert not every.warnings  # the recorder wrote /rig/tilt
    # a tolerance below the sonar's 10 ms delay pairs nothing
    with pytest.raises(CalibrationError, match="no sonar ping has a camera frame"):
        load_bag_views(path, detect=False, sync_tolerance_s=0.005)
    with pytest.raises(CalibrationError, match="no calibration view"):
        load_bag_views(path, detect=False, still_frames=HOLD + 1)


def test_bad_topics_and_options_are_named(bag) -> None:
    path, _ = bag
    with pytest.raises(CalibrationError, match="no camera topic '/cam9/image'.*topics:"):
        load_bag_views(path, detect=False, camera_topics=["/cam9/image"])
    with pytest.raises(CalibrationError, match="camera topic '/sonar/image' carries"):
        load_bag_views(path, detect=False, camera_topics={"c": "/sonar/image"})
    with pytest.raises(CalibrationError, match="sonar topic '/camera1/image_raw' carries"):
        load_bag_views(path, detect=False, sonar_topic="/camera1/image_raw")
    with pytest.raises(CalibrationError, match="select"):
        load_bag_views(path, select="some")
    with pytest.raises(CalibrationError, match="every"):
        load_bag_views(path, select="every", every=0)


def _truth_points(path: Path, views: list[int], out: Path, *, seed: int = 0) -> Path:
    """True corners of the held poses (+ picking noise) as a points file, frame = ping."""
    rng = np.random.default_rng(seed)
    scene = Scene()
    cams = [c.scaled(*SIZE) for c in scene.rig.cameras]
    pts = []
    for k, frame in enumerate(views):
        tr = ground_truth(scene, place_phantom(scene.phantom, POSES[k], scene.rig), cams)
        for c in tr["corners"]:
            for cam, o in c["cameras"].items():
                if c["optical"] and o["visible"]:
                    u, v = np.asarray(o["uv"]) + rng.normal(0.0, 0.3, 2)
                    pts.append(PickedPoint(frame, cam, c["id"], float(u), float(v),
                                           sigma_px=0.3))
            sp = c["sonar_polar"]
            if c["sonar"] and sp["visible"]:
                pts.append(PickedPoint(frame, "sonar", c["id"],
                                       bearing_deg=math.degrees(sp["bearing_rad"])
                                       + rng.normal(0, 0.1),
                                       range_m=sp["range_m"] + rng.normal(0, 0.01),
                                       sigma_bearing_deg=0.1, sigma_range_m=0.01))
    return write_points(out, pts)


def test_points_on_a_bag(bag, tmp_path) -> None:
    path, ref = bag
    pts = _truth_points(path, _hold_middles(), tmp_path / "p.csv")
    res = calibrate_bag(path, points=pts, detect=False, reference=ref)
    for c, e in res.summary["camera_to_sonar"].items():
        assert e["error"]["translation_m"] < 0.03, (c, e)
        assert e["error"]["rotation_deg"]["yaw"] < 0.3, (c, e)
    assert res.summary["bag"]["views"] == _hold_middles()
    with pytest.raises(CalibrationError, match="frame 999: no such sonar ping"):
        calibrate_bag(path, points=write_points(tmp_path / "q.csv", [
            PickedPoint(999, "camera1", "n11", 1.0, 2.0)]), detect=False)


def test_cli_on_a_bag_detects_and_calibrates(bag, tmp_path, capsys) -> None:
    """End to end: the recorded bag, automatic corners in camera and sonar, both methods."""
    path, ref = bag
    out = tmp_path / "rig.yaml"
    rc = main(["calibrate", str(path), "-o", str(out), "--json", "--reference", str(ref),
               "--intrinsics", str(ref)])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["method"] == "nonlinear" and doc["bag"]["views"] == _hold_middles()
    for c in ("camera1", "camera2"):
        cam = doc["cameras"][c]
        assert cam["found_fraction"] >= 0.9 and cam["rms_px"] < 1.0, (c, cam)
        e = doc["camera_to_sonar"][c]["error"]
        # 6 poses only, automatic sonar corners: ~10 cm, ~1 deg (measured 10.2 cm, yaw
        # 0.8 deg; the 28-pose figures are in docs/calibration.md); a wrong pairing or a
        # moving view would be off by metres
        assert e["translation_m"] < 0.2, (c, e)
        assert e["rotation_deg"]["roll"] < 1.0 and e["rotation_deg"]["yaw"] < 2.0, (c, e)
    assert doc["sonar"]["found_fraction"] >= 0.8
    assert out.is_file() and (tmp_path / "rig.camera1.camera_info.yaml").is_file()


def test_cli_article_method_on_a_bag(bag, tmp_path, capsys) -> None:
    path, ref = bag
    pts = _truth_points(path, _hold_middles(), tmp_path / "p.csv")
    rc = main(["calibrate", str(path), "-o", str(tmp_path / "a.yaml"), "--json", "--method",
               "article", "--points", str(pts), "--no-detect", "--reference", str(ref)])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["method"] == "article" and doc["cameras"]["camera1"]["rms_px"] < 1.0
    assert doc["camera_to_sonar"]["camera1"]["error"]["translation_m"] < 1.0


def test_cli_bag_options_refused_for_a_folder(tmp_path, capsys) -> None:
    (tmp_path / "manifest.json").write_text(json.dumps({"frames": []}))
    rc = main(["calibrate", str(tmp_path), "--select", "every"])
    assert rc != 0
    assert "--select apply to ROS 2 bags only" in capsys.readouterr().err


def test_simulate_bag_gives_the_folder_views(tmp_path) -> None:
    """``sonoptic simulate --bag`` writes the same frames to the folder and to a bag (one
    message per pose): ``--select every --every 1`` must give the folder path's views."""
    from sonoptic.calibration.pipeline import load_dataset_views
    from sonoptic.sim import write_dataset

    poses = POSES[:3]
    out = write_dataset(tmp_path / "ds", Scene(), poses, seed=2, camera_size=(640, 360),
                        bag=True)
    out = Path(out).parent if Path(out).is_file() else Path(out)
    folder, _m, _ph, sizes = load_dataset_views(out)
    from sonoptic.io.native import open_npz
    from sonoptic.io.rosbag import RosbagSonarFile

    with open_npz(out / "sonar.npz") as npz, RosbagSonarFile(out / "bag") as rb:
        for k in range(len(poses)):
            fa, fb = npz[k], rb[k]
            np.testing.assert_array_equal(fa.intensity, fb.intensity)
            np.testing.assert_array_equal(fa.bearings_rad, fb.bearings_rad)
            np.testing.assert_allclose(fa.ranges_m, fb.ranges_m, atol=1e-6)  # float32
        f0 = npz[0]
    dr = float(np.median(np.diff(f0.ranges_m)))
    db = float(np.median(np.abs(np.diff(f0.bearings_rad))))
    tilt = Scene().rig.sonar.mount.tilt_deg  # the bag has no /rig/tilt, the NPZ keeps it
    bv = load_bag_views(out / "bag", select="every", every=1, sync_tolerance_s=0.0,
                        sonar_tilt_deg=tilt)
    assert bv.selected == [0, 1, 2] and bv.image_sizes == sizes
    assert not bv.warnings
    for a, b in zip(folder, bv.views, strict=True):
        for cam in ("camera1", "camera2"):
            ca, cb = a.cameras[cam], b.cameras[cam]
            assert ca.ids == cb.ids
            np.testing.assert_array_equal(ca.uv, cb.uv)  # the same pixels, the same corners
        assert (a.sonar is None) == (b.sonar is None)
        if a.sonar is not None and b.sonar is not None:
            assert a.sonar.ids == b.sonar.ids
            # the pings are the same up to float32 rounding of the ranges (checked
            # above), but the footprint fit is not smooth in its input (its seeds and
            # scans are discrete): equal within the detector's own uncertainty
            sr = np.hypot(a.sonar.sigma_range_m, b.sonar.sigma_range_m)
            sb = np.hypot(a.sonar.sigma_bearing_rad, b.sonar.sigma_bearing_rad)
            assert np.all(np.abs(a.sonar.range_m - b.sonar.range_m) <= 3 * sr + 0.5 * dr)
            assert np.all(np.abs(a.sonar.bearing_rad - b.sonar.bearing_rad)
                          <= 3 * sb + 0.5 * db)


def test_damaged_bag_is_named(bag, tmp_path) -> None:
    import shutil

    from sonoptic.io.rosbag import RosbagSonarFile

    src, _ = bag
    with RosbagSonarFile(src) as son:
        pings = [son[0], son[1]]
    from sonoptic.io.rosbag import BagWriter

    rgb = np.zeros((64, 96, 3), np.uint8)
    with BagWriter(tmp_path / "small") as w:
        for ping in pings:
            w.add_image("/camera1/image_raw", rgb, timestamp_ns=ping.timestamp_ns)
            w.add_sonar("/sonar/image", ping)
    # a sqlite3 bag (ros2 bag's older storage) reads the same
    with BagWriter(tmp_path / "lite", storage="sqlite3") as w:
        for ping in pings:
            w.add_image("/camera1/image_raw", rgb, timestamp_ns=ping.timestamp_ns)
            w.add_sonar("/sonar/image", ping)
    lite = load_bag_views(tmp_path / "lite", detect=False, select="every", every=1)
    assert lite.selected == [0, 1] and lite.image_sizes == {"camera1": (96, 64)}
    assert is_bag(next((tmp_path / "lite").glob("*.db3")))
    cut = tmp_path / "cut"
    shutil.copytree(tmp_path / "small", cut)
    f = next(cut.glob("*.mcap"))
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    with pytest.raises(CalibrationError, match=r"cut.*mcap"):
        load_bag_views(cut, detect=False, select="every", every=1)
