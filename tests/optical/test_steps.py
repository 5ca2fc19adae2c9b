"""Unit tests of the optical enhancement steps (colour, contrast, weights, fusion)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sonoptic.optical import (
    clahe_luminance,
    collapse_pyramid,
    compensate_color,
    fuse_multiscale,
    fuse_naive,
    fusion_weights,
    gaussian_pyramid,
    gray_world,
    laplacian_contrast_weight,
    laplacian_pyramid,
    normalized_unsharp_mask,
    saliency_weight,
    saturation_weight,
    unsharp_mask,
)
from sonoptic.optical.fusion import _fuse_two_multiscale, effective_levels


def _green_scene(h: int = 64, w: int = 80, seed: int = 0) -> np.ndarray:
    """A textured greenish 'underwater' image, float32 in [0, 1]."""
    rng = np.random.default_rng(seed)
    base = rng.random((h, w)).astype(np.float32)
    base = cv2.GaussianBlur(base, (0, 0), 2.0)
    base = (base - base.min()) / (base.max() - base.min() + 1e-9)
    img = np.stack([0.15 * base + 0.05, 0.5 * base + 0.3, 0.35 * base + 0.2], axis=2)
    return img.astype(np.float32)


# ---------------------------------------------------------------- colour
def test_compensation_matches_equation_2_3() -> None:
    img = _green_scene()
    alpha, beta = 2.0, 1.5
    m = img.reshape(-1, 3).astype(np.float64).mean(0)
    r, g, b = (img[..., i].astype(np.float64) for i in range(3))
    exp_r = np.clip(r + alpha * (m[1] - m[0]) * (1 - r) * g, 0, 1)
    exp_b = np.clip(b + beta * (m[1] - m[2]) * (1 - b) * g, 0, 1)
    out = compensate_color(img, alpha=alpha, beta=beta)
    assert out.dtype == np.float32 and out.shape == img.shape
    np.testing.assert_allclose(out[..., 0], exp_r, atol=2e-6)
    np.testing.assert_allclose(out[..., 1], g, atol=0)
    np.testing.assert_allclose(out[..., 2], exp_b, atol=2e-6)


def test_compensation_uint8_equals_float_and_reduces_cast() -> None:
    img8 = (_green_scene() * 255).round().astype(np.uint8)
    out8 = compensate_color(img8)
    outf = compensate_color(img8.astype(np.float32) / 255)
    np.testing.assert_allclose(out8, outf, atol=1e-6)
    before = np.ptp(img8.reshape(-1, 3).mean(0) / 255)
    after = np.ptp(out8.reshape(-1, 3).mean(0))
    assert after < 0.6 * before


def test_compensation_zero_weights_is_identity_and_input_untouched() -> None:
    img = _green_scene()
    keep = img.copy()
    out = compensate_color(img, alpha=0.0, beta=0.0)
    np.testing.assert_array_equal(out, img)
    np.testing.assert_array_equal(img, keep)
    assert out is not img


def test_gray_world_equalizes_channel_means() -> None:
    img = _green_scene()
    out = gray_world(img, max_gain=10.0)
    means = out.reshape(-1, 3).mean(0)
    assert np.ptp(means) < 0.02
    # a black image stays black
    np.testing.assert_array_equal(gray_world(np.zeros((3, 3, 3), np.uint8)), 0)


def test_gray_world_gain_is_capped() -> None:
    img = _green_scene()
    img[..., 0] *= 0.01  # almost no red
    out = gray_world(img, max_gain=2.0)
    ratio = out[..., 0].mean() / img[..., 0].mean()
    assert ratio == pytest.approx(2.0, rel=1e-3)


# ---------------------------------------------------------------- contrast
def test_clahe_changes_luma_only() -> None:
    img = _green_scene()
    out = clahe_luminance(img, clip_limit=3.0, tile_grid=(4, 4))
    # the same delta is added to every channel where nothing clipped
    d = out - img
    inside = (out > 0) & (out < 1)
    ok = inside.all(axis=2)
    assert ok.mean() > 0.9  # the comparison below covers most of the image
    np.testing.assert_allclose(d[ok, 0], d[ok, 1], atol=1e-6)
    np.testing.assert_allclose(d[ok, 2], d[ok, 1], atol=1e-6)
    y0 = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    y1 = cv2.cvtColor(out, cv2.COLOR_RGB2GRAY)
    assert y1.std() > 1.2 * y0.std()  # contrast raised


def test_unsharp_mask_is_equation_4() -> None:
    img = _green_scene()
    gamma, sigma = 1.5, 2.0
    k = 2 * int(np.ceil(3 * sigma)) + 1
    blur = cv2.GaussianBlur(img, (k, k), sigma, borderType=cv2.BORDER_REFLECT_101)
    expected = np.clip(img + gamma * (img - blur), 0, 1)
    np.testing.assert_allclose(unsharp_mask(img, gamma=gamma, sigma=sigma), expected, atol=1e-5)
    np.testing.assert_allclose(unsharp_mask(img, gamma=0.0), img, atol=1e-6)


def test_normalized_unsharp_mask_form() -> None:
    img = _green_scene()
    sigma = 2.0
    k = 2 * int(np.ceil(3 * sigma)) + 1
    hp = img - cv2.GaussianBlur(img, (k, k), sigma, borderType=cv2.BORDER_REFLECT_101)
    lo, hi = hp.reshape(-1, 3).min(0), hp.reshape(-1, 3).max(0)
    expected = (img + (hp - lo) / (hi - lo)) / 2
    np.testing.assert_allclose(normalized_unsharp_mask(img, sigma=sigma), expected, atol=1e-5)
    flat = np.full((5, 5, 3), 0.4, np.float32)
    np.testing.assert_allclose(normalized_unsharp_mask(flat), 0.45, atol=1e-6)


# ---------------------------------------------------------------- weights
def test_weight_maps_against_definitions() -> None:
    img = _green_scene(20, 24)
    y = img @ np.array([0.299, 0.587, 0.114], np.float32)
    sat = np.sqrt(((img - y[..., None]) ** 2).mean(axis=2))
    np.testing.assert_allclose(saturation_weight(img), sat, atol=1e-5)
    pad = np.pad(y, 1, mode="reflect")
    lap = pad[:-2, 1:-1] + pad[2:, 1:-1] + pad[1:-1, :-2] + pad[1:-1, 2:] - 4 * y
    np.testing.assert_allclose(laplacian_contrast_weight(img), np.abs(lap), atol=1e-5)
    sal = saliency_weight(img)
    assert sal.shape == y.shape and sal.min() >= 0 and sal.max() == pytest.approx(1.0)
    assert np.all(saliency_weight(np.full((6, 6, 3), 0.3, np.float32)) == 0)


@settings(max_examples=60, deadline=None)
@given(
    h=st.integers(1, 40), w=st.integers(1, 40), seed=st.integers(0, 2**16),
    saliency=st.booleans(), reg=st.sampled_from([0.0, 0.1, 1.0]),
)
def test_weights_sum_to_one(h: int, w: int, seed: int, saliency: bool, reg: float) -> None:
    rng = np.random.default_rng(seed)
    a = rng.random((h, w, 3), dtype=np.float32)
    b = rng.random((h, w, 3), dtype=np.float32)
    ws = fusion_weights([a, b], saliency=saliency, regularization=reg)
    assert all(x.shape == (h, w) and x.dtype == np.float32 for x in ws)
    np.testing.assert_allclose(ws[0] + ws[1], 1.0, atol=1e-6)
    assert all(np.all(x >= -1e-7) for x in ws)
    three = fusion_weights([a, b, a], regularization=reg)
    np.testing.assert_allclose(sum(three), 1.0, atol=1e-5)


# ---------------------------------------------------------------- pyramids and fusion
@settings(max_examples=60, deadline=None)
@given(h=st.integers(1, 70), w=st.integers(1, 70), levels=st.integers(1, 8),
       seed=st.integers(0, 2**16))
def test_laplacian_pyramid_roundtrip(h: int, w: int, levels: int, seed: int) -> None:
    img = np.random.default_rng(seed).random((h, w, 3), dtype=np.float32)
    lp = laplacian_pyramid(img, levels=levels)
    assert len(lp) == effective_levels(img.shape, levels)
    np.testing.assert_allclose(collapse_pyramid(lp), img, atol=1e-5)
    gp = gaussian_pyramid(img[..., 0].copy(), levels=levels)
    assert [g.shape[:2] for g in gp] == [x.shape[:2] for x in lp]


@settings(max_examples=60, deadline=None)
@given(h=st.integers(1, 60), w=st.integers(1, 60), levels=st.integers(1, 7),
       seed=st.integers(0, 2**16))
def test_two_input_shortcut_equals_general_fusion(h: int, w: int, levels: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    a = rng.random((h, w, 3), dtype=np.float32)
    b = rng.random((h, w, 3), dtype=np.float32)
    w1, w2 = fusion_weights([a, b])
    general = fuse_multiscale([a, b], [w1, w2], levels=levels)
    fast = np.clip(_fuse_two_multiscale(a.copy(), b, w1.copy(), levels), 0, 1)
    np.testing.assert_allclose(fast, general, atol=2e-5)


def test_fusion_with_constant_weights_is_the_blend() -> None:
    a = _green_scene(33, 47, seed=1)
    b = _green_scene(33, 47, seed=2)
    w1 = np.full(a.shape[:2], 0.3, np.float32)
    w2 = 1 - w1
    expected = 0.3 * a + 0.7 * b
    np.testing.assert_allclose(fuse_naive([a, b], [w1, w2]), expected, atol=1e-6)
    np.testing.assert_allclose(fuse_multiscale([a, b], [w1, w2], levels=5), expected, atol=1e-5)
    # one level is the naive sum whatever the weights
    v1, v2 = fusion_weights([a, b])
    np.testing.assert_allclose(fuse_multiscale([a, b], [v1, v2], levels=1),
                               fuse_naive([a, b], [v1, v2]), atol=1e-6)


def test_multiscale_fusion_has_smaller_halo_than_naive() -> None:
    """Blending along a hard weight seam: the pyramid spreads the transition."""
    h, w = 64, 64
    dark = np.full((h, w, 3), 0.2, np.float32)
    bright = np.full((h, w, 3), 0.8, np.float32)
    w1 = np.zeros((h, w), np.float32)
    w1[:, : w // 2] = 1.0
    naive = fuse_naive([dark, bright], [w1, 1 - w1])
    multi = fuse_multiscale([dark, bright], [w1, 1 - w1], levels=6)
    step_naive = np.abs(np.diff(naive[h // 2, :, 0])).max()
    step_multi = np.abs(np.diff(multi[h // 2, :, 0])).max()
    assert step_naive == pytest.approx(0.6, abs=1e-6)
    assert step_multi < 0.5 * step_naive


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("func", "kwargs", "match"),
    [
        (compensate_color, {"alpha": -0.1}, r"alpha must be in \[0.0, 5.0\]"),
        (compensate_color, {"beta": float("nan")}, "beta must be a finite number"),
        (gray_world, {"max_gain": 0.5}, r"max_gain must be in \[1.0, 100.0\]"),
        (clahe_luminance, {"clip_limit": 101}, r"clip_limit must be in \[0.0, 100.0\]"),
        (clahe_luminance, {"tile_grid": (0, 8)}, r"clahe_tile_grid\[0\] must be an integer"),
        (clahe_luminance, {"tile_grid": "x"}, "clahe_tile_grid must be an int or a pair"),
        (unsharp_mask, {"gamma": 21}, r"gamma must be in \[0.0, 20.0\]"),
        (unsharp_mask, {"sigma": -1}, r"sigma must be in \[0.0, 100.0\]"),
    ],
)
def test_bad_parameters(func, kwargs, match) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match=match):
        func(_green_scene(8, 8), **kwargs)


def test_bad_fusion_arguments() -> None:
    a = _green_scene(8, 8)
    with pytest.raises(ValueError, match="inputs must contain at least one image"):
        fusion_weights([])
    with pytest.raises(ValueError, match=r"inputs\[1\] has shape \(8, 9, 3\)"):
        fusion_weights([a, _green_scene(8, 9)])
    with pytest.raises(ValueError, match="one map per input"):
        fuse_naive([a, a], [np.ones((8, 8), np.float32)])
    with pytest.raises(ValueError, match=r"weights\[0\] must have shape \(8, 8\)"):
        fuse_multiscale([a], [np.ones((4, 8), np.float32)])
    with pytest.raises(ValueError, match=r"weights\[0\] must be a float32"):
        fuse_naive([a], [np.ones((8, 8))])
    with pytest.raises(ValueError, match="levels must be an integer in"):
        fuse_multiscale([a], [np.ones((8, 8), np.float32)], levels=0)


# ---------------------------------------------------------------- 8-bit fast path
def _scene8(h: int = 64, w: int = 80, seed: int = 0) -> np.ndarray:
    return (_green_scene(h, w, seed) * 255).round().astype(np.uint8)


def test_u8_compensation_is_the_rounded_float_one() -> None:
    from sonoptic.optical.color import _compensate_u8

    for img in (_scene8(), _scene8()[..., ::-1].copy()):  # green cast, then red/blue cast
        for alpha, beta in ((1.8, 1.3), (2.3, 1.8), (0.0, 1.5)):
            ref = np.rint(compensate_color(img, alpha=alpha, beta=beta) * 255)
            out = _compensate_u8(img, alpha, beta)
            assert np.abs(out.astype(int) - ref.astype(int)).max() <= 1
            assert np.mean(out != ref) < 1e-3


def test_u8_clahe_and_unsharp_match_the_float_steps() -> None:
    from sonoptic.optical.contrast import _clahe_u8, _unsharp_u8

    img = _scene8(90, 120)
    f = img.astype(np.float32) / 255
    ref1 = np.rint(clahe_luminance(f, clip_limit=3.0, tile_grid=(4, 4)) * 255).astype(int)
    assert np.abs(_clahe_u8(img, 3.0, (4, 4)).astype(int) - ref1).max() <= 1
    ref2 = np.rint(unsharp_mask(f, gamma=2.0, sigma=2.0) * 255).astype(int)
    assert np.abs(_unsharp_u8(img, 2.0, 2.0).astype(int) - ref2).max() <= 1


def test_u8_weights_and_fusion_match_the_float_ones() -> None:
    from sonoptic.optical.fusion import (
        _aggregate_weight_u8,
        _fuse_two_multiscale_u8,
        _fuse_two_naive_u8,
        _normalize_pair,
    )

    a8, b8 = _scene8(seed=1), _scene8(seed=2)
    a, b = a8.astype(np.float32) / 255, b8.astype(np.float32) / 255
    w1, _ = fusion_weights([a, b])
    v1 = _normalize_pair(_aggregate_weight_u8(a8, False, "t.a").copy(),
                         _aggregate_weight_u8(b8, False, "t.b").copy(), 0.1)
    # the 8-bit path's luma is rounded: weights agree to a few hundredths
    assert np.abs(v1 - w1).max() < 0.05 and np.abs(v1 - w1).mean() < 0.005
    ref = np.rint(fuse_multiscale([a, b], [w1, 1 - w1], levels=5) * 255).astype(int)
    assert np.abs(_fuse_two_multiscale_u8(a8, b8, w1, 5).astype(int) - ref).max() <= 1
    ref = np.rint(fuse_naive([a, b], [w1, 1 - w1]) * 255).astype(int)
    assert np.abs(_fuse_two_naive_u8(a8, b8, w1).astype(int) - ref).max() <= 1


def test_u8_path_is_repeatable_across_sizes_and_threads() -> None:
    """Scratch buffers are reused between calls and threads must not share them."""
    from concurrent.futures import ThreadPoolExecutor

    from sonoptic.optical import enhance

    imgs = [_scene8(300, 260, seed=s) for s in range(3)] + [_scene8(41, 37)]
    first = [enhance(i) for i in imgs]
    again = [enhance(i) for i in reversed(imgs)][::-1]
    for x, y in zip(first, again, strict=True):
        np.testing.assert_array_equal(x, y)
    with ThreadPoolExecutor(3) as ex:
        par = list(ex.map(enhance, imgs * 2))
    for x, y in zip(first * 2, par, strict=True):
        np.testing.assert_array_equal(x, y)
    # the result is a new array, not a reused buffer
    assert not np.shares_memory(enhance(imgs[0]), enhance(imgs[0]))
