"""``sonoptic simulate`` CLI, the dataset writer and the live generator."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml

from sonoptic.sim.live import LiveSimulator
from sonoptic.sim.scene import (
    Phantom,
    Rig,
    Tank,
    Water,
    load_phantom,
    load_rig,
    load_tank,
    load_water,
)


def _main(argv: list[str]) -> int:
    """Run the subcommand through ``sonoptic.cli.main`` (errors -> one line, exit 1)."""
    from sonoptic.cli import main

    return main(argv)


def test_print_defaults_round_trip(capsys: pytest.CaptureFixture[str]) -> None:
    assert _main(["simulate", "--print-defaults"]) == 0
    docs = list(yaml.safe_load_all(capsys.readouterr().out))
    assert len(docs) == 4
    assert load_tank(docs[0]) == Tank()
    assert load_water(docs[1]) == Water()
    assert load_rig(docs[2]) == Rig()
    assert load_phantom(docs[3]) == Phantom()


def test_simulate_writes_dataset(tmp_path: Path) -> None:
    poses = tmp_path / "poses.yaml"
    poses.write_text(yaml.safe_dump([{"depth_m": 2.0, "distance_m": 4.5},
                                     {"depth_m": 2.2, "distance_m": 6.0, "rotation_deg": 30}]))
    out = tmp_path / "out"
    rc = _main(["simulate", "--out", str(out), "--poses", str(poses), "--size", "320x180",
                "--seed", "3", "--sheet", "--water", "clear"])
    assert rc == 0
    man = json.loads((out / "manifest.json").read_text())
    assert man["schema"] == "sonoptic.sim/1" and len(man["frames"]) == 2 and man["seed"] == 3
    for fr in man["frames"]:
        for rel in fr["files"].values():
            assert (out / rel).is_file(), rel
    assert (out / "sheet.png").is_file()
    assert man["sonar_file"] == "sonar.npz"
    from sonoptic.io.native import open_npz

    with open_npz(out / man["sonar_file"]) as src:
        assert len(src) == 2 and src[0].intensity.dtype == np.uint8
    corner = man["frames"][0]["truth"]["corners"][0]
    assert "sonar_polar" in corner and "sonar_polar" in simulate_schema()


def test_simulate_bad_yaml_is_one_line_error(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    rig = tmp_path / "rig.yaml"
    rig.write_text("sonar:\n  n_beam: 512\n")
    rc = _main(["simulate", "--out", str(tmp_path / "o"), "--rig", str(rig)])
    err = capsys.readouterr()
    lines = err.err.strip().splitlines()
    assert rc == 1 and len(lines) == 1 and lines[0].startswith("sonoptic: error: ")
    assert str(rig) in lines[0] and "'n_beam'" in lines[0] and "'n_beams'" in lines[0]


def _one_line_error(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    rc = _main(argv)
    lines = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(lines) == 1 and lines[0].startswith("sonoptic: error: "), lines
    return lines[0]


def test_simulate_negative_seed_is_clear(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    line = _one_line_error(["simulate", "--out", str(tmp_path / "o"), "--seed", "-1"], capsys)
    assert "--seed" in line and "-1" in line


def test_simulate_rig_outside_tank_names_key_and_file(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    rig = tmp_path / "rig.yaml"
    rig.write_text("position_m: [0.0, -2.0, 1.0]\n")
    line = _one_line_error(["simulate", "--out", str(tmp_path / "o"), "--rig", str(rig)], capsys)
    assert "rig.position_m" in line and str(rig) in line


def test_simulate_pose_outside_tank_names_file(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    poses = tmp_path / "poses.yaml"
    poses.write_text(yaml.safe_dump([{"distance_m": 5.0}, {"distance_m": 5.0, "lateral_m": 9.8}]))
    line = _one_line_error(["simulate", "--out", str(tmp_path / "o"), "--poses", str(poses)],
                           capsys)
    assert str(poses) in line and "poses[1].lateral_m" in line


def test_simulate_warns_about_a_pose_outside_the_sonar(tmp_path: Path) -> None:
    from sonoptic.sim.dataset import write_dataset
    from sonoptic.sim.scene import PhantomPose, Scene

    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        write_dataset(tmp_path / "o", Scene(), [PhantomPose(distance_m=5.0),
                                                PhantomPose(distance_m=12.0)],
                      camera_size=(64, 36), npz=False)
    msgs = [str(w.message) for w in rec if "outside the view" in str(w.message)]
    assert len(msgs) == 1 and msgs[0].startswith("poses[1]") and "sonar" in msgs[0]


def simulate_schema() -> str:
    from sonoptic.sim.dataset import MANIFEST_SCHEMA

    return MANIFEST_SCHEMA["frames[].truth.corners[]"]


def test_live_frame_at_is_reproducible() -> None:
    with LiveSimulator(camera_size=(128, 72), fps=10.0, seed=2) as sim:
        a = sim.frame_at(0.5)
        sim.next_frame()
        b = sim.frame_at(0.5)
        c = sim.frame_at(0.6)
    assert a.index == b.index == 5 and c.index == 6
    assert np.array_equal(a.sonar.intensity, b.sonar.intensity)
    assert np.array_equal(a.images["camera1"], b.images["camera1"])
    assert not np.array_equal(a.sonar.intensity, c.sonar.intensity)


def test_live_generator_moves_and_obeys_controls() -> None:
    with LiveSimulator(camera_size=(256, 144), fps=10.0, seed=1) as sim:
        a = sim.next_frame()
        b = sim.next_frame()
        assert b.timestamp_ns - a.timestamp_ns == 100_000_000
        assert a.pose != b.pose
        # the phantom itself moved (the pose name alone always differs: it holds the time)
        assert (a.pose.distance_m, a.pose.rotation_deg) != (b.pose.distance_m,
                                                            b.pose.rotation_deg)
        assert a.images["camera1"].shape == (144, 256, 3)
        assert a.sonar.intensity.dtype == np.uint8 and a.sonar_mask.any()
        sim.set_lights(on=False)
        c = sim.frame_at(0.0)
        assert all(not li.on for li in c.rig.lights)
        sel = a.camera_masks["camera1"]
        assert c.images["camera1"][sel].mean() < a.images["camera1"][sel].mean()
        sim.set_tilt("camera1", -10.0)
        d = sim.frame_at(0.0)
        rows_a = np.nonzero(c.camera_masks["camera1"])[0].mean()
        rows_d = np.nonzero(d.camera_masks["camera1"])[0].mean()
        assert rows_d > rows_a  # tilted up: the phantom moves down in the image
