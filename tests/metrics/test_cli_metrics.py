"""``sonoptic metrics`` through sonoptic.cli.main."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

import sonoptic.cli as cli
from sonoptic.metrics import uciqe, uiqm
from tests.metrics._data import reference

KEYS = {"file", "uiqm", "uicm", "uism", "uiconm", "uciqe", "uiqm_convention", "uciqe_convention"}


@pytest.fixture(autouse=True)
def _only_metrics(monkeypatch: pytest.MonkeyPatch) -> None:
    # other subcommands are written concurrently; register this one alone
    monkeypatch.setattr(cli, "COMMANDS", ("metrics",))


@pytest.fixture()
def images(tmp_path: Path) -> Path:
    rng = np.random.default_rng(0)
    folder = tmp_path / "shots"
    folder.mkdir()
    for name in ("img2.png", "img10.png"):
        rgb = rng.integers(0, 256, (40, 50, 3), dtype=np.uint8)
        cv2.imwrite(str(folder / name), rgb[..., ::-1])
    (folder / "notes.txt").write_text("not an image")
    return folder


def test_json_over_a_folder(images: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["metrics", str(images), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [Path(r["file"]).name for r in rows] == ["img2.png", "img10.png"]
    for r in rows:
        assert KEYS <= set(r)
        assert r["uiqm_convention"] == "sonoptic" and r["uciqe_convention"] == "sonoptic"
    rgb = cv2.imread(str(images / "img2.png"))[..., ::-1]
    assert rows[0]["uiqm"] == uiqm(rgb).uiqm
    assert rows[0]["uciqe"] == uciqe(rgb).uciqe


def test_csv_with_conventions(images: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = images / "img10.png"
    code = cli.main(["metrics", str(f), "--csv", "--uiqm-convention", "funie",
                     "--uciqe-convention", "jou"])
    assert code == 0
    rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert len(rows) == 1
    assert KEYS <= set(rows[0])
    rgb = cv2.imread(str(f))[..., ::-1]
    assert float(rows[0]["uiqm"]) == uiqm(rgb, convention="funie").uiqm  # repr round-trips
    assert float(rows[0]["uciqe"]) == uciqe(rgb, convention="jou").uciqe
    assert rows[0]["uiqm_convention"] == "funie" and rows[0]["uciqe_convention"] == "jou"


def test_table_output(images: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["metrics", str(images / "img2.png")]) == 0
    out = capsys.readouterr().out
    assert "UIQM" in out and "img2.png" in out and "sonoptic" in out


def test_json_and_csv_are_exclusive(images: Path) -> None:
    with pytest.raises(SystemExit):
        cli.main(["metrics", str(images), "--json", "--csv"])


def test_bad_convention_rejected(images: Path) -> None:
    with pytest.raises(SystemExit):
        cli.main(["metrics", str(images), "--uiqm-convention", "nope"])


def test_missing_file_is_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                        ) -> None:
    assert cli.main(["metrics", str(tmp_path / "missing.jpg")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("sonoptic: error:") and "missing.jpg" in err
    assert "Traceback" not in err


def test_empty_folder_is_an_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["metrics", str(tmp_path)]) == 1
    assert "no image files" in capsys.readouterr().err


def test_blow_up_warning_goes_to_stderr(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                        ) -> None:
    img = np.full((30, 30, 3), 90, np.uint8)
    path = tmp_path / "flat.png"
    cv2.imwrite(str(path), img)
    assert cli.main(["metrics", str(path), "--uciqe-convention", "matlab", "--json"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)[0]["con_l"] == 1.0
    assert "sonoptic: warning:" in captured.err and "stretchlim" in captured.err


def test_real_images_reproduce_reference(shared_data: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    f = shared_data / "optical" / "images" / "euvp_4.jpg"
    assert cli.main(["metrics", str(f), "--json", "--uiqm-convention", "xueleichen",
                     "--uciqe-convention", "xueleichen"]) == 0
    row = json.loads(capsys.readouterr().out)[0]
    ref = reference(shared_data)["euvp_4.jpg"]
    assert row["uiqm"] == pytest.approx(ref["uiqm_xuelei"], rel=1e-5)
    assert row["uciqe"] == pytest.approx(ref["uciqe_xuelei"], rel=1e-5)


def test_one_bad_file_is_named_and_the_rest_are_scored(tmp_path, capsys):
    import json as _json

    import cv2
    import numpy as np

    from sonoptic.cli import main

    rng = np.random.default_rng(0)
    for name in ("a.png", "c.png"):
        cv2.imwrite(str(tmp_path / name), rng.integers(0, 255, (40, 40, 3), dtype=np.uint8))
    (tmp_path / "b.jpg").write_bytes(b"not a jpeg")
    rc = main(["metrics", str(tmp_path), "--json"])
    out = capsys.readouterr()
    assert rc == 1
    assert [r["file"].rsplit("/", 1)[-1] for r in _json.loads(out.out)] == ["a.png", "c.png"]
    assert "b.jpg" in out.err and out.err.startswith("sonoptic: error:")
