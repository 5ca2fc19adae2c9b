"""Tests of the optical presets, the new steps of the default and the comparison sheets."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from sonoptic.optical import (
    ENHANCE_PRESETS,
    EnhanceParams,
    enhance,
    gray_world,
    stretch_channels,
)
from sonoptic.optical.color import stretch_limits
from sonoptic.optical.sheet import SHEET_LABEL_HEIGHT, side_by_side


def _img(seed: int = 0, h: int = 60, w: int = 80) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 90, (h, w, 3), dtype=np.uint8)
    img[..., 1] += 120
    img[..., 2] += 60
    return img


def test_presets_are_named_params() -> None:
    assert EnhanceParams() == EnhanceParams.preset("default") == ENHANCE_PRESETS["default"]
    art = EnhanceParams.preset("article")
    assert (art.alpha, art.beta, art.clahe_clip_limit, art.clahe_tile_grid) == (1.8, 1.3, 20.0,
                                                                               (2, 2))
    assert (art.sharpen, art.unsharp_gamma, art.unsharp_sigma, art.pyramid_levels) == (
        "eq4", 3.0, 3.0, 6)
    assert (art.contrast, art.stretch_percent, art.output_stretch_percent, art.gray_world,
            art.denoise_sigma) == ("clahe", 0.0, 0.0, False, 0.0)
    img = _img()
    np.testing.assert_array_equal(enhance(img, preset="article"), enhance(img, art))
    np.testing.assert_array_equal(enhance(img, preset="article", alpha=2.0),
                                  enhance(img, art.replace(alpha=2.0)))
    assert EnhanceParams.from_mapping({"preset": "article", "alpha": 2.0}) == art.replace(
        alpha=2.0)
    assert EnhanceParams.from_mapping(EnhanceParams().to_dict()) == EnhanceParams()


def test_preset_errors() -> None:
    with pytest.raises(ValueError, match="unknown optical enhancement preset 'paper'"):
        enhance(_img(), preset="paper")
    with pytest.raises(ValueError, match="either params or preset"):
        enhance(_img(), EnhanceParams(), preset="article")
    with pytest.raises(ValueError, match=r"gray_world_strength must be in \[0.0, 1.0\]"):
        EnhanceParams(gray_world_strength=2)
    with pytest.raises(ValueError, match=r"contrast must be one of \['gamma', 'clahe'\]"):
        EnhanceParams(contrast="hist")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"output_stretch_percent must be in \[0.0, 25.0\]"):
        EnhanceParams(output_stretch_percent=30)


def test_default_float_and_uint8_paths_agree() -> None:
    img = _img(1, 90, 120)
    out8 = enhance(img).astype(int)
    outf = np.rint(enhance(img.astype(np.float32) / 255) * 255).astype(int)
    assert np.abs(out8 - outf).mean() <= 1.5


@pytest.mark.parametrize("name", ["suim_d_r_47_", "suim_n_l_52_", "euvp_16"])
def test_default_adds_less_noise_to_open_water_than_article(shared_data: Path, name: str
                                                            ) -> None:
    """Fine-scale luma energy (minus a 2-px Gaussian) in the top-left open water.

    Measured raw / article / default: suim_d_r_47_ 0.75 / 3.62 / 1.92, suim_n_l_52_
    0.50 / 5.72 / 0.80, euvp_16 1.70 / 11.0 / 3.02. (On the nearly uniform lsui_100 both
    presets reach about 3.5: the stretch needs its largest gain there.)
    """
    from sonoptic.io.optical import read_image

    img = read_image(shared_data / "optical" / "images" / f"{name}.jpg")
    h, w = img.shape[:2]

    def fine(x: np.ndarray) -> float:
        y = cv2.cvtColor(x, cv2.COLOR_RGB2GRAY).astype(np.float32)
        return float((y - cv2.GaussianBlur(y, (0, 0), 2))[: h // 5, : w // 4].std())

    assert fine(enhance(img)) < 0.6 * fine(enhance(img, preset="article"))


def test_stretch_channels_and_limits() -> None:
    hist = np.zeros(256)
    hist[10], hist[100], hist[200] = 1, 998, 1
    assert stretch_limits(hist, 0.05) == (10, 200)  # 0.5 pixel: none may saturate
    assert stretch_limits(hist, 0.1) == (100, 100)  # 1 pixel at each end may saturate
    assert stretch_limits(hist, 0.0) == (0, 255)
    img = np.zeros((10, 10, 3), np.uint8)
    img[..., 0] = np.arange(100).reshape(10, 10) + 50
    img[..., 1] = 7  # constant: unchanged
    out = stretch_channels(img, percent=0.001)
    assert out[..., 0].min() == pytest.approx(0.0, abs=1e-6) and out[..., 0].max() == 1.0
    np.testing.assert_allclose(out[..., 1], 7 / 255, atol=1e-6)  # constant: unchanged
    np.testing.assert_allclose(stretch_channels(img, percent=0.0), img / 255, atol=1e-6)
    img[..., 2] = 100 + (np.arange(100).reshape(10, 10) % 3)  # range 2: noise
    blue = stretch_channels(img, percent=0.001, max_gain=6.0)[..., 2] * 255
    assert np.ptp(blue) == pytest.approx(12.0, abs=0.01)  # gain capped at 6
    assert blue.mean() == pytest.approx(img[..., 2].mean(), abs=1.0)  # level kept
    with pytest.raises(ValueError, match=r"percent must be in \[0.0, 25.0\]"):
        stretch_channels(img, percent=30)


def test_gray_world_strength() -> None:
    img = _img(3)
    full, none, half = (gray_world(img, strength=t) for t in (1.0, 0.0, 0.5))
    np.testing.assert_allclose(none, img / 255, atol=1e-6)
    spread = [np.ptp(x.reshape(-1, 3).mean(0)) for x in (none, half, full)]
    assert spread[0] > spread[1] > spread[2]


def test_side_by_side() -> None:
    a = np.zeros((40, 60, 3), np.uint8)
    b = np.full((20, 20, 3), 200, np.uint8)
    s = side_by_side([("a", a), ("b", b)], height=30)
    assert s.shape == (30 + SHEET_LABEL_HEIGHT, 45 + 4 + 30, 3)
    assert (s[SHEET_LABEL_HEIGHT:, 49:] == 200).all()
    with pytest.raises(ValueError, match="at least one"):
        side_by_side([])
    with pytest.raises(ValueError, match="must be uint8"):
        side_by_side([("f", a.astype(np.float32))])
    with pytest.raises(ValueError, match="height must be an integer >= 16"):
        side_by_side([("a", a)], height=4)


@pytest.mark.parametrize(("h", "w"), [(1, 1), (2, 3), (4, 9), (7, 31), (8, 8), (33, 48)])
@pytest.mark.parametrize("kw", [{}, {"saliency": True}, {"fusion": "naive"},
                                {"sharpen": "eq4"}, {"contrast": "clahe"}])
def test_default_any_size_and_options(h: int, w: int, kw: dict[str, object]) -> None:
    img = np.random.default_rng(h * 100 + w).integers(0, 256, (h, w, 3), dtype=np.uint8)
    out = enhance(img, **kw)
    assert out.shape == img.shape and out.dtype == np.uint8
    outf = enhance(img.astype(np.float32) / 255, **kw)
    assert outf.dtype == np.float32 and np.isfinite(outf).all()
    assert 0.0 <= outf.min() and outf.max() <= 1.0
