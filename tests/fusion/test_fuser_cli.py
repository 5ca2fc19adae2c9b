"""Fuser checks, recordings (dataset folder and ROS 2 bag), ``sonoptic fuse`` end to end."""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import pytest

from sonoptic.calibration.io import save_rig_calibration
from sonoptic.calibration.truth import rig_calibration_from_truth
from sonoptic.cli import main
from sonoptic.fusion import FusionError
from sonoptic.fusion.fuser import Fuser
from sonoptic.fusion.overlay import coloured_returns, returns_mask, sonar_overlay, write_ply
from sonoptic.fusion.recording import open_recording
from sonoptic.sim import PhantomPose, Scene, write_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("fuse")
    poses = [PhantomPose(depth_m=2.2, distance_m=5.0, rotation_deg=a) for a in (0.0, 20.0)]
    write_dataset(root / "ds", Scene(), poses, camera_size=(640, 360), bag=True)
    calib = rig_calibration_from_truth(root / "ds")
    save_rig_calibration(root / "rig.yaml", calib)
    return root, calib


def test_fuser_refuses_what_does_not_fit(sim_pose):
    _, fr, calib, plane = sim_pose
    fu = Fuser(calib, method="plane", plane=plane, fan_height=400)
    res = fu.fuse(fr.images, fr.sonar)
    assert res.image.shape == res.sonar.shape and res.maps["camera1"].coverage > 0
    with pytest.raises(FusionError, match="no image of camera 'camera2'"):
        fu.fuse({"camera1": fr.images["camera1"]}, fr.sonar)
    small = {k: np.ascontiguousarray(v[::2, ::2]) for k, v in fr.images.items()}
    with pytest.raises(FusionError, match="calibrated at 960x540"):
        fu.fuse(small, fr.sonar)
    cut = dataclasses.replace(fr.sonar, intensity=fr.sonar.intensity[:, :700],
                              bearings_rad=fr.sonar.bearings_rad[:700],
                              beam_widths_rad=None)
    with pytest.raises(FusionError, match="768 beams"):
        fu.fuse(fr.images, cut)
    shorter = dataclasses.replace(fr.sonar, intensity=fr.sonar.intensity[:1200],
                                  ranges_m=fr.sonar.ranges_m[:1200])
    with pytest.raises(FusionError, match="sonar geometry changed"):
        fu.fuse(fr.images, shorter)
    with pytest.raises(FusionError, match="needs a scene plane"):
        Fuser(calib, method="plane")


def test_stereo_fuser_finds_the_phantom_plane(sim_pose):
    import math

    _, fr, calib, plane = sim_pose
    res = Fuser(calib, method="stereo", fan_height=400).fuse(fr.images, fr.sonar)
    assert res.plane_fit is not None
    n = res.plane.normal
    assert math.degrees(math.acos(abs(float(n @ plane.normal)))) < 2.0
    assert abs(abs(res.plane.offset_m) - abs(plane.offset_m)) < 0.03


def test_overlay_and_ply(sim_pose, tmp_path):
    _, fr, calib, plane = sim_pose
    cam = calib.camera("camera1")
    mask = fr.sonar_mask
    img = sonar_overlay(fr.images["camera1"], fr.sonar, cam, plane=plane, mask=mask)
    changed = np.any(img != fr.images["camera1"], axis=2)
    # the returns land on the phantom in the camera image
    on = changed & fr.camera_masks["camera1"]
    assert on.sum() > 0.5 * (changed[:, :800]).sum()
    assert returns_mask(fr.sonar).any()
    pts, col = coloured_returns(fr.sonar, fr.images, [calib.camera(c) for c in calib.cameras],
                                plane=plane, mask=mask)
    path = write_ply(tmp_path / "p.ply", pts, col)
    raw = path.read_bytes()
    head = raw[:raw.index(b"end_header\n") + 11].decode()
    assert f"element vertex {pts.shape[0]}" in head and pts.shape[0] > 100
    assert len(raw) - len(head) == pts.shape[0] * 15
    write_ply(tmp_path / "a.ply", pts[:3], col[:3], binary=False)
    assert (tmp_path / "a.ply").read_text().count("\n") == 11 + 3
    with pytest.raises(FusionError, match="colors"):
        write_ply(tmp_path / "b.ply", pts, col[:-1])


def test_recordings_pair_every_stream(dataset):
    root, calib = dataset
    for src in (root / "ds", root / "ds" / "bag"):
        rec = open_recording(src, calib)
        frames = list(rec)
        assert len(frames) == 2 and set(frames[0].images) == {"camera1", "camera2"}
        assert frames[0].images["camera1"].shape == (360, 640, 3)


def test_recording_errors(dataset, tmp_path):
    root, calib = dataset
    other = dataclasses.replace(calib, rig_name="rig-00000000")
    with pytest.raises(FusionError, match="rig-00000000"):
        open_recording(root / "ds", other)
    man = json.loads((root / "ds" / "manifest.json").read_text())
    for fr in man["frames"]:
        del fr["files"]["camera2"]
    bad = tmp_path / "ds"
    bad.mkdir()
    (bad / "manifest.json").write_text(json.dumps(man))
    with pytest.raises(FusionError, match="no camera stream 'camera2'"):
        open_recording(bad, calib)
    from sonoptic.io.rosbag import BagWriter

    w = BagWriter(tmp_path / "bag", storage="mcap")
    w.add_image("/camera1/image_raw", np.zeros((360, 640, 3), np.uint8), timestamp_ns=1)
    w.add_image("/camera2/image_raw", np.zeros((360, 640, 3), np.uint8), timestamp_ns=1)
    w.close()
    with pytest.raises(FusionError, match="no sonar stream"):
        open_recording(tmp_path / "bag", calib)


def test_cli_fuse_pair_video_and_errors(dataset, tmp_path, capsys):
    root, _ = dataset
    ds = root / "ds"
    man = json.loads((ds / "manifest.json").read_text())
    files = man["frames"][0]["files"]
    rig = str(root / "rig.yaml")
    out = tmp_path / "f.png"
    args = ["fuse", "--calibration", rig, "--camera", str(ds / files["camera1"]),
            "--camera", f"camera2={ds / files['camera2']}", "--sonar", str(ds / "sonar.npz")]
    assert main([*args, "-o", str(out), "--fan-height", "500", "--ply",
                 str(tmp_path / "r.ply")]) == 0
    img = cv2.imread(str(out))
    assert img is not None and img.shape[0] == 500
    assert main([*args, "-o", str(tmp_path / "o.png"), "--overlay"]) == 0
    assert cv2.imread(str(tmp_path / "o.png")).shape[:2] == (360, 640)
    assert main(["fuse", "--calibration", rig, str(ds / "bag"), "-o", str(tmp_path / "v.mp4"),
                 "--no-bar", "--fan-height", "400"]) == 0
    cap = cv2.VideoCapture(str(tmp_path / "v.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 2
    cap.release()
    capsys.readouterr()
    big = tmp_path / "big.png"
    cv2.imwrite(str(big), np.zeros((720, 1280, 3), np.uint8))
    assert main(["fuse", "--calibration", rig, "--camera", str(big), "--sonar",
                 str(ds / "sonar.npz"), "-o", str(tmp_path / "x.png")]) == 1
    assert "calibrated at 640x360" in capsys.readouterr().err
    assert main(["fuse", "--calibration", rig, "--camera", str(big), "-o",
                 str(tmp_path / "x.png")]) == 1
    assert "--sonar" in capsys.readouterr().err
