"""Elevation arcs, plane crossings and camera projection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sonoptic.fusion import (
    FusionError,
    ScenePlane,
    arc_points,
    plane_elevation,
    point_polar,
    project_to_camera,
)


@pytest.mark.parametrize("model", ["atan2", "asin"])
def test_plane_crossing_recovers_points_on_the_plane(model):
    rng = np.random.default_rng(1)
    plane = ScenePlane.from_point_normal([0.3, 5.0, -0.2], [0.2, -0.95, -0.25])
    # points on the plane inside +-10 deg of elevation
    u = np.cross(plane.normal, [0, 0, 1.0])
    u /= np.linalg.norm(u)
    v = np.cross(plane.normal, u)
    pts = np.array([0.3, 5.0, -0.2]) + rng.uniform(-0.6, 0.6, (500, 1)) * u + rng.uniform(
        -0.6, 0.6, (500, 1)) * v
    b, r, e = point_polar(pts, bearing_model=model)
    keep = np.abs(e) < math.radians(10)
    e_hat, ok = plane_elevation(b[keep], r[keep], plane, half_aperture_rad=math.radians(10),
                                bearing_model=model)
    assert ok.all()
    back = arc_points(b[keep], r[keep], e_hat, bearing_model=model)
    assert np.allclose(back, pts[keep], atol=1e-9)


def test_no_crossing_in_front_of_the_plane():
    plane = ScenePlane(np.array([0.0, 1.0, 0.0]), 5.0)  # y = 5
    _, ok = plane_elevation(np.array([0.0, 0.0]), np.array([4.0, 5.05]), plane,
                            half_aperture_rad=math.radians(10))
    assert ok.tolist() == [False, True]


def test_projection_matches_the_calibration_model(sim_pose):
    _, _, calib, _ = sim_pose
    cam = calib.camera("camera1")
    pts = np.array([[0.3, 5.0, -0.4], [-0.6, 4.5, 0.2], [0.0, 6.0, 0.0], [0.0, -3.0, 0.0]])
    uv, seen, depth = project_to_camera(pts, cam)
    ref, front = cam.sonar_to_pixels(pts)
    assert seen[:3].all() and not seen[3]
    assert np.allclose(uv[:3], ref[:3], atol=1e-6)
    assert (depth[:3] > 0).all()


def test_far_off_axis_points_are_not_folded_into_the_image(sim_pose):
    _, _, calib, _ = sim_pose
    cam = calib.camera("camera1")
    _, seen, _ = project_to_camera(np.array([[8.0, 1.0, 0.0], [-8.0, 1.0, 3.0]]), cam)
    assert not seen.any()


def test_bad_plane_is_named():
    with pytest.raises(FusionError, match="normal"):
        ScenePlane(np.zeros(3), 1.0)
    with pytest.raises(FusionError, match="bearing_model"):
        arc_points(0.0, 1.0, 0.0, bearing_model="sin")
