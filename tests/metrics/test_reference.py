"""Tests of the full-reference scores (PSNR, SSIM, CIEDE2000) and ``metrics --reference``."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np
import pytest
from skimage.color import deltaE_ciede2000, rgb2lab
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

from sonoptic.cli import main
from sonoptic.io.optical import read_image, write_image
from sonoptic.metrics import FULL_REFERENCE_IMPLEMENTATIONS, full_reference


def _pair(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    ref = rng.integers(0, 256, (40, 50, 3), dtype=np.uint8)
    img = np.clip(ref.astype(int) + rng.integers(-20, 21, ref.shape), 0, 255).astype(np.uint8)
    return img, ref


def test_scores_are_scikit_images() -> None:
    img, ref = _pair()
    r = full_reference(img, ref)
    assert r.psnr == pytest.approx(peak_signal_noise_ratio(ref, img, data_range=255))
    assert r.ssim == pytest.approx(structural_similarity(ref, img, channel_axis=2,
                                                         data_range=255))
    assert r.ciede2000 == pytest.approx(float(np.mean(deltaE_ciede2000(rgb2lab(ref),
                                                                       rgb2lab(img)))))
    assert r.implementations == FULL_REFERENCE_IMPLEMENTATIONS
    assert set(r.as_dict()) == {"psnr", "ssim", "ciede2000"}


def test_identical_and_float_images() -> None:
    img, ref = _pair(1)
    same = full_reference(ref, ref)
    assert same.psnr == float("inf") and same.ssim == pytest.approx(1.0) and same.ciede2000 == 0
    f = full_reference(img.astype(np.float32) / 255, ref)
    assert f.psnr == pytest.approx(full_reference(img, ref).psnr)


@pytest.mark.parametrize(("img", "ref", "match"), [
    (np.zeros((10, 10, 3), np.uint8), np.zeros((10, 11, 3), np.uint8), "differs from"),
    (np.zeros((10, 10), np.uint8), np.zeros((10, 10), np.uint8), r"shape \(H, W, 3\)"),
    (np.zeros((5, 10, 3), np.uint8), np.zeros((5, 10, 3), np.uint8), "H, W >= 7"),
    (np.full((10, 10, 3), 2.0, np.float32), np.zeros((10, 10, 3), np.uint8), r"in \[0, 1\]"),
    (np.zeros((10, 10, 3), np.int16), np.zeros((10, 10, 3), np.uint8), "dtype int16"),
])
def test_bad_input(img: np.ndarray, ref: np.ndarray, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        full_reference(img, ref)


def test_cli_reference_json_csv_and_missing(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                            ) -> None:
    img, ref = _pair(2)
    (tmp_path / "in").mkdir()
    (tmp_path / "ref").mkdir()
    write_image(tmp_path / "in" / "a.png", img)
    write_image(tmp_path / "in" / "b.png", img)  # no reference
    write_image(tmp_path / "ref" / "a.png", ref)
    assert main(["metrics", str(tmp_path / "in"), "--reference", str(tmp_path / "ref"),
                 "--json"]) == 0
    rows = {Path(r["file"]).name: r for r in json.loads(capsys.readouterr().out)}
    expected = full_reference(read_image(tmp_path / "in" / "a.png"), ref)
    assert rows["a.png"]["psnr"] == pytest.approx(expected.psnr)
    assert rows["a.png"]["ciede2000"] == pytest.approx(expected.ciede2000)
    assert rows["a.png"]["ssim_implementation"].startswith("skimage.metrics.structural_similarity")
    assert rows["b.png"]["psnr"] is None and rows["b.png"]["reference"] is None
    assert main(["metrics", str(tmp_path / "in"), "--reference", str(tmp_path / "ref"),
                 "--csv"]) == 0
    table = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert float(table[0]["ssim"]) == pytest.approx(expected.ssim) and table[1]["ssim"] == ""
    assert main(["metrics", str(tmp_path / "in"), "--reference", str(tmp_path / "ref")]) == 0
    assert "scikit-image" in capsys.readouterr().out


def test_cli_reference_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    img, ref = _pair(3)
    write_image(tmp_path / "a.png", img)
    (tmp_path / "ref").mkdir()
    write_image(tmp_path / "ref" / "a.png", ref[:20])
    assert main(["metrics", str(tmp_path / "a.png"), "--reference", str(tmp_path / "ref")]) == 1
    assert "differs from the reference" in capsys.readouterr().err
    assert main(["metrics", str(tmp_path / "a.png"), "--reference",
                 str(tmp_path / "nope")]) != 0
