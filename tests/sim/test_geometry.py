"""Geometry: projections, rendered corners against the models, masks against polygons, tilt."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from sonoptic.sim.dataset import corner_table, ground_truth
from sonoptic.sim.geometry import (
    Pose,
    bearing_table_rad,
    camera_pose,
    fractional_beam_index,
    place_phantom,
    project_camera,
    project_sonar,
    sonar_pose,
)
from sonoptic.sim.optical import render_camera
from sonoptic.sim.scene import ARTICLE_POSES, Mount, Phantom, PhantomPose, Rig, Scene, Water
from sonoptic.sim.sonar import render_sonar


def test_bearing_table_nonuniform_sine_spacing() -> None:
    s = Scene().rig.sonar
    b = bearing_table_rad(s)
    assert b.size == 768 and np.all(np.diff(b) > 0)
    assert math.isclose(math.degrees(b[-1] - b[0]), 130.0, rel_tol=1e-9)
    np.testing.assert_allclose(np.diff(np.sin(b)), np.diff(np.sin(b))[0], rtol=1e-9)
    d = np.degrees(np.diff(b))
    assert d.min() == pytest.approx(0.1354, abs=1e-3) and d.max() == pytest.approx(0.3185, abs=1e-3)


def test_project_camera_matches_opencv() -> None:
    scene = Scene()
    cam = scene.rig.cameras[0]
    pose = camera_pose(scene.rig, cam)
    pts = np.random.default_rng(0).uniform([-2, 3, -3], [2, 7, 0], size=(200, 3))
    uv, vis = project_camera(pts, cam, pose)
    rvec, tvec = pose.opencv_extrinsics()
    k = np.array([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1]])
    ref, _ = cv2.projectPoints(pts, rvec, tvec, k, np.array(cam.distortion))
    np.testing.assert_allclose(uv, ref.reshape(-1, 2), atol=1e-6)
    assert vis.any()


def test_camera_frame_conventions() -> None:
    rig = Rig()
    cam = dataclasses.replace(rig.cameras[0], mount=Mount((0, 0, 0), tilt_deg=0.0))
    pose = camera_pose(rig, cam)
    # camera z forward = world +y, camera y down = world -z
    np.testing.assert_allclose(pose.rotation[:, 2], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(pose.rotation[:, 1], [0, 0, -1], atol=1e-12)
    p = Pose(pose.rotation, pose.translation)
    np.testing.assert_allclose(p.to_sensor(p.to_world([1.0, 2.0, 3.0])), [1, 2, 3])


def test_sonar_projection_formula() -> None:
    rig = dataclasses.replace(Rig(), sonar=dataclasses.replace(
        Rig().sonar, mount=Mount((0, 0, 0), tilt_deg=0.0)))
    pose = sonar_pose(rig)
    p = pose.to_world(np.array([[1.0, 4.0, 0.5]]))
    out = project_sonar(p, rig.sonar, pose)
    r = math.sqrt(1 + 16 + 0.25)
    assert out["range_m"][0] == pytest.approx(r)
    assert out["bearing_rad"][0] == pytest.approx(math.atan2(1, 4))
    assert out["elevation_rad"][0] == pytest.approx(math.asin(0.5 / r))
    assert bool(out["visible"][0])


def test_phantom_rotation_sign() -> None:
    scene = Scene()
    pl = place_phantom(scene.phantom, PhantomPose(depth_m=2, distance_m=5, rotation_deg=30),
                       scene.rig)
    right = pl.to_world(np.array([[0.75, 0.0]]))[0]
    assert right[1] > pl.centre[1]  # right edge away from the rig


def _pinhole_scene(width: int = 960, height: int = 540) -> tuple[Scene, object]:
    base = Scene()
    cam = dataclasses.replace(base.rig.cameras[0].scaled(width, height),
                              distortion=(0.0, 0.0, 0.0, 0.0, 0.0), read_noise=0.0,
                              shot_noise=0.0)
    rig = dataclasses.replace(base.rig.with_lights(on=False), cameras=(cam,))
    return dataclasses.replace(base, rig=rig, water=Water(forward_scatter_mrad_per_m=0.0)), cam


def _edge_positions(profile: np.ndarray, lo: float, hi: float, start: int) -> float:
    """Continuous position of a step from level lo to hi in a 1-D profile (box pixels)."""
    cov = np.clip((profile - lo) / (hi - lo), 0, 1)
    return start + cov.size - 0.5 - float(cov.sum())


def test_rendered_outer_corner_within_0p05_px() -> None:
    scene, cam = _pinhole_scene(1920, 1080)
    pose = PhantomPose(depth_m=2.2, distance_m=5.0, rotation_deg=0.0)
    pl = place_phantom(scene.phantom, pose, scene.rig)
    r = render_camera(cam, scene.rig, scene.tank, scene.water, pl, noise=False, blur=False,
                      keep_linear=True)
    img = r.linear[..., 1].astype(np.float64)
    gt = ground_truth(scene, pl, [cam])
    f0 = next(c for c in gt["corners"] if c["id"] == "f0")["cameras"][cam.name]["uv"]
    u0, v0 = f0
    # left edge: step along rows below the corner; top edge: along columns right of it
    cu, cv = int(round(u0)), int(round(v0))
    rows = np.arange(cv + 8, cv + 40)
    lefts = []
    for row in rows:
        prof = img[row, cu - 5: cu + 6]
        lefts.append(_edge_positions(prof, img[row, cu - 7], img[row, cu + 7], cu - 5))
    cols = np.arange(cu + 8, cu + 40)
    tops = []
    for col in cols:
        prof = img[cv - 5: cv + 6, col]
        tops.append(_edge_positions(prof, img[cv - 7, col], img[cv + 7, col], cv - 5))
    a_l = np.polyfit(rows, lefts, 1)  # u = a*v + b
    a_t = np.polyfit(cols, tops, 1)  # v = c*u + d
    # intersect u = a v + b, v = c u + d
    a, b = a_l
    c, d = a_t
    v = (c * b + d) / (1 - a * c)
    u = a * v + b
    assert abs(u - u0) <= 0.05 and abs(v - v0) <= 0.05, (u - u0, v - v0)


def test_distorted_mask_matches_projected_polygon() -> None:
    scene = Scene()
    cam = scene.rig.cameras[0].scaled(640, 360)
    cam = dataclasses.replace(cam, distortion=(0.25, -0.1, 0.001, -0.001, 0.0))
    for pose in (ARTICLE_POSES[0], ARTICLE_POSES[24]):
        pl = place_phantom(scene.phantom, pose, scene.rig)
        r = render_camera(cam, scene.rig, scene.tank, scene.water, pl, noise=False)
        h = scene.phantom.frame_size_m / 2
        s = np.linspace(-h, h, 200)
        edge = np.concatenate([np.stack([s, np.full_like(s, h)], 1),
                               np.stack([np.full_like(s, h), s[::-1]], 1),
                               np.stack([s[::-1], np.full_like(s, -h)], 1),
                               np.stack([np.full_like(s, -h), s], 1)])
        uv, _ = project_camera(pl.to_world(edge), cam, camera_pose(scene.rig, cam))
        poly = np.zeros(r.mask.shape, np.uint8)
        cv2.fillPoly(poly, [np.round(uv * 16).astype(np.int32)], 1, shift=4)
        inter = np.logical_and(poly > 0, r.mask).sum()
        union = np.logical_or(poly > 0, r.mask).sum()
        assert inter / union > 0.97
        # every disagreement lies on the boundary (within 1 px of the polygon edge)
        diff = (poly > 0) ^ r.mask
        edge_band = cv2.dilate(cv2.Canny(poly * 255, 50, 150), np.ones((3, 3), np.uint8)) > 0
        assert np.all(edge_band[diff])


def _untilted_deep_scene(layout: tuple[str, ...]) -> tuple[Scene, PhantomPose]:
    base = Scene()
    sonar = dataclasses.replace(base.rig.sonar, mount=Mount((0, 0, 0), tilt_deg=0.0),
                                range_resolution_bins=0.0)
    rig = dataclasses.replace(base.rig, position_m=(0.0, 0.3, -3.0), sonar=sonar)
    water = Water(volume_backscatter=0.0)
    return (dataclasses.replace(base, rig=rig, water=water,
                                phantom=dataclasses.replace(Phantom(), layout=layout)),
            PhantomPose(depth_m=3.0, distance_m=5.0))


@pytest.mark.parametrize("yaw_deg", [0.0, 30.0, -50.0])
def test_rendered_sonar_edge_within_0p01_beam(yaw_deg: float) -> None:
    """A vertical metal/acrylic edge on the axis of a frontal plate: its echo step (ratio to
    an all-metal plate, so the range geometry cancels) crosses half level at the bearing the
    sonar model gives, on the non-uniform beam table, also off broadside (sonar yawed)."""
    renders = []
    for layout in (("RRAA",) * 4, ("RRRR",) * 4):
        scene, pose = _untilted_deep_scene(layout)
        sonar = dataclasses.replace(scene.rig.sonar,
                                    mount=Mount((0, 0, 0), yaw_deg=yaw_deg, tilt_deg=0.0))
        scene = dataclasses.replace(scene, rig=dataclasses.replace(scene.rig, sonar=sonar))
        pl = place_phantom(scene.phantom, pose, scene.rig)
        renders.append(render_sonar(sonar, scene.rig, scene.tank, scene.water, pl,
                                    speckle=False, noise=False, quantize=False))
    gt = ground_truth(scene, pl)
    node = next(c for c in gt["corners"] if c["id"] == "n02")["sonar_polar"]
    expected = node["beam"]
    assert expected == pytest.approx(float(fractional_beam_index(
        math.radians(yaw_deg), scene.rig.sonar)), abs=1e-6)  # yaw left: target right
    a, b = renders
    errs = []
    for r_m in (5.018, 5.024, 5.03, 5.035):  # rows 0 and 3 (metal | acrylic), not the frame
        i = int(np.argmin(np.abs(a.frame.ranges_m - r_m)))
        j0 = int(round(expected))
        seg = a.energy[i, j0 - 15: j0 + 16] / b.energy[i, j0 - 15: j0 + 16]
        half = 0.5 * (seg[:4].mean() + seg[-4:].mean())
        k = int(np.nonzero((seg[:-1] >= half) & (seg[1:] < half))[0][0])
        frac = (seg[k] - half) / (seg[k] - seg[k + 1])
        errs.append(j0 - 15 + k + frac - expected)
    assert max(abs(e) for e in errs) <= 0.01, errs


def test_sonar_mask_matches_projected_phantom() -> None:
    scene = Scene()
    for pose in (ARTICLE_POSES[0], ARTICLE_POSES[13]):
        pl = place_phantom(scene.phantom, pose, scene.rig)
        s = render_sonar(scene.rig.sonar, scene.rig, scene.tank, scene.water, pl, speckle=False,
                         noise=False)
        h = scene.phantom.frame_size_m / 2
        g = np.linspace(-h, h, 500)
        uu, vv = np.meshgrid(g, g)
        pts = pl.to_world(np.stack([uu.ravel(), vv.ravel()], 1))
        p = project_sonar(pts, scene.rig.sonar, sonar_pose(scene.rig))
        ok = p["visible"]
        ref = np.zeros_like(s.mask)
        ref[np.round(p["bin"][ok]).astype(int), np.round(p["beam"][ok]).astype(int)] = True
        inter = np.logical_and(ref, s.mask).sum()
        union = np.logical_or(ref, s.mask).sum()
        assert inter / union > 0.85, inter / union


def test_tilt_moves_phantom_the_right_way() -> None:
    scene = Scene()
    pose = ARTICLE_POSES[7]
    pl = place_phantom(scene.phantom, pose, scene.rig)
    cam = scene.rig.cameras[0].scaled(480, 270)
    rows = []
    for tilt in (-17.0, -12.0):
        c = dataclasses.replace(cam, mount=cam.mount.with_tilt(tilt))
        r = render_camera(c, scene.rig, scene.tank, scene.water, pl, noise=False)
        rows.append(np.nonzero(r.mask)[0].mean())
    expected = cam.fy * (math.tan(math.radians(5)))
    assert 0.7 * expected < rows[1] - rows[0] < 1.3 * expected  # looking up: phantom lower
    elev, area = [], []
    for tilt in (-17.0, -12.0):
        rig = scene.rig.with_tilt("sonar", tilt)
        gt = ground_truth(dataclasses.replace(scene, rig=rig), pl)
        elev.append(np.mean([c["sonar_polar"]["elevation_rad"] for c in gt["corners"]]))
        s = render_sonar(rig.sonar, rig, scene.tank, scene.water, pl, speckle=False, noise=False)
        area.append(s.mask.sum())
    assert math.degrees(elev[0] - elev[1]) == pytest.approx(5.0, abs=0.3)
    assert area[1] < area[0]  # the phantom leaves the lower edge of the aperture


def test_corner_flags_default_layout() -> None:
    scene = Scene()
    pl = place_phantom(scene.phantom, ARTICLE_POSES[0], scene.rig)
    corners = corner_table(pl)
    grid = [c for c in corners if c["kind"] == "grid"]
    assert len(grid) == 25 and len(corners) == 29
    assert sum(c["optical"] for c in grid) == 24
    assert sum(c["sonar"] for c in grid) == 10
    centre = next(c for c in grid if c["id"] == "n22")
    assert not centre["optical"] and not centre["sonar"]  # inside the clear 2x2 window


def test_project_camera_point_outside_fov_not_visible() -> None:
    # ~67 deg off axis the distortion polynomial folds back: the pixel lands inside the
    # image although the point is far outside the field of view
    scene = Scene()
    cam = scene.rig.cameras[0]
    pose = camera_pose(scene.rig, cam)
    pc = np.array([[2.356 * 3.0, 0.0, 3.0], [0.2, 0.1, 3.0]])
    uv, vis = project_camera(pose.to_world(pc), cam, pose)
    assert 0 <= uv[0, 0] <= cam.width and 0 <= uv[0, 1] <= cam.height  # folded into the image
    assert not vis[0] and vis[1]


def test_ground_truth_pose_outside_camera_view_has_no_visible_corners() -> None:
    scene = Scene()
    pl = place_phantom(scene.phantom, PhantomPose(lateral_m=8.0, distance_m=3.5), scene.rig)
    cam = scene.rig.cameras[0].scaled(160, 90)
    gt = ground_truth(scene, pl, [cam])
    r = render_camera(cam, scene.rig, scene.tank, scene.water, pl, noise=False)
    assert not r.mask.any()
    assert not any(c["cameras"][cam.name]["visible"] for c in gt["corners"])


def test_render_sonar_uses_the_given_sonars_mount() -> None:
    scene = Scene()
    pl = place_phantom(scene.phantom, ARTICLE_POSES[7], scene.rig)
    tilted = dataclasses.replace(scene.rig.sonar, mount=scene.rig.sonar.mount.with_tilt(-5.0))
    rig_t = dataclasses.replace(scene.rig, sonar=tilted)
    kw = dict(speckle=False, noise=False, quantize=False, n_elevation_samples=6)
    a = render_sonar(tilted, scene.rig, scene.tank, scene.water, pl, **kw)  # type: ignore[arg-type]
    b = render_sonar(tilted, rig_t, scene.tank, scene.water, pl, **kw)  # type: ignore[arg-type]
    c = render_sonar(scene.rig.sonar, scene.rig, scene.tank, scene.water, pl, **kw)  # type: ignore[arg-type]
    assert np.array_equal(a.mask, b.mask) and np.array_equal(a.energy, b.energy)
    assert not np.array_equal(a.mask, c.mask)
