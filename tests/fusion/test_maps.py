"""Fusion maps: IoU against ground truth, the one-remap live path, cache, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from sonoptic.fusion import FusionError, fuse_into_fan, fusion_maps
from sonoptic.fusion.iou import fused_phantom_iou, iou_table
from sonoptic.sonar.fan import fan_geometry, render


@pytest.fixture(scope="module")
def geo(sim_pose):
    _, fr, _, _ = sim_pose
    return fan_geometry(fr.sonar.bearings_rad, fr.sonar.ranges_m, height=600)


def test_plane_fusion_puts_the_phantom_where_the_sonar_sees_it(sim_pose, geo):
    _, fr, calib, plane = sim_pose
    for cam in ("camera1", "camera2"):
        m = fusion_maps(geo, calib.camera(cam), method="plane", plane=plane)
        score = fused_phantom_iou(m, fr.camera_masks[cam], fr.sonar_mask)
        assert score["iou"] > 0.85, score
        assert score["optical_px"] > 500


def test_wrong_plane_scores_low(sim_pose, geo):
    from sonoptic.fusion import ScenePlane

    _, fr, calib, plane = sim_pose
    good = fusion_maps(geo, calib.camera("camera1"), method="plane", plane=plane)
    shifted = ScenePlane(plane.normal, plane.offset_m + 0.10)  # 10 cm off
    bad = fusion_maps(geo, calib.camera("camera1"), method="plane", plane=shifted)
    mask, son = fr.camera_masks["camera1"], fr.sonar_mask
    assert (fused_phantom_iou(bad, mask, son)["iou"]
            < fused_phantom_iou(good, mask, son)["iou"] - 0.25)


def test_a_plane_no_camera_pixel_reaches_is_a_clear_error(sim_pose, geo):
    from sonoptic.fusion import ScenePlane

    _, fr, calib, _ = sim_pose
    beyond = ScenePlane(np.array([0.0, 1.0, 0.0]), float(fr.sonar.ranges_m[-1]) + 15.0)
    with pytest.raises(FusionError, match="camera1 sees no part of the fan"):
        fusion_maps(geo, calib.camera("camera1"), method="plane", plane=beyond)


def test_live_step_colours_only_covered_pixels(sim_pose, geo):
    _, fr, calib, plane = sim_pose
    m = fusion_maps(geo, calib.camera("camera1"), method="plane", plane=plane)
    assert fusion_maps(geo, calib.camera("camera1"), method="plane", plane=plane) is m
    fan = render(fr.sonar, height=600)
    img = np.full_like(fr.images["camera1"], 0)
    img[..., 0] = 255  # pure red camera
    out = fuse_into_fan(img, fan, m, opacity=1.0)
    covered = m.full_valid()
    assert covered.any()
    assert np.array_equal(out[~covered], fan[~covered])
    assert (out[covered][:, 0] >= 250).mean() > 0.95
    assert (out[covered][:, 1] <= 5).mean() > 0.95
    half = fuse_into_fan(img, fan, m, opacity=0.5)
    diff = half[covered].astype(int) - (fan[covered].astype(int) + out[covered]) / 2
    assert np.abs(diff).max() <= 1.01


def test_arc_and_article_methods(sim_pose, geo):
    import math

    import cv2

    _, fr, calib, _ = sim_pose
    cam = calib.camera("camera1")
    arc = fusion_maps(geo, cam, method="arc", n_arc=8, half_aperture_rad=math.radians(10))
    assert arc.coverage > 0.2 and len(arc.layers) == 8
    uv, xy = [], []
    for c in fr.truth["corners"]:
        sp = c["sonar_polar"]
        if c["cameras"]["camera1"]["visible"] and sp["visible"]:
            uv.append(c["cameras"]["camera1"]["uv"])
            xy.append([sp["range_m"] * math.sin(sp["bearing_rad"]),
                       sp["range_m"] * math.cos(sp["bearing_rad"])])
    h, _ = cv2.findHomography(np.array(uv), np.array(xy), 0)
    art = fusion_maps(geo, cam, method="article", homography=h)
    assert fused_phantom_iou(art, fr.camera_masks["camera1"], fr.sonar_mask)["iou"] > 0.5


def test_bad_input_is_refused(sim_pose, geo):
    _, fr, calib, plane = sim_pose
    m = fusion_maps(geo, calib.camera("camera1"), method="plane", plane=plane)
    fan = render(fr.sonar, height=600)
    with pytest.raises(FusionError, match="calibration is for 960x540"):
        fuse_into_fan(np.zeros((1080, 1920, 3), np.uint8), fan, m)
    with pytest.raises(FusionError, match="sonar geometry"):
        fuse_into_fan(fr.images["camera1"], fan[:-2], m)
    with pytest.raises(FusionError, match="needs a scene plane"):
        fusion_maps(geo, calib.camera("camera1"), method="plane")
    with pytest.raises(FusionError, match="method"):
        fusion_maps(geo, calib.camera("camera1"), method="magic")


def test_iou_table_layout():
    rows = [{"distance_m": d, "camera": c, "iou": v} for d, c, v in
            [(5, "camera1", 0.8), (5, "camera1", 0.6), (5, "camera2", 0.9), (6, "camera1", 1.0)]]
    t = iou_table(rows)
    assert t["rows"][0] == {"distance_m": 5.0, "camera": "camera1", "iou": 0.7, "n": 2}
    assert t["by_distance"][0]["mean"] == pytest.approx(0.7666666, abs=1e-6)
    assert t["mean"] == pytest.approx(0.825)
    with pytest.raises(FusionError):
        iou_table([])
