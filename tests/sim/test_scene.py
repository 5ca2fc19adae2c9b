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


NAN, INF = float("nan"), float("inf")


@pytest.mark.parametrize(("loader", "data", "key"), [
    (load_rig, {"sonar": {"range_min_m": 0.0}}, "rig.sonar.range_min_m"),
    (load_rig, {"sonar": {"tvg_exponent": -50.0}}, "rig.sonar.tvg_exponent"),
    (load_rig, {"sonar": {"tvg_exponent": NAN}}, "rig.sonar.tvg_exponent"),
    (load_rig, {"sonar": {"gain_db": INF}}, "rig.sonar.gain_db"),
    (load_rig, {"sonar": {"mount": {"position_m": [0.0, NAN, 0.0]}}},
     "rig.sonar.mount.position_m"),
    (load_rig, {"cameras": [{"cx": NAN}]}, "rig.cameras[0].cx"),
    (load_rig, {"cameras": [{"cy": INF}]}, "rig.cameras[0].cy"),
    (load_rig, {"cameras": [{"distortion": [0.1, 0.0, 0.0, 0.0, NAN]}]},
     "rig.cameras[0].distortion"),
    (load_rig, {"position_m": [0.0, INF, -0.5]}, "rig.position_m"),
    (load_rig, {"yaw_deg": NAN}, "rig.yaw_deg"),
    (load_rig, {"lights": [{"name": "a"}, {"name": "a"}]}, "rig.lights"),
    (load_phantom, {"layout": [""]}, "phantom.layout"),
    (load_phantom, {"layout": ["R"], "materials": [{"code": "R"}, {"code": "R"}]},
     "phantom.materials"),
])
def test_non_finite_and_invalid_values_name_the_key(loader: object, data: object,
                                                    key: str) -> None:
    assert _err(loader, data).key == key


def test_nan_lateral_pose_rejected() -> None:
    with pytest.raises(SceneConfigError, match="lateral_m"):
        PhantomPose(lateral_m=NAN)
    assert _err(lambda d: load_poses([d]), {"lateral_m": NAN}).key == "poses[0].lateral_m"


@pytest.mark.parametrize("pos", [(0.0, -2.0, -0.5), (0.0, 0.3, 1.0), (11.0, 0.3, -0.5),
                                 (0.0, 0.3, -10.0)])
def test_rig_outside_the_tank_rejected(pos: tuple[float, float, float]) -> None:
    with pytest.raises(SceneConfigError) as exc:
        Scene(rig=load_rig({"position_m": list(pos)}))
    assert exc.value.key == "rig.position_m"


def test_out_of_tank_key_follows_the_rig_heading() -> None:
    rig = load_rig({"position_m": [-9.5, 5.0, -0.5], "yaw_deg": -90.0})  # looking along +x
    scene = Scene(rig=rig)
    validate_poses(scene, [PhantomPose(distance_m=5.0)])
    with pytest.raises(SceneConfigError) as exc:
        validate_poses(scene, [PhantomPose(distance_m=19.8)])  # through the side wall
    assert exc.value.key == "poses[0].distance_m"
    with pytest.raises(SceneConfigError) as exc:
        validate_poses(scene, [PhantomPose(distance_m=5.0, lateral_m=-30.0)])
    assert exc.value.key == "poses[0].lateral_m"


def test_negative_seed_is_a_clear_error() -> None:
    from sonoptic.sim.dataset import simulate_pose

    with pytest.raises(ValueError, match="seed"):
        simulate_pose(Scene(), ARTICLE_POSES[0], seed=-1, camera_size=(32, 18))
