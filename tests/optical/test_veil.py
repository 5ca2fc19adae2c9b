"""A nearly uniform green veil (simulated tank water) is not turned pink/magenta.

The per-channel percentile stretch gives the channel with the least signal of its own
(red in green water, mostly Eq. 2's copy of green) the largest gain, and Ancuti's
min-max normalized detail gives flat water a different offset per channel; before the
fix the default turned the tank's green water magenta (a* about +28 in CIELab, from
-21). The default now caps the stretch by the image's own evidence (its quartile
colours are brought to neutral, not past it: ``stretch_no_inversion``) and maps zero
detail to the same 0.5 in every channel (``detail_normalization="symmetric"``).
"""

from __future__ import annotations

import numpy as np
import pytest
from skimage.color import rgb2lab

from sonoptic.optical import enhance, normalized_unsharp_mask, stretch_channels
from sonoptic.sim import ARTICLE_POSES, Scene
from sonoptic.sim.dataset import simulate_pose

#: The default before the fix (issue 14, second session): what the tests must catch.
OLD_DEFAULT = {"stretch_no_inversion": False, "detail_normalization": "minmax",
               "gray_world_auto": False, "gray_world_strength": 0.15,
               "output_tail_percent": 0.0}


def _past_neutral(raw: np.ndarray, out: np.ndarray, region: np.ndarray) -> tuple[float, float]:
    """The region's mean (a*, b*) after enhancement, projected on the raw cast's direction
    (negative: pushed past neutral to the opposite hue), and the raw cast's chroma."""
    ab_raw = rgb2lab(raw)[region][:, 1:].mean(axis=0)
    ab_out = rgb2lab(out)[region][:, 1:].mean(axis=0)
    c = float(np.hypot(*ab_raw))
    return float(ab_out @ ab_raw) / c, c


