"""Tests of ``sonoptic enhance`` (images, folders, videos, sonar, --params)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sonoptic.cli import main
from sonoptic.io.optical import VideoReader, VideoWriter, read_image, write_image
from sonoptic.optical import enhance
from sonoptic.sonar.enhance import enhance_sonar


def _img(seed: int, h: int = 40, w: int = 56) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 120, (h, w, 3), dtype=np.uint8)
    img[..., 1] += 100
    return img


def test_images_and_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "in"
    folder.mkdir()
    for i in range(5):
        write_image(folder / f"p{i}.png", _img(i))
    single = tmp_path / "single.png"
    write_image(single, _img(9))
    out = tmp_path / "out"
    assert main(["enhance", str(folder), str(single), "-o", str(out)]) == 0
    captured = capsys.readouterr()
    assert "enhanced 6 image(s)" in captured.out
    assert "enhance" in captured.err  # tqdm bar for more than 3 items
    for i in range(5):
        np.testing.assert_array_equal(read_image(out / f"p{i}.png"), enhance(_img(i)))
    np.testing.assert_array_equal(read_image(out / "single.png"), enhance(_img(9)))


def test_params_file_yaml_and_json(tmp_path: Path) -> None:
    src = tmp_path / "a.png"
    write_image(src, _img(1))
    yml = tmp_path / "p.yaml"
    yml.write_text("optical:\n  fusion: naive\n  alpha: 2.2\nsonar:\n  gamma: 0.5\n")
    assert main(["enhance", str(src), "-o", str(tmp_path / "o1"), "-q", "--params",
                 str(yml)]) == 0
    np.testing.assert_array_equal(read_image(tmp_path / "o1" / "a.png"),
                                  enhance(_img(1), fusion="naive", alpha=2.2))
    js = tmp_path / "p.json"
    js.write_text(json.dumps({"clahe_clip_limit": 1.5}))
    assert main(["enhance", str(src), "-o", str(tmp_path / "o2"), "-q", "--params",
                 str(js)]) == 0
    np.testing.assert_array_equal(read_image(tmp_path / "o2" / "a.png"),
                                  enhance(_img(1), clahe_clip_limit=1.5))


@pytest.mark.parametrize(
    ("content", "match"),
    [
        ("optical:\n  alpha: 9\n", r"p.yaml: alpha must be in \[0.0, 5.0\], got 9"),
        ("optical:\n  alfa: 2\n", r"unknown optical enhancement parameter\(s\) \['alfa'\]"),
        ("sonar:\n  gamma: -1\n", "gamma must be a number"),
        ("[1, 2]\n", "expected a mapping of parameters, got list"),
        ("a: [\n", "not valid YAML/JSON"),
    ],
)
def test_bad_params_file(tmp_path: Path, capsys: pytest.CaptureFixture[str], content: str,
                         match: str) -> None:
    src = tmp_path / "a.png"
    write_image(src, _img(1))
    bad = tmp_path / "p.yaml"
    bad.write_text(content)
    assert main(["enhance", str(src), "-o", str(tmp_path / "o"), "--params", str(bad)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("sonoptic: error: ") and "Traceback" not in err
    import re

    assert re.search(match, err), err


def test_missing_input_and_collisions(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["enhance", str(tmp_path / "nope.png"), "-o", str(tmp_path / "o")]) == 1
    assert "no such file or directory" in capsys.readouterr().err
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    write_image(tmp_path / "a" / "x.png", _img(1))
    write_image(tmp_path / "b" / "x.png", _img(2))
    assert main(["enhance", str(tmp_path / "a"), str(tmp_path / "b"), "-o",
                 str(tmp_path / "o")]) == 1
    assert "would both be written to" in capsys.readouterr().err
    assert main(["enhance", str(tmp_path / "a"), "-o", str(tmp_path / "a")]) == 1
    assert "overwrite the input" in capsys.readouterr().err


def test_video(tmp_path: Path) -> None:
    src = tmp_path / "clip.avi"
    frames = [_img(i, 48, 64) for i in range(5)]
    with VideoWriter(src, fps=10.0, fourcc="FFV1") as w:
        for f in frames:
            w.write(f)
    with VideoReader(src) as video:
        decoded = list(video)
    assert main(["enhance", str(src), "-o", str(tmp_path / "out"), "-q"]) == 0
    with VideoReader(tmp_path / "out" / "clip.avi") as video:
        got = list(video)
        assert video.fps == pytest.approx(10.0)
    assert len(got) == len(decoded)
    for g, d in zip(got, decoded, strict=True):  # FFV1 in, FFV1 out: lossless
        np.testing.assert_array_equal(g, enhance(d))


def test_sonar_recording(shared_data: Path, tmp_path: Path) -> None:
    from sonoptic.io import open_sonar

    src = shared_data / "sonar" / "aris" / "sample.aris"
    assert main(["enhance", str(src), "-o", str(tmp_path), "-q"]) == 0
    with open_sonar(src) as a, open_sonar(tmp_path / "sample.npz") as b:
        assert len(a) == len(b)
        for fa, fb in zip(a, b, strict=True):
            assert fb.same_geometry(fa)
            assert fb.timestamp_ns == fa.timestamp_ns
            np.testing.assert_array_equal(fb.intensity, enhance_sonar(fa.intensity))


def test_enhance_cli_takes_a_bag_folder_and_mjpeg_video(tmp_path):
    import cv2

    from sonoptic.cli import main
    from sonoptic.io.native import open_npz
    from sonoptic.io.rosbag import write_sonar_bag
    from sonoptic.sonar.frame import SonarFrame

    rng = np.random.default_rng(1)
    frames = [SonarFrame(rng.integers(0, 255, (40, 16), dtype=np.uint8),
                         np.radians(np.linspace(-20, 20, 16)),
                         np.linspace(1.0, 5.0, 40).astype(np.float32).astype(np.float64),
                         timestamp_ns=10 + i) for i in range(2)]
    bag = tmp_path / "dive"
    write_sonar_bag(bag, frames)
    clip = tmp_path / "clip.mjpeg"
    w = cv2.VideoWriter(str(clip), cv2.VideoWriter_fourcc(*"MJPG"), 5, (64, 48))
    for _ in range(3):
        w.write(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
    w.release()
    out = tmp_path / "out"
    assert main(["enhance", str(bag), str(clip), "-o", str(out), "-q"]) == 0
    with open_npz(out / "dive.npz") as src:
        assert len(src) == 2 and src[0].same_geometry(frames[0])
    assert (out / "clip.mjpeg").stat().st_size > 0


def test_enhance_cli_names_a_bad_file_and_does_the_rest(tmp_path, capsys):
    import cv2

    from sonoptic.cli import main

    src = tmp_path / "in"
    src.mkdir()
    rng = np.random.default_rng(0)
    for name in ("a.png", "c.png"):
        cv2.imwrite(str(src / name), rng.integers(0, 255, (40, 40, 3), dtype=np.uint8))
    (src / "b.jpg").write_bytes(b"not a jpeg")
    out = tmp_path / "out"
    assert main(["enhance", str(src), "-o", str(out), "-q"]) == 1
    assert sorted(p.name for p in out.iterdir()) == ["a.png", "c.png"]
    err = capsys.readouterr().err
    assert "b.jpg" in err and "sonoptic: error:" in err


def test_enhance_cli_recursive_keeps_the_folder_layout(tmp_path):
    import cv2

    from sonoptic.cli import main

    rng = np.random.default_rng(0)
    for sub in ("a", "b"):
        (tmp_path / "in" / sub).mkdir(parents=True)
        cv2.imwrite(str(tmp_path / "in" / sub / "001.png"),
                    rng.integers(0, 255, (24, 24, 3), dtype=np.uint8))
    out = tmp_path / "in" / "enhanced"  # inside the input: must not be re-read
    for _ in range(2):
        assert main(["enhance", str(tmp_path / "in"), "-o", str(out), "--recursive", "-q"]) == 0
    assert sorted(str(p.relative_to(out)) for p in out.rglob("*.png")) == ["a/001.png",
                                                                        "b/001.png"]


def test_params_file_that_is_not_utf8_is_named(tmp_path, capsys):
    from sonoptic.cli import main

    bad = tmp_path / "p.yaml"
    bad.write_bytes(b"optical:\n  alpha: 2\xe9\n")
    write_image(tmp_path / "x.png", _img(1))
    assert main(["enhance", str(tmp_path / "x.png"), "-o", str(tmp_path / "o"),
                 "--params", str(bad)]) == 1
    err = capsys.readouterr().err
    assert "p.yaml: not a UTF-8 text file" in err


def test_preset_article_and_params_on_top(tmp_path: Path) -> None:
    src = tmp_path / "a.png"
    write_image(src, _img(3))
    assert main(["enhance", str(src), "-o", str(tmp_path / "o"), "--preset", "article",
                 "-q"]) == 0
    np.testing.assert_array_equal(read_image(tmp_path / "o" / "a.png"),
                                  enhance(_img(3), preset="article"))
    params = tmp_path / "p.yaml"
    params.write_text("optical: {alpha: 2.2}\n")
    assert main(["enhance", str(src), "-o", str(tmp_path / "o2"), "--preset", "article",
                 "--params", str(params), "-q"]) == 0
    np.testing.assert_array_equal(read_image(tmp_path / "o2" / "a.png"),
                                  enhance(_img(3), preset="article", alpha=2.2))
    params.write_text("optical: {preset: article, fusion: naive}\n")
    assert main(["enhance", str(src), "-o", str(tmp_path / "o3"), "--params", str(params),
                 "-q"]) == 0
    np.testing.assert_array_equal(read_image(tmp_path / "o3" / "a.png"),
                                  enhance(_img(3), preset="article", fusion="naive"))


def test_sheet_with_and_without_reference(tmp_path: Path, shared_data: Path) -> None:
    from sonoptic.optical.sheet import SHEET_LABEL_HEIGHT

    src = tmp_path / "in"
    src.mkdir()
    write_image(src / "x.png", _img(4))
    write_image(src / "y.png", _img(5))
    ref = tmp_path / "ref"
    ref.mkdir()
    write_image(ref / "x.png", _img(6))
    out = tmp_path / "o"
    assert main(["enhance", str(src), "-o", str(out), "--sheet", "--reference", str(ref),
                 "-q"]) == 0
    sx, sy = read_image(out / "x.sheet.jpg"), read_image(out / "y.sheet.jpg")
    assert sx.shape[0] == sy.shape[0] == 200 + SHEET_LABEL_HEIGHT
    assert sx.shape[1] > sy.shape[1] * 1.25  # four panels against three
    # the second panel is the article preset, the third the default
    w = round(56 * 200 / 40)
    panel = sx[SHEET_LABEL_HEIGHT:, w + 4: 2 * w + 4].astype(int)
    import cv2
    art = cv2.resize(enhance(_img(4), preset="article"), (w, 200)).astype(int)
    assert np.abs(panel - art).mean() < 6  # JPEG
    sonar = shared_data / "sonar" / "oculus" / "three_pings_8bit.raw"
    assert main(["enhance", str(sonar), "-o", str(tmp_path / "s"), "--sheet", "-q"]) == 0
    assert read_image(tmp_path / "s" / "three_pings_8bit.sheet.jpg").shape[0] == 222
    assert main(["enhance", str(src), "-o", str(out), "--sheet", "--reference",
                 str(tmp_path / "none"), "-q"]) != 0


def test_sheet_name_keeps_dots_of_the_stem(tmp_path: Path) -> None:
    """``0007_d5_z2.2_r+0.png`` (the simulator's names) gives ``0007_d5_z2.2_r+0.sheet.jpg``."""
    src = tmp_path / "in"
    src.mkdir()
    write_image(src / "0007_d5_z2.2_r+0.png", _img(4))
    out = tmp_path / "o"
    assert main(["enhance", str(src), "-o", str(out), "--sheet", "-q"]) == 0
    assert (out / "0007_d5_z2.2_r+0.sheet.jpg").exists()
    assert not (out / "0007_d5_z2.sheet.jpg").exists()
