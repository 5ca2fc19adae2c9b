"""Tests of sonoptic.io.optical (image and video files)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from sonoptic.errors import OpticalFormatError
from sonoptic.io.optical import (
    IMAGE_EXTENSIONS,
    VideoReader,
    VideoWriter,
    image_info,
    iter_images,
    read_image,
    to_rgb8,
    video_info,
    write_image,
)


def noise(h: int = 24, w: int = 32, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


# ---------------------------------------------------------------------------- images
@settings(max_examples=50, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(img=hnp.arrays(np.uint8, st.tuples(st.integers(1, 20), st.integers(1, 20),
                                          st.just(3))),
       ext=st.sampled_from([".png", ".bmp", ".tif", ".tiff"]))
def test_lossless_round_trip(tmp_path: Path, img: np.ndarray, ext: str) -> None:
    path = tmp_path / f"x{ext}"
    assert write_image(path, img) == path
    got = read_image(path)
    assert got.dtype == np.uint8 and got.shape == img.shape and got.flags.c_contiguous
    assert np.array_equal(got, img)


def test_channel_order_is_rgb_at_the_api(tmp_path: Path) -> None:
    rgb = np.zeros((4, 4, 3), np.uint8)
    rgb[..., 0] = 200  # red
    write_image(tmp_path / "red.png", rgb)
    bgr = cv2.imread(str(tmp_path / "red.png"))
    assert bgr[0, 0].tolist() == [0, 0, 200]  # on disk it is a red image for OpenCV too
    cv2.imwrite(str(tmp_path / "blue.png"), np.full((2, 2, 3), (255, 0, 0), np.uint8))  # BGR
    assert read_image(tmp_path / "blue.png")[0, 0].tolist() == [0, 0, 255]


def test_grey_alpha_and_16bit(tmp_path: Path) -> None:
    grey = np.arange(12, dtype=np.uint8).reshape(3, 4) * 20
    cv2.imwrite(str(tmp_path / "g.png"), grey)
    got = read_image(tmp_path / "g.png")
    assert got.shape == (3, 4, 3)
    assert all(np.array_equal(got[..., c], grey) for c in range(3))

    bgra = np.dstack([noise(3, 4), np.full((3, 4), 7, np.uint8)])
    cv2.imwrite(str(tmp_path / "a.png"), bgra)
    assert image_info(tmp_path / "a.png")["channels"] == 4
    assert np.array_equal(read_image(tmp_path / "a.png"), bgra[:, :, 2::-1])

    v16 = np.array([[0, 128, 129, 257], [25700, 65406, 65407, 65535]], np.uint16)
    cv2.imwrite(str(tmp_path / "w.png"), v16)
    info = image_info(tmp_path / "w.png")
    assert info["dtype"] == "uint16" and info["channels"] == 1
    got16 = read_image(tmp_path / "w.png")[..., 0]
    assert got16.tolist() == [[0, 0, 1, 1], [100, 254, 255, 255]]
    assert np.array_equal(got16, np.rint(v16 / 257.0).astype(np.uint8))

    rgb16 = (noise(3, 4).astype(np.uint16) * 257)
    cv2.imwrite(str(tmp_path / "c16.png"), rgb16[:, :, ::-1])
    assert np.array_equal(read_image(tmp_path / "c16.png"), rgb16 // 257)


def test_float_tiff(tmp_path: Path) -> None:
    f = np.array([[[-0.5, 0.0, 0.5], [1.0, 2.0, 0.25]]], np.float32)  # RGB
    cv2.imwrite(str(tmp_path / "f.tif"), f[:, :, ::-1])
    assert read_image(tmp_path / "f.tif").tolist() == [[[0, 0, 128], [255, 255, 64]]]


def test_to_rgb8_errors() -> None:
    with pytest.raises(OpticalFormatError, match=r"frameX.*\(2, 2, 2\)"):
        to_rgb8(np.zeros((2, 2, 2), np.uint8), source="frameX")
    with pytest.raises(OpticalFormatError, match="int32"):
        to_rgb8(np.zeros((2, 2), np.int32))
    with pytest.raises(ValueError, match="'rgba'"):
        to_rgb8(np.zeros((2, 2), np.uint8), channel_order="rgba")
    assert to_rgb8(np.zeros((2, 2, 1), np.uint8)).shape == (2, 2, 3)


def test_write_jpeg_quality_and_float_input(tmp_path: Path) -> None:
    smooth = cv2.GaussianBlur(noise(64, 64), (0, 0), 4)
    write_image(tmp_path / "hi.jpg", smooth, quality=98)
    write_image(tmp_path / "lo.jpeg", smooth, quality=5)
    err_hi = np.abs(read_image(tmp_path / "hi.jpg").astype(int) - smooth).mean()
    err_lo = np.abs(read_image(tmp_path / "lo.jpeg").astype(int) - smooth).mean()
    assert err_hi < 1.5 < err_lo
    assert (tmp_path / "hi.jpg").stat().st_size > (tmp_path / "lo.jpeg").stat().st_size
    write_image(tmp_path / "f.png", np.array([[[0.0, 0.5, 1.2]]], np.float32))
    assert read_image(tmp_path / "f.png").tolist() == [[[0, 128, 255]]]
    write_image(tmp_path / "grey.png", np.full((2, 3), 9, np.uint8))
    assert read_image(tmp_path / "grey.png").shape == (2, 3, 3)


def test_write_errors(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"\(4, 4, 2\)"):
        write_image(tmp_path / "a.png", np.zeros((4, 4, 2), np.uint8))
    with pytest.raises(ValueError, match="int16"):
        write_image(tmp_path / "a.png", np.zeros((4, 4, 3), np.int16))
    with pytest.raises(ValueError, match="NaN"):
        write_image(tmp_path / "a.png", np.full((4, 4, 3), np.nan))
    with pytest.raises(ValueError, match="quality"):
        write_image(tmp_path / "a.jpg", noise(), quality=101)
    with pytest.raises(OpticalFormatError, match="'.xyz'"):
        write_image(tmp_path / "a.xyz", noise())
    with pytest.raises(OpticalFormatError, match="no file name extension"):
        write_image(tmp_path / "noext", noise())


def test_read_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="missing.png"):
        read_image(tmp_path / "missing.png")
    bad = tmp_path / "garbage.jpg"
    bad.write_bytes(b"\xff\xd8 definitely not a jpeg" * 10)
    with pytest.raises(OpticalFormatError, match="garbage.jpg"):
        read_image(bad)
    empty = tmp_path / "empty.png"
    empty.write_bytes(b"")
    with pytest.raises(OpticalFormatError, match="empty.png"):
        read_image(empty)
    with pytest.raises(OpticalFormatError, match="directory"):
        read_image(tmp_path)
    with pytest.raises(OpticalFormatError, match="garbage.jpg"):
        image_info(bad)


def test_non_ascii_path(tmp_path: Path) -> None:
    path = tmp_path / "façade_水下.png"
    img = noise(5, 6)
    write_image(path, img)
    assert np.array_equal(read_image(path), img)
    assert image_info(path)["width"] == 6


def test_image_info(tmp_path: Path) -> None:
    write_image(tmp_path / "a.png", noise(7, 9))
    assert image_info(str(tmp_path / "a.png")) == {
        "file": str(tmp_path / "a.png"), "kind": "image", "width": 9, "height": 7,
        "channels": 3, "dtype": "uint8", "frames": 1, "fps": None}


# ---------------------------------------------------------------------------- iter_images
def test_iter_images(tmp_path: Path) -> None:
    names = ["img10.png", "img2.JPG", "img1.jpeg", "b.tiff", "a.bmp", "c.tif", "notes.txt",
             "clip.mp4"]
    for n in names:
        (tmp_path / n).write_bytes(b"x")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "z.png").write_bytes(b"x")
    got = [p.name for p in iter_images(tmp_path)]
    assert got == ["a.bmp", "b.tiff", "c.tif", "img1.jpeg", "img2.JPG", "img10.png"]
    assert [p.name for p in iter_images(str(tmp_path), recursive=True)][-1] == "z.png"
    explicit = [tmp_path / "notes.txt", tmp_path / "sub"]
    assert [p.name for p in iter_images(explicit)] == ["notes.txt", "z.png"]
    with pytest.raises(FileNotFoundError, match="nothere"):
        list(iter_images([tmp_path / "nothere"]))
    assert {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp"} == IMAGE_EXTENSIONS


# ---------------------------------------------------------------------------- video
def test_video_lossless_round_trip(tmp_path: Path) -> None:
    frames = [noise(48, 64, seed=i) for i in range(5)]
    path = tmp_path / "v.avi"
    with VideoWriter(path, fps=12.5, fourcc="FFV1") as writer:
        for f in frames:
            writer.write(f)
        assert writer.size == (64, 48) and writer.frames_written == 5
    with VideoReader(path) as video:
        assert len(video) == 5
        assert video.fps == 12.5
        assert video.size == (64, 48) and (video.width, video.height) == (64, 48)
        first = list(video)
        second = list(video)  # iterating again restarts at frame 0
    assert len(first) == 5
    assert all(np.array_equal(a, b) for a, b in zip(first, frames, strict=True))
    assert all(np.array_equal(a, b) for a, b in zip(second, frames, strict=True))
    info = video_info(path)
    assert {k: info[k] for k in ("width", "height", "frames", "fps")} == {
        "width": 64, "height": 48, "frames": 5, "fps": 12.5}
    assert info["kind"] == "video" and info["duration_s"] == pytest.approx(0.4)


@pytest.mark.parametrize("ext", [".mp4", ".avi"])
def test_video_default_codecs(tmp_path: Path, ext: str) -> None:
    frame = cv2.GaussianBlur(noise(64, 80), (0, 0), 3)
    frame[:, :40, 0] = 255  # a red left half stays red (RGB at the API)
    path = tmp_path / f"v{ext}"
    with VideoWriter(path, fps=10) as writer:
        for _ in range(3):
            writer.write(frame)
    with VideoReader(path) as video:
        got = list(video)
        assert len(got) == len(video) == 3
    assert got[0].shape == (64, 80, 3)
    assert np.abs(got[0].astype(int) - frame).mean() < 12
    assert got[0][:, :40, 0].mean() > 200


def test_video_errors(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        VideoReader(tmp_path / "none.mp4")
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"not a video at all" * 100)
    with pytest.raises(OpticalFormatError, match="junk.mp4"):
        VideoReader(junk)
    with pytest.raises(OpticalFormatError, match="junk.mp4"):
        video_info(junk)
    with pytest.raises(ValueError, match="fps"):
        VideoWriter(tmp_path / "a.avi", fps=0)
    with pytest.raises(OpticalFormatError, match="'.xyz'"):
        VideoWriter(tmp_path / "a.xyz", fps=5)
    with pytest.raises(ValueError, match="4 characters"):
        VideoWriter(tmp_path / "a.avi", fps=5, fourcc="MJPEG")
    with pytest.raises(ValueError, match="size"):
        VideoWriter(tmp_path / "a.avi", fps=5, size=(0, 10))
    with VideoWriter(tmp_path / "b.avi", fps=5, size=(32, 24)) as writer:
        with pytest.raises(ValueError, match="32x24"):
            writer.write(noise(24, 30))
        writer.write(noise(24, 32))
    with pytest.raises(ValueError, match="closed"):
        writer.write(noise(24, 32))
    video = VideoReader(tmp_path / "b.avi")
    video.close()
    with pytest.raises(ValueError, match="closed"):
        list(video)


# ---------------------------------------------------------------------------- real data
EXPECTED_SIZES = {"lsui_25.jpg": (1280, 1024), "lsui_35.jpg": (720, 405),
                  "euvp_2.jpg": (256, 256), "suim_d_r_47_.jpg": (480, 448),
                  "lsui_494.jpg": (480, 360), "suim_w_r_147_.jpg": (640, 480)}


def test_real_images(shared_data: Path) -> None:
    folder = shared_data / "optical" / "images"
    files = list(iter_images(folder))
    assert len(files) == 30
    names = [f.name for f in files]
    assert names[:4] == ["euvp_2.jpg", "euvp_4.jpg", "euvp_5.jpg", "euvp_9.jpg"]  # natural
    assert names.index("lsui_25.jpg") < names.index("lsui_100.jpg") < names.index("lsui_467.jpg")
    for name, (w, h) in EXPECTED_SIZES.items():
        rgb = read_image(folder / name)
        assert rgb.shape == (h, w, 3) and rgb.dtype == np.uint8
        info = image_info(folder / name)
        assert (info["width"], info["height"]) == (w, h)
        # same pixels as OpenCV's own decoder, channels swapped to RGB
        assert np.array_equal(rgb, cv2.imread(str(folder / name))[:, :, ::-1])
    ref = list(iter_images(shared_data / "optical" / "reference"))
    assert len(ref) == 24