@pytest.fixture(scope="module")
def tank_frame() -> tuple[np.ndarray, np.ndarray]:
    """A simulated tank frame (default water: a green veil) and its water pixels."""
    fr = simulate_pose(Scene(), ARTICLE_POSES[7], seed=0, camera_size=(480, 270),
                       n_elevation_samples=4)
    img = fr.images["camera1"]
    water = ~fr.camera_masks["camera1"]
    water[: img.shape[0] // 4] = False  # the lit surface band at the top is not the veil
    return img, water


def test_simulated_tank_water_is_not_pushed_past_neutral(tank_frame) -> None:
    img, water = tank_frame
    along, chroma = _past_neutral(img, enhance(img), water)
    assert chroma > 15  # the raw water is clearly green-cyan (a* about -21)
    # the cast is removed (most of it) but not inverted by more than a few units
    assert -5.0 < along < 0.5 * chroma
    a_star = float(rgb2lab(enhance(img))[water][:, 1].mean())
    assert a_star < 6.0
    # the old default: magenta water (a* about +28), far past neutral
    old_along, _ = _past_neutral(img, enhance(img, **OLD_DEFAULT), water)
    assert old_along < -15.0
    # each of the two changes alone: the stretch cap does most of it
    assert _past_neutral(img, enhance(img, detail_normalization="minmax"), water)[0] > -5.0
    assert _past_neutral(img, enhance(img, stretch_no_inversion=False), water)[0] < -15.0


def test_stretch_no_inversion_brings_quartiles_to_neutral_not_past(shared_data) -> None:
    rng = np.random.default_rng(0)
    # red: little signal of its own over a narrow range; green, blue: wide (one bright spot)
    img = np.stack([rng.integers(20, 60, (64, 64)), rng.integers(70, 110, (64, 64)),
                    rng.integers(65, 105, (64, 64))], axis=-1).astype(np.uint8)
    img[:8, :8] = (60, 250, 230)  # 1.6 % of the pixels: sets green's and blue's range
    plain = stretch_channels(img, percent=0.5) * 255
    capped = stretch_channels(img, percent=0.5, no_inversion=True) * 255
    raw_dev = np.median(img.reshape(-1, 3), axis=0)
    raw_dev = raw_dev - raw_dev.mean()
    for out, inverted in ((plain, True), (capped, False)):
        med = np.median(out.reshape(-1, 3), axis=0)
        dot = float((med - med.mean()) @ raw_dev)
        assert (dot < -1.0) if inverted else (dot > -1.0)
    # a photo whose stretch inverts none of its quartile colours is left as before
    from sonoptic.io.optical import read_image

    ok = read_image(shared_data / "optical" / "images" / "euvp_2.jpg")
    np.testing.assert_array_equal(stretch_channels(ok, no_inversion=True),
                                  stretch_channels(ok))
    with pytest.raises(ValueError, match="no_inversion"):
        stretch_channels(img, no_inversion="yes")  # type: ignore[arg-type]


def test_symmetric_detail_normalization_gives_flat_regions_no_tint() -> None:
    img = np.full((64, 64, 3), (40, 120, 110), np.uint8)
    img[30:34, 10:54] = (80, 250, 40)  # a line brighter in red, green, darker in blue
    sym = normalized_unsharp_mask(img, sigma=3.0, normalization="symmetric")
    mm = normalized_unsharp_mask(img, sigma=3.0, normalization="minmax")
    flat = (slice(0, 8), slice(0, 8))
    # S = (I + N) / 2 with N = 0.5 where there is no detail, in every channel
    np.testing.assert_allclose(sym[flat], (img[flat] / 255 + 0.5) / 2, atol=1e-5)
    n_mm = 2 * mm[flat].reshape(-1, 3).mean(0) - img[0, 0] / 255
    assert np.ptp(n_mm) > 0.05  # Ancuti's min-max N: a different offset per channel
    with pytest.raises(ValueError, match="normalization"):
        normalized_unsharp_mask(img, normalization="abs")


def test_gray_world_strength_follows_the_image_contrast() -> None:
    from sonoptic.optical.color import auto_gray_world_strength

    flat = [np.bincount(np.full(100, v), minlength=256).astype(float) for v in (40, 90, 80)]
    assert auto_gray_world_strength(flat) == 1.0  # a pure veil: full gray world
    full = [np.ones(256) for _ in range(3)]
    assert auto_gray_world_strength(full) < 0.03  # every level used: keep the colours
    half = [np.r_[np.zeros(64), np.ones(128), np.zeros(64)] for _ in range(3)]
    assert auto_gray_world_strength(half) == pytest.approx(1 - 127 / 255, abs=0.02)
    # the pipeline uses it unless told not to; a fixed strength is still available
    rng = np.random.default_rng(1)
    img = np.clip(rng.normal((40, 120, 100), 10, (64, 64, 3)), 0, 255).astype(np.uint8)
    auto = enhance(img)
    assert not np.array_equal(auto, enhance(img, gray_world_auto=False))
    s = auto_gray_world_strength([np.bincount(c.ravel(), minlength=256).astype(float)
                                  for c in np.moveaxis(_compensated(img), -1, 0)])
    np.testing.assert_array_equal(
        auto, enhance(img, gray_world_auto=False, gray_world_strength=s))


def _compensated(img: np.ndarray) -> np.ndarray:
    from sonoptic.optical.color import _compensate_u8

    return _compensate_u8(img, 1.0, 0.0).copy()


def test_output_tails_reach_black_and_white_and_leave_the_middle() -> None:
    from sonoptic.metrics import uciqe

    rng = np.random.default_rng(2)
    img = np.clip(rng.normal((90, 140, 120), 30, (120, 160, 3)), 0, 255).astype(np.uint8)
    with_tails = enhance(img, output_tail_percent=1.0)  # UCIQE's own 1 %
    without = enhance(img, output_tail_percent=0.0)
    assert uciqe(with_tails).con_l > 0.99 > uciqe(without).con_l
    assert uciqe(enhance(img)).con_l > uciqe(without).con_l + 0.01  # the default 0.5 %
    y = cv2_luma(without)
    lo, hi = np.percentile(y, [3, 97])
    middle = (y > lo) & (y < hi)
    np.testing.assert_array_equal(with_tails[middle], without[middle])
    # the float path does the same
    f = enhance(img.astype(np.float32) / 255, output_tail_percent=1.0)
    assert uciqe((f * 255 + 0.5).astype(np.uint8)).con_l > 0.99


def cv2_luma(img: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)


def test_new_fields_are_validated() -> None:
    from sonoptic.optical import EnhanceParams

    with pytest.raises(ValueError, match="gray_world_auto"):
        EnhanceParams(gray_world_auto=1)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="output_tail_percent"):
        EnhanceParams(output_tail_percent=30.0)
    with pytest.raises(ValueError, match="detail_normalization"):
        EnhanceParams(detail_normalization="abs")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="stretch_no_inversion"):
        EnhanceParams(stretch_no_inversion="no")  # type: ignore[arg-type]
    art = EnhanceParams.preset("article")
    assert not art.gray_world_auto and art.output_tail_percent == 0.0
    assert not art.stretch_no_inversion and art.detail_normalization == "minmax"
