"""Scene model: defaults, YAML round trip, strict errors naming the key."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml

from sonoptic.sim.config import SceneConfigError, to_mapping
from sonoptic.sim.dataset import validate_poses
from sonoptic.sim.scene import (
    ARTICLE_POSES,
    Phantom,
    PhantomPose,
    Rig,
    Scene,
    Tank,
    Water,
    load_phantom,
    load_poses,
    load_rig,
    load_tank,
    load_water,
)


def test_article_poses_table3() -> None:
    assert len(ARTICLE_POSES) == 28
    combos = {(p.depth_m, p.distance_m) for p in ARTICLE_POSES}
    assert combos == {(2.0, 4.5), (2.2, 5.0), (2.2, 5.5), (2.2, 6.0)}
    for d in (4.5, 5.0, 5.5, 6.0):
        rots = sorted(p.rotation_deg for p in ARTICLE_POSES if p.distance_m == d)
        assert rots == [-45, -30, -15, 0, 15, 30, 45]
    assert len({p.name for p in ARTICLE_POSES}) == 28


def test_defaults_match_the_article() -> None:
    s = Scene()
    assert (s.tank.width_m, s.tank.length_m, s.tank.depth_m) == (20.0, 35.0, 9.6)
    assert s.rig.position_m[2] == -0.5
    assert len(s.rig.cameras) == 2 and {c.width for c in s.rig.cameras} == {1920}
    assert s.rig.sonar.n_beams == 768 and s.rig.sonar.fov_deg == 130
    assert s.rig.sonar.vertical_aperture_deg == 20
    assert s.phantom.frame_size_m == 1.5 and s.phantom.plate_size_m == 0.3525
    assert len(s.rig.lights) == 2


@pytest.mark.parametrize("obj,loader", [(Tank(), load_tank), (Water(), load_water),
                                        (Rig(), load_rig), (Phantom(), load_phantom)])
def test_yaml_round_trip(obj: object, loader: object, tmp_path: Path) -> None:
    f = tmp_path / "x.yaml"
    f.write_text(yaml.safe_dump(to_mapping(obj)))
    assert loader(f) == obj  # type: ignore[operator]


def _err(loader: object, data: object) -> SceneConfigError:
    with pytest.raises(SceneConfigError) as info:
        loader(data)  # type: ignore[operator]
    return info.value


def test_unknown_key_named_with_suggestion() -> None:
    e = _err(load_water, {"attenuaton_per_m_rgb": [0.1, 0.1, 0.1]})
    assert "attenuaton_per_m_rgb" in str(e) and "attenuation_per_m_rgb" in str(e)


def test_wrong_unit_key() -> None:
    e = _err(load_rig, {"sonar": {"mount": {"tilt_rad": -0.3}}})
    assert "rig.sonar.mount" in str(e) and "tilt_rad" in str(e) and "wrong unit" in str(e)
    assert "tilt_deg" in str(e)


def test_unit_string_value_rejected() -> None:
    e = _err(load_phantom, {"plate_size_m": "35.25 cm"})
    assert e.key == "phantom.plate_size_m" and "metres" in str(e)


def test_negative_size_names_key() -> None:
    e = _err(load_tank, {"depth_m": -9.6})
    assert e.key == "tank.depth_m" and "-9.6" in str(e)


def test_nested_list_error_path() -> None:
    e = _err(load_rig, {"cameras": [{"name": "a"}, {"name": "b", "width": -5}]})
    assert e.key == "rig.cameras[1].width"


def test_servo_tilt_limits() -> None:
    e = _err(load_rig, {"cameras": [{"mount": {"tilt_deg": 60}}]})
    assert e.key == "rig.cameras[0].mount.tilt_deg" and "45" in str(e)


def test_file_errors_carry_file_name(tmp_path: Path) -> None:
    f = tmp_path / "water.yaml"
    f.write_text("sound_speed_mps: 340\n")
    e = _err(load_water, f)
    assert str(f) in str(e) and "sound_speed_mps" in str(e)
    f.write_text("a: [1, 2\n")
    assert "invalid YAML" in str(_err(load_water, f))


def test_water_presets() -> None:
    clear, turbid = load_water("clear"), load_water("turbid")
    assert all(a < b for a, b in zip(clear.attenuation_per_m_rgb, turbid.attenuation_per_m_rgb,
                                     strict=True))


def test_poses_file_and_outside_tank(tmp_path: Path) -> None:
    f = tmp_path / "poses.yaml"
    f.write_text(yaml.safe_dump({"poses": [{"depth_m": 2, "distance_m": 5},
                                           {"depth_m": 2, "distance_m": 40}]}))
    poses = load_poses(f)
    assert poses[1].distance_m == 40
    with pytest.raises(SceneConfigError) as info:
        validate_poses(Scene(), poses)
    assert info.value.key == "poses[1].distance_m" and "outside the tank" in str(info.value)
    with pytest.raises(SceneConfigError) as info:
        validate_poses(Scene(), [PhantomPose(depth_m=0.3, distance_m=5)])
    assert info.value.key == "poses[0].depth_m"
    f.write_text(yaml.safe_dump([{"depth_m": 2, "distance_m": 5, "rotaton_deg": 3}]))
    with pytest.raises(SceneConfigError, match=r"poses\[0\].*rotaton_deg"):
        load_poses(f)


def test_pose_validation() -> None:
    with pytest.raises(SceneConfigError, match="depth_m"):
        PhantomPose(depth_m=-1.0)
    assert math.isclose(PhantomPose(rotation_deg=15).rotation_deg, 15)
