"""``sonoptic simulate`` CLI, the dataset writer and the live generator."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from sonoptic.commands import simulate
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
    """Run the subcommand like ``sonoptic.cli.main`` does (errors -> exit 1)."""
    try:
        from sonoptic.cli import main

        return main(argv)
    except ModuleNotFoundError:  # other subcommands not written yet
        parser = argparse.ArgumentParser(prog="sonoptic")
        sub = parser.add_subparsers()
        simulate.register(sub)
        args = parser.parse_args(argv)
        try:
            return int(args.func(args))
        except (ValueError, OSError) as exc:
            print(f"sonoptic: error: {exc}")
            return 1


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
    if "sonar_file" in man:
        from sonoptic.io.native import open_npz

        with open_npz(out / man["sonar_file"]) as src:
            assert len(src) == 2 and src[0].intensity.dtype == np.uint8


def test_simulate_bad_yaml_is_one_line_error(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    rig = tmp_path / "rig.yaml"
    rig.write_text("sonar:\n  n_beam: 512\n")
    rc = _main(["simulate", "--out", str(tmp_path / "o"), "--rig", str(rig)])
    err = capsys.readouterr()
    assert rc == 1 and "n_beam" in err.err + err.out and "n_beams" in err.err + err.out


def test_live_generator_moves_and_obeys_controls() -> None:
    with LiveSimulator(camera_size=(256, 144), fps=10.0, seed=1) as sim:
        a = sim.next_frame()
        b = sim.next_frame()
        assert b.timestamp_ns - a.timestamp_ns == 100_000_000
        assert a.pose != b.pose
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
