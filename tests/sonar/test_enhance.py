"""Tests of the sonar enhancement (5x5 median, then gamma, Eq. 6)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

from sonoptic.sonar.enhance import SonarEnhanceParams, enhance_sonar
from sonoptic.sonar.frame import SonarFrame


def _frame(data: np.ndarray) -> SonarFrame:
    n_r, n_b = data.shape
    return SonarFrame(
        intensity=data,
        bearings_rad=np.linspace(0.3, -0.3, n_b),  # decreasing, like ARIS
        ranges_m=np.linspace(1.0, 10.0, n_r),
        timestamp_ns=1_700_000_000_123_456_789,
        sound_speed_mps=1500.0,
        frequency_hz=9e5,
        beam_widths_rad=0.01,
        vertical_aperture_rad=0.35,
        metadata={"source": "test"},
    )


def _reference(data: np.ndarray, k: int, gamma: float, full: float) -> np.ndarray:
    med = ndimage.median_filter(data, size=(k, k), mode="nearest").astype(np.float64)
    return full * (med / full) ** gamma


# ---------------------------------------------------------------- formula
@settings(max_examples=60, deadline=None)
@given(h=st.integers(1, 40), w=st.integers(1, 40), k=st.sampled_from([1, 3, 5, 7]),
       gamma=st.floats(0.05, 3.0), seed=st.integers(0, 2**16))
def test_uint8_matches_equation_6(h: int, w: int, k: int, gamma: float, seed: int) -> None:
    data = np.random.default_rng(seed).integers(0, 256, (h, w), dtype=np.uint8)
    out = enhance_sonar(data, preset="article", median_ksize=k, gamma=gamma)
    assert out.dtype == np.uint8 and out.shape == data.shape
    expected = np.rint(_reference(data, k, gamma, 255.0))
    np.testing.assert_array_equal(out, expected.astype(np.uint8))


@pytest.mark.parametrize(("shape", "dtype", "k"),
                         [((600, 300), np.uint8, 5), ((601, 250, 3), np.uint8, 5),
                          ((513, 256), np.uint16, 5), ((300, 300), np.uint16, 7),
                          ((400, 200), np.uint8, 9)])
def test_large_arrays_done_in_two_bands_match_one_pass(shape: tuple[int, ...], dtype: type,
                                                       k: int) -> None:
    """Large frames are filtered in two row bands on two threads; each band reads k // 2
    rows of the other, so the seam is invisible."""
    rng = np.random.default_rng(3)
    top = np.iinfo(dtype).max
    data = rng.integers(0, top + 1, shape, dtype=dtype)
    out = enhance_sonar(data, preset="article", median_ksize=k)
    size = (k, k) if data.ndim == 2 else (k, k, 1)
    med = ndimage.median_filter(data, size=size, mode="nearest").astype(np.float64)
    np.testing.assert_array_equal(out, np.rint(top * (med / top) ** 0.2).astype(dtype))


def test_single_channel_3d_arrays_keep_their_shape() -> None:
    data = np.random.default_rng(4).integers(0, 256, (400, 300, 1), dtype=np.uint8)
    out = enhance_sonar(data, preset="article")
    assert out.shape == data.shape and out.dtype == np.uint8
    np.testing.assert_array_equal(out[..., 0], enhance_sonar(data[..., 0], preset="article"))


def test_article_preset_is_equation_6() -> None:
    p = SonarEnhanceParams.preset("article")
    assert (p.median_ksize, p.gamma, p.smooth_rows, p.smooth_cols) == (5, 0.2, 1, 1)
    data = np.random.default_rng(0).integers(0, 256, (30, 20), dtype=np.uint8)
    np.testing.assert_array_equal(enhance_sonar(data, preset="article"),
                                  enhance_sonar(data, median_ksize=5, gamma=0.2,
                                                smooth_rows=1, smooth_cols=1))
    # gamma 0.2 brightens: J = 255 (I/255)^0.2
    flat = np.full((9, 9), 64, np.uint8)
    assert enhance_sonar(flat, preset="article")[4, 4] == round(255 * (64 / 255) ** 0.2)


def test_other_dtypes() -> None:
    rng = np.random.default_rng(1)
    d16 = rng.integers(0, 65536, (20, 30), dtype=np.uint16)
    out16 = enhance_sonar(d16, preset="article")
    assert out16.dtype == np.uint16
    np.testing.assert_array_equal(out16, np.rint(_reference(d16, 5, 0.2, 65535.0)))
    f32 = rng.random((20, 30), dtype=np.float32)
    outf = enhance_sonar(f32, preset="article")
    assert outf.dtype == np.float32
    np.testing.assert_allclose(outf, _reference(f32, 5, 0.2, 1.0), rtol=1e-5)
    db = (f32 * 80).astype(np.float64)
    np.testing.assert_allclose(enhance_sonar(db, preset="article", full_scale=80.0),
                               _reference(db, 5, 0.2, 80.0), rtol=1e-9)
    i32 = rng.integers(0, 1000, (12, 12)).astype(np.int32)
    out32 = enhance_sonar(i32, preset="article", median_ksize=3, full_scale=1000.0)
    assert out32.dtype == np.int32
    np.testing.assert_array_equal(out32, np.rint(_reference(i32, 3, 0.2, 1000.0)))


def test_fan_images_2d_3d_and_mask() -> None:
    rng = np.random.default_rng(2)
    fan = rng.integers(0, 256, (40, 60, 3), dtype=np.uint8)
    out = enhance_sonar(fan, preset="article")
    for c in range(3):
        np.testing.assert_array_equal(out[..., c],
                                      enhance_sonar(fan[..., c].copy(), preset="article"))
    mask = np.zeros((40, 60), bool)
    mask[10:30, 15:45] = True
    masked = enhance_sonar(fan, preset="article", mask=mask)
    np.testing.assert_array_equal(masked[~mask], fan[~mask])
    np.testing.assert_array_equal(masked[mask], out[mask])


def test_frame_keeps_geometry_and_metadata() -> None:
    data = np.random.default_rng(3).integers(0, 256, (50, 24), dtype=np.uint8)
    frame = _frame(data)
    out = enhance_sonar(frame, preset="article")
    assert isinstance(out, SonarFrame)
    assert out.same_geometry(frame)
    assert out.timestamp_ns == frame.timestamp_ns
    assert out.sound_speed_mps == frame.sound_speed_mps
    np.testing.assert_array_equal(out.beam_widths_rad, frame.beam_widths_rad)
    assert out.vertical_aperture_rad == frame.vertical_aperture_rad
    assert out.metadata == frame.metadata
    np.testing.assert_array_equal(out.intensity, enhance_sonar(data, preset="article"))
    assert out.equals(frame.with_intensity(enhance_sonar(data, preset="article")))
    np.testing.assert_array_equal(frame.intensity, data)  # input untouched


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"median_ksize": 4}, r"median_ksize must be an odd integer in \[1, 31\], got 4"),
        ({"median_ksize": 33}, r"median_ksize must be an odd integer in \[1, 31\]"),
        ({"median_ksize": 5.5}, "median_ksize must be an odd integer"),
        ({"gamma": 0.0}, r"gamma must be a number in \[0.01, 10.0\], got 0.0"),
        ({"gamma": float("nan")}, "gamma must be a number"),
        ({"full_scale": -1.0}, "full_scale must be a finite number > 0"),
    ],
)
def test_bad_parameters(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        enhance_sonar(np.zeros((8, 8), np.uint8), preset="article", **kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (np.zeros((0, 5), np.uint8), r"must not be empty, got shape \(0, 5\)"),
        (np.zeros((4,), np.uint8), r"must be 2-D \(H, W\) or 3-D \(H, W, C\), got shape \(4,\)"),
        (np.array([[np.nan, 1.0]] * 3, np.float32), "finite"),
        (np.array([[-1.0, 1.0]] * 3), "must be >= 0"),
        (np.zeros((3, 3), bool), "dtype must be an unsigned/signed integer or float"),
        ([[1, 2]], "must be a SonarFrame or a numpy array"),
    ],
)
def test_bad_data(data: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        enhance_sonar(data, preset="article")  # type: ignore[call-overload]


def test_bad_mask_and_params_mapping() -> None:
    with pytest.raises(ValueError, match=r"mask must be a bool array of shape \(8, 8\)"):
        enhance_sonar(np.zeros((8, 8), np.uint8), preset="article", mask=np.ones((8, 9), bool))
    with pytest.raises(ValueError, match="mask applies to fan images only"):
        enhance_sonar(_frame(np.zeros((8, 8), np.uint8)), preset="article",
                      mask=np.ones((8, 8), bool))
    assert SonarEnhanceParams.from_mapping({"gamma": 0.5}).gamma == 0.5
    with pytest.raises(ValueError, match=r"unknown sonar enhancement parameter\(s\) \['ksize'\]"):
        SonarEnhanceParams.from_mapping({"ksize": 3})
    with pytest.raises(ValueError, match="median_ksize must be an odd integer"):
        SonarEnhanceParams(median_ksize=2)


# ---------------------------------------------------------------- real data: CNR
def choose_rois(data: np.ndarray) -> tuple[tuple[int, int, int, int], tuple[int, int, int, int]]:
    """Target and background windows chosen from the data (the documented rule).

    Window: ``max(5, n_ranges // 20)`` range bins by ``max(3, n_beams // 8)`` beams.
    Target: the window position with the highest mean (box-smoothed intensity).
    Background: the water beside the target, as the article's ROIs are drawn: among
    window positions at the target's range (same rows, so the same spreading loss
    and gain) and at least two window widths away in bearing, whose pixels are not
    all equal, the one with the lowest mean. Both are chosen on the original frame and
    used unchanged on the enhanced frame.
    """
    h, w = data.shape
    wh, ww = max(5, h // 20), max(3, w // 8)
    f = data.astype(np.float64)
    mean = cv2.boxFilter(f, -1, (ww, wh), normalize=True, borderType=cv2.BORDER_REFLECT)
    sq = cv2.boxFilter(f * f, -1, (ww, wh), normalize=True, borderType=cv2.BORDER_REFLECT)
    std = np.sqrt(np.maximum(sq - mean * mean, 0))
    r0, r1 = wh // 2, h - (wh - wh // 2)  # centres whose window fits in the image
    c0, c1 = ww // 2, w - (ww - ww // 2)
    valid = np.zeros_like(mean, bool)
    valid[r0 : r1 + 1, c0 : c1 + 1] = True
    t = np.unravel_index(np.argmax(np.where(valid, mean, -np.inf)), mean.shape)
    rr, cc = np.mgrid[0:h, 0:w]
    cand = valid & (rr == t[0]) & (np.abs(cc - t[1]) >= 2 * ww) & (std > 0.5)
    b = np.unravel_index(np.argmin(np.where(cand, mean, np.inf)), mean.shape)

    def rect(c: tuple[np.intp, ...]) -> tuple[int, int, int, int]:
        top, left = int(c[0]) - wh // 2, int(c[1]) - ww // 2
        return (top, left, top + wh, left + ww)

    return rect(t), rect(b)


@pytest.mark.parametrize("rel", ["sonar/aris/sample.aris", "sonar/oculus/three_pings_8bit.raw"])
def test_real_frames_cnr_rises_and_geometry_kept(shared_data: Path, rel: str) -> None:
    import sonoptic.io as io
    import sonoptic.metrics as metrics
    with io.open_sonar(shared_data / rel) as src:
        frames = list(src)
    assert frames
    ratios = []
    for frame in frames:
        out = enhance_sonar(frame, preset="article")
        assert out.same_geometry(frame) and out.timestamp_ns == frame.timestamp_ns
        assert out.intensity.dtype == frame.intensity.dtype
        target, background = choose_rois(frame.intensity)
        before = metrics.cnr(frame, target, background)
        after = metrics.cnr(out, target, background)
        assert after > before, f"{rel} frame: CNR {before:.3f} -> {after:.3f}"
        ratios.append(after / before)
    assert np.mean(ratios) > 1.05


def test_float_data_need_their_full_scale(tmp_path, capsys):
    import numpy as np
    import pytest

    from sonoptic.cli import main
    from sonoptic.io.native import open_npz, write_npz
    from sonoptic.sonar.enhance import SonarEnhanceParams, enhance_sonar
    from sonoptic.sonar.frame import SonarFrame

    data = np.random.default_rng(2).uniform(0.2, 999.5, (30, 12)).astype(np.float32)
    frame = SonarFrame(data, np.radians(np.linspace(-10, 10, 12)), np.linspace(1, 4, 30))
    with pytest.raises(ValueError, match="above full_scale=1"):
        enhance_sonar(frame, preset="article")
    out = enhance_sonar(frame, preset="article", full_scale=1000.0)
    assert out.intensity.max() <= 1000.0 and out.intensity.min() > 200.0  # 1000*(0.2e-3)^0.2
    assert SonarEnhanceParams.from_mapping({"full_scale": 1000}).full_scale == 1000.0
    with pytest.raises(ValueError, match="full_scale must be a finite number > 0"):
        SonarEnhanceParams(full_scale=-1)
    src = tmp_path / "f.npz"
    write_npz(src, [frame])
    params = tmp_path / "p.yaml"
    params.write_text("sonar:\n  preset: article\n  full_scale: 1000\n")
    assert main(["enhance", str(src), "-o", str(tmp_path / "o"), "-q"]) == 1
    assert "frame 0" in capsys.readouterr().err
    assert main(["enhance", str(src), "-o", str(tmp_path / "o2"), "--params", str(params),
                 "-q"]) == 0
    with open_npz(tmp_path / "o2" / "f.npz") as s:
        assert np.allclose(s[0].intensity, out.intensity)


def test_integral_float_kernel_size_is_accepted():
    import pytest

    from sonoptic.sonar.enhance import SonarEnhanceParams

    assert SonarEnhanceParams(median_ksize=5.0).median_ksize == 5
    with pytest.raises(ValueError, match="odd integer"):
        SonarEnhanceParams(median_ksize=5.5)


def test_results_are_fresh_arrays_not_work_buffers():
    rng = np.random.default_rng(4)
    a = rng.integers(0, 256, (64, 48), dtype=np.uint8)
    b = rng.integers(0, 256, (64, 48), dtype=np.uint8)
    first = enhance_sonar(a, preset="article")
    kept = first.copy()
    second = enhance_sonar(b, preset="article")
    np.testing.assert_array_equal(first, kept)  # not overwritten by the second call
    assert not np.shares_memory(first, second)
    assert not np.shares_memory(enhance_sonar(a, preset="article", median_ksize=1), a)


# ---------------------------------------------------------------- default preset: CNR
def _documented_rois(shared_data: Path) -> list[tuple[str, np.ndarray, tuple, tuple]]:
    import json

    import sonoptic.io as io
    doc = json.loads((shared_data / "sonar" / "cnr_rois.json").read_text())
    out = []
    for rel, pairs in doc["rois"].items():
        with io.open_sonar(shared_data / "sonar" / rel) as src:
            frames = list(src)
        for p in pairs:
            out.append((rel, frames[p["frame"]].intensity, tuple(p["target"]),
                        tuple(p["background"])))
    return out


def test_default_raises_cnr_on_every_documented_real_roi(shared_data: Path) -> None:
    import sonoptic.metrics as metrics
    pairs = _documented_rois(shared_data)
    assert len(pairs) == 12  # 6 ARIS frames, 3 Oculus pings x 2 backgrounds
    ratios: dict[str, list[float]] = {}
    for rel, data, target, background in pairs:
        before = metrics.cnr(data, target, background)
        after = metrics.cnr(enhance_sonar(data), target, background)
        assert after > 1.5 * before, f"{rel}: CNR {before:.3f} -> {after:.3f}"
        ratios.setdefault(rel.split("/")[0], []).append(after / before)
    # measured: ARIS x6.2, Oculus x4.7 (docs/enhancement.md)
    assert np.mean(ratios["aris"]) > 4.0 and np.mean(ratios["oculus"]) > 3.0


def test_article_preset_leaves_oculus_cnr_about_unchanged(shared_data: Path) -> None:
    """The observation the default answers: Eq. 6's gamma 0.2 lifts the background too."""
    import sonoptic.metrics as metrics
    ratios = [metrics.cnr(enhance_sonar(d, preset="article"), t, b) / metrics.cnr(d, t, b)
              for rel, d, t, b in _documented_rois(shared_data) if rel.startswith("oculus")]
    assert 0.8 < np.mean(ratios) < 1.2 and min(ratios) < 1.0


