"""Named pose plans: the article's 28 (default) and the spread plan, and their coverage."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

from sonoptic.sim.config import SceneConfigError
from sonoptic.sim.dataset import pose_coverage
from sonoptic.sim.geometry import place_phantom, sonar_pose
from sonoptic.sim.scene import (
    ARTICLE_POSES,
    POSE_PLANS,
    SPREAD_POSES,
    PhantomPose,
    Scene,
    load_poses,
)

BASE_DEPTH_M = {4.5: 2.0, 5.0: 2.2, 5.5: 2.2, 6.0: 2.2}


def test_article_stays_the_default_plan() -> None:
    assert load_poses("article") == list(ARTICLE_POSES)
    assert POSE_PLANS["article"] is ARTICLE_POSES


def test_spread_plan_loads_with_the_article_distances_and_rotations() -> None:
    poses = load_poses("spread")
    assert poses == list(SPREAD_POSES) and len(poses) == 28
    assert len({p.name for p in poses}) == 28
    for d, z in BASE_DEPTH_M.items():
        at = [p for p in poses if p.distance_m == d]
        assert sorted(p.rotation_deg for p in at) == [-45, -30, -15, 0, 15, 30, 45]
        assert {round(p.depth_m - z, 3) for p in at} <= {-0.4, 0.0, 0.4}
    lateral = Counter(p.lateral_m for p in poses)
    depth_off = Counter(round(p.depth_m - BASE_DEPTH_M[p.distance_m], 3) for p in poses)
    # spread across the fan and in height, balanced: every offset used by >= 8 poses
    assert set(lateral) == {-1.0, 0.0, 1.0} and min(lateral.values()) >= 8
    assert set(depth_off) == {-0.4, 0.0, 0.4} and min(depth_off.values()) >= 8
    assert abs(sum(p.lateral_m for p in poses)) < 1e-9


def test_spread_plan_is_valid_for_the_default_rig() -> None:
    scene = Scene()
    half_aperture = scene.rig.sonar.vertical_aperture_deg / 2
    half_fan = scene.rig.sonar.fov_deg / 2
    for c in pose_coverage(scene, SPREAD_POSES):
        assert c["cameras"] == {"camera1": 1.0, "camera2": 1.0}, c
        assert c["in_fan"], c
        assert abs(c["bearing_deg"]) < half_fan and abs(c["elevation_deg"]) < half_aperture, c
        assert c["sonar_corners"] >= 0.5, c


def test_spread_plan_keeps_the_sonar_incidence_within_45_deg() -> None:
    scene = Scene()
    origin = sonar_pose(scene.rig).to_world(np.zeros(3))
    for p in SPREAD_POSES:
        pl = place_phantom(scene.phantom, p, scene.rig)
        ray = origin - pl.centre
        ray[2] = 0.0  # the horizontal incidence, which the plate's rotation sets
        cos = float(np.dot(ray, pl.n) / (np.linalg.norm(ray) * np.linalg.norm(pl.n[:2])))
        assert math.degrees(math.acos(min(cos, 1.0))) <= 46.0, p.name


def test_pose_coverage_sees_a_phantom_leaving_the_view() -> None:
    scene = Scene()
    [inside, outside] = pose_coverage(scene, [PhantomPose(distance_m=4.5),
                                              PhantomPose(distance_m=4.5, lateral_m=3.0)])
    assert inside["cameras"]["camera1"] == 1.0 and inside["in_fan"]
    assert outside["cameras"]["camera1"] < 1.0 and outside["cameras"]["camera2"] < 1.0
    assert outside["bearing_deg"] > 30.0


def test_pose_coverage_rejects_a_pose_outside_the_tank() -> None:
    with pytest.raises(SceneConfigError, match=r"poses\[0\]"):
        pose_coverage(Scene(), [PhantomPose(distance_m=50.0)])


def test_simulate_cli_names_every_plan() -> None:
    from sonoptic.cli import build_parser

    args = build_parser().parse_args(["simulate", "--out", "x", "--poses", "spread"])
    assert load_poses(args.poses) == list(SPREAD_POSES)
    sub = next(a for a in build_parser()._actions if a.dest == "command" or a.choices)
    helptext = sub.choices["simulate"].format_help()  # type: ignore[index]
    for name in POSE_PLANS:
        assert f"'{name}'" in helptext