def test_default_raises_cnr_on_the_28_simulated_poses() -> None:
    import sonoptic.metrics as metrics
    from sonoptic.sim import ARTICLE_POSES, Scene, cnr_rois, simulate_dataset
    ratios = []
    for sim in simulate_dataset(Scene(), list(ARTICLE_POSES), seed=0, camera_size=(160, 90)):
        target, background = cnr_rois(sim.sonar_mask)
        before = metrics.cnr(sim.sonar.intensity, target, background)
        after = metrics.cnr(enhance_sonar(sim.sonar).intensity, target, background)
        assert after > before, f"{sim.pose.name}: CNR {before:.3f} -> {after:.3f}"
        ratios.append(after / before)
    assert len(ratios) == 28 and np.mean(ratios) > 3.0  # measured x4.6


@pytest.mark.parametrize(("shape", "dtype"), [((1500, 768), np.uint8), ((601, 250, 3), np.uint8),
                                              ((513, 256), np.uint16)])
def test_default_in_two_bands_matches_one_pass(shape: tuple[int, ...], dtype: type) -> None:
    """The box mean's half height is added to the bands' overlap: no seam."""
    data = np.random.default_rng(5).integers(0, np.iinfo(dtype).max + 1, shape, dtype=dtype)
    out = enhance_sonar(data)
    med = cv2.medianBlur(data, 5) if dtype == np.uint8 else ndimage.median_filter(
        data, size=(5, 5) if data.ndim == 2 else (5, 5, 1), mode="nearest")
    sm = cv2.boxFilter(med, -1, (3, 7), borderType=cv2.BORDER_REPLICATE)
    top = float(np.iinfo(dtype).max)
    expected = np.rint(top * (sm.reshape(shape) / top) ** 1.5).astype(dtype)
    np.testing.assert_array_equal(out, expected)


def test_params_presets_and_mapping() -> None:
    assert SonarEnhanceParams() == SonarEnhanceParams.preset("default")
    assert SonarEnhanceParams.from_mapping({"preset": "article", "gamma": 0.3}).gamma == 0.3
    assert SonarEnhanceParams.from_mapping({"preset": "article"}).smooth_rows == 1
    with pytest.raises(ValueError, match="unknown sonar enhancement preset 'paper'"):
        enhance_sonar(np.zeros((8, 8), np.uint8), preset="paper")
    with pytest.raises(ValueError, match=r"smooth_rows must be an odd integer in \[1, 31\]"):
        enhance_sonar(np.zeros((8, 8), np.uint8), smooth_rows=4)
    f = np.random.default_rng(0).random((20, 30)).astype(np.float32)
    out = enhance_sonar(f)
    assert out.dtype == np.float32 and 0 <= out.min() and out.max() <= 1
