"""The compiled row kernels of the 8-bit enhancement pipeline, against OpenCV/numpy.

Each kernel is checked against the chain of OpenCV or numpy operations it replaces, on
odd and tiny sizes, and for splitting its rows into bands (what the two threads do).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sonoptic.optical import _kernels as K
from sonoptic.optical.contrast import _half_kernel

RNG = np.random.default_rng(7)


def _smooth_u8(h: int, w: int, ch: int = 3, *, seed: int = 0) -> np.ndarray:
    """A test image with edges and flat parts (pure noise hides border mistakes less)."""
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, (max(1, h // 6), max(1, w // 6), ch), dtype=np.uint8)
    img = cv2.resize(small, (w, h), interpolation=cv2.INTER_NEAREST).astype(int)
    img += rng.integers(-20, 21, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8).reshape(h, w, ch)


def _bands(fn, rows: int, cuts: list[int]) -> None:
    edges = [0, *cuts, rows]
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        fn(a, b)


# ---------------------------------------------------------------- unsharp (Eq. 4)
@pytest.mark.parametrize(("h", "w", "sigma", "gamma"),
                         [(1080 // 4, 1920 // 4, 3.0, 3.0), (37, 53, 2.0, 5.0),
                          (5, 7, 3.0, 1.5), (4, 40, 1.0, 3.0), (29, 4, 7.0, 2.0)])
def test_unsharp_matches_opencv_separable_filter(h: int, w: int, sigma: float,
                                                 gamma: float) -> None:
    img = _smooth_u8(h, w, seed=h * w)
    half = _half_kernel(sigma)
    k = cv2.getGaussianKernel(2 * (half.size - 1) + 1, sigma, cv2.CV_32F)
    blur = cv2.sepFilter2D(img, cv2.CV_32F, k, k, borderType=cv2.BORDER_REFLECT_101)
    ref = cv2.addWeighted(img, 1.0 + gamma, blur, -gamma, 0.0, dtype=cv2.CV_8U)
    out = np.empty_like(img)
    K.unsharp_u8(img, out, half, gamma, 0, h)
    diff = np.abs(out.astype(int) - ref)
    # only float summation order differs: a level at rounding ties, and rarely
    assert diff.max() <= 1 and (diff > 0).mean() < 0.002
    bands = np.empty_like(img)
    _bands(lambda a, b: K.unsharp_u8(img, bands, half, gamma, a, b), h, [h // 3, h // 2])
    np.testing.assert_array_equal(bands, out)


def test_unsharp_of_a_constant_image_is_the_image() -> None:
    img = np.full((9, 11, 3), (10, 128, 250), np.uint8)
    out = np.empty_like(img)
    K.unsharp_u8(img, out, _half_kernel(3.0), 4.0, 0, 9)
    np.testing.assert_array_equal(out, img)


# ---------------------------------------------------------------- weights
def _reference_weight(img: np.ndarray) -> np.ndarray:
    y = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).astype(np.float64)
    lap = cv2.Laplacian(y, cv2.CV_64F, ksize=1, borderType=cv2.BORDER_REFLECT_101)
    dev = img.astype(np.float64) - y[..., None]
    return np.abs(lap) / 255 + np.sqrt((dev**2).sum(axis=2) / 3) / 255


@pytest.mark.parametrize(("h", "w"), [(64, 97), (4, 4), (5, 130), (131, 6)])
def test_weights_match_the_formula(h: int, w: int) -> None:
    a = _smooth_u8(h, w, seed=1)
    b = _smooth_u8(h, w, seed=2)
    ya, yb = (cv2.cvtColor(x, cv2.COLOR_RGB2GRAY) for x in (a, b))
    wa = np.empty((h, w), np.float32)
    K.weight_u8(a, ya, wa, 0, h)
    ra, rb = _reference_weight(a), _reference_weight(b)
    np.testing.assert_allclose(wa, ra, rtol=1e-6, atol=1e-7)
    for reg in (0.1, 0.0):
        w1 = np.empty((h, w), np.float32)
        _bands(lambda r0, r1, reg=reg, w1=w1: K.normalized_weights_u8(
            a, ya, b, yb, reg, w1, r0, r1), h, [h // 2])
        if reg:
            ref = (ra + reg) / (ra + rb + 2 * reg)
        else:
            total = ra + rb
            ref = np.where(total > 0, ra / np.where(total > 0, total, 1), 0.5)
        np.testing.assert_allclose(w1, ref, rtol=1e-5, atol=1e-6)


def test_weights_of_equal_flat_inputs_are_halves() -> None:
    flat = np.full((8, 8, 3), 90, np.uint8)
    y = cv2.cvtColor(flat, cv2.COLOR_RGB2GRAY)
    w1 = np.empty((8, 8), np.float32)
    K.normalized_weights_u8(flat, y, flat, y, 0.0, w1, 0, 8)
    np.testing.assert_array_equal(w1, 0.5)


# ---------------------------------------------------------------- CLAHE
@settings(max_examples=120, deadline=None)
@given(h=st.integers(4, 160), w=st.integers(4, 160), tx=st.integers(1, 8),
       ty=st.integers(1, 8), clip=st.sampled_from([0.0, 0.5, 1.0, 2.0, 3.7, 20.0, 40.0]),
       kind=st.integers(0, 2), seed=st.integers(0, 2**16))
def test_clahe_is_identical_to_opencv(h: int, w: int, tx: int, ty: int, clip: float,
                                      kind: int, seed: int) -> None:
    tx, ty = min(tx, w // 2), min(ty, h // 2)
    rng = np.random.default_rng(seed)
    if kind == 0:
        y = rng.integers(0, 256, (h, w), dtype=np.uint8)
    elif kind == 1:
        y = _smooth_u8(h, w, 1, seed=seed)[..., 0].copy()
    else:  # narrow histogram: clipping and redistribution matter
        y = np.clip(rng.normal(100, 6, (h, w)), 0, 255).astype(np.uint8)
    ref = cv2.createCLAHE(clipLimit=clip, tileGridSize=(tx, ty)).apply(y)
    luts = np.empty((ty, tx, 256), np.uint8)
    _bands(lambda a, b: K.clahe_luts(y, tx, ty, clip, luts, a, b), ty, [ty // 2])
    rgb = np.repeat(y[..., None], 3, axis=2)
    out = np.empty_like(rgb)
    out_y = np.empty_like(y)
    _bands(lambda a, b: K.clahe_apply_u8(rgb, y, luts, out, out_y, a, b), h, [h // 3])
    np.testing.assert_array_equal(out[..., 0], ref)
    np.testing.assert_array_equal(out_y, ref)


def test_clahe_change_is_added_to_every_channel_with_saturation() -> None:
    img = _smooth_u8(60, 90, seed=5)
    y = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    ref_y = cv2.createCLAHE(clipLimit=20.0, tileGridSize=(2, 2)).apply(y)
    luts = np.empty((2, 2, 256), np.uint8)
    K.clahe_luts(y, 2, 2, 20.0, luts, 0, 2)
    out = np.empty_like(img)
    out_y = np.empty_like(y)
    K.clahe_apply_u8(img, y, luts, out, out_y, 0, 60)
    expected = np.clip(img.astype(int) + (ref_y.astype(int) - y)[..., None], 0, 255)
    np.testing.assert_array_equal(out, expected)
    np.testing.assert_array_equal(out_y, cv2.cvtColor(out, cv2.COLOR_RGB2GRAY))


def test_clahe_of_tiny_images_and_grids_finer_than_the_image() -> None:
    """Padding by more than the image (mirrored again and again) is OpenCV's too."""
    rng = np.random.default_rng(11)
    for h, w, tx, ty in [(1, 3, 2, 1), (1, 1, 1, 1), (2, 5, 7, 3), (3, 2, 8, 8), (9, 4, 5, 6)]:
        y = rng.integers(0, 256, (h, w), dtype=np.uint8)
        ref = cv2.createCLAHE(clipLimit=2.0, tileGridSize=(tx, ty)).apply(y)
        luts = np.empty((ty, tx, 256), np.uint8)
        K.clahe_luts(y, tx, ty, 2.0, luts, 0, ty)
        rgb = np.repeat(y[..., None], 3, axis=2)
        out = np.empty_like(rgb)
        K.clahe_apply_u8(rgb, y, luts, out, np.empty_like(y), 0, h)
        np.testing.assert_array_equal(out[..., 0], ref)
    with pytest.raises(ValueError, match="luts must have shape"):
        K.clahe_luts(y, 2, 2, 2.0, np.empty((2, 3, 256), np.uint8), 0, 2)


def test_clahe_with_a_fine_grid_in_many_bands() -> None:
    """Each band of rows reads only the tile rows around it; the seams must not show."""
    y = _smooth_u8(300, 200, 1, seed=12)[..., 0].copy()
    tx, ty = 50, 40
    ref = cv2.createCLAHE(clipLimit=3.0, tileGridSize=(tx, ty)).apply(y)
    luts = np.empty((ty, tx, 256), np.uint8)
    _bands(lambda a, b: K.clahe_luts(y, tx, ty, 3.0, luts, a, b), ty, [1, 7, 20, 39])
    rgb = np.repeat(y[..., None], 3, axis=2)
    out = np.empty_like(rgb)
    cuts = [1, 7, 8, 9, 100, 151, 299]
    _bands(lambda a, b: K.clahe_apply_u8(rgb, y, luts, out, np.empty_like(y), a, b), 300, cuts)
    np.testing.assert_array_equal(out[..., 0], ref)


# ---------------------------------------------------------------- pyramid
@pytest.mark.parametrize(("h", "w", "big_h", "big_w"),
                         [(60, 96, 120, 192), (61, 97, 121, 193), (61, 97, 122, 194),
                          (5, 7, 9, 14), (4, 4, 8, 8), (2, 3, 3, 6), (1, 3, 2, 5)])
def test_pyr_up_matches_opencv(h: int, w: int, big_h: int, big_w: int) -> None:
    src = RNG.random((3, h, w), dtype=np.float32) * 2 - 1
    ref = np.stack([cv2.pyrUp(src[c], dstsize=(big_w, big_h)) for c in range(3)])
    out = np.empty((3, big_h, big_w), np.float32)
    _bands(lambda a, b: K.pyr_up(src, out, a, b), big_h, [big_h // 2 + 1])
    # same taps; OpenCV's SIMD sums in another order (a few units in the last place)
    np.testing.assert_allclose(out, ref, rtol=0, atol=3e-7)


def test_pyr_up_rejects_sizes_that_are_not_an_expansion() -> None:
    src = np.zeros((3, 5, 5), np.float32)
    with pytest.raises(ValueError, match="does not expand"):
        K.pyr_up(src, np.zeros((3, 8, 10), np.float32), 0, 8)
    with pytest.raises(ValueError, match="row range"):
        K.pyr_up(src, np.zeros((3, 10, 10), np.float32), 0, 11)


def _up(planes: np.ndarray, h: int, w: int) -> np.ndarray:
    return np.stack([cv2.pyrUp(p, dstsize=(w, h)) for p in planes])


def test_blend_up_level_is_one_collapse_step() -> None:
    h, w = 45, 70
    g = RNG.random((3, h, w), dtype=np.float32) - 0.5
    g_next = np.stack([cv2.pyrDown(p) for p in g])
    acc_next = RNG.random(g_next.shape, dtype=np.float32) - 0.5
    wt = RNG.random((h, w), dtype=np.float32)
    ref = (g - _up(g_next, h, w)) * wt + _up(acc_next, h, w)
    out = np.empty_like(g)
    _bands(lambda a, b: K.blend_up_level(g, wt, g_next, acc_next, out, a, b), h, [20])
    np.testing.assert_allclose(out, ref, atol=1e-6)
    K.blend_up_level(g, wt, g_next, acc_next, g, 0, h)  # in place
    np.testing.assert_allclose(g, ref, atol=1e-6)


def test_diff_down_fuse_finest_and_naive() -> None:
    h, w = 33, 50
    i1, i2 = _smooth_u8(h, w, seed=3), _smooth_u8(h, w, seed=4)
    d = np.moveaxis(i1.astype(np.float32) / 255 - i2.astype(np.float32) / 255, 2, 0)
    g1 = np.empty((3, (h + 1) // 2, (w + 1) // 2), np.float32)
    _bands(lambda a, b: K.diff_down_u8(i1, i2, g1, a, b), g1.shape[1], [5])
    ref_g1 = np.stack([cv2.pyrDown(p) for p in np.ascontiguousarray(d)])
    np.testing.assert_allclose(g1, ref_g1, atol=3e-7)
    acc1 = RNG.random(g1.shape, dtype=np.float32) * 0.2 - 0.1
    wt = RNG.random((h, w), dtype=np.float32)
    fused = (d - _up(g1, h, w)) * wt + _up(acc1, h, w)
    ref = np.clip(np.rint(np.moveaxis(fused, 0, 2) * 255 + i2), 0, 255)
    out = np.empty_like(i1)
    _bands(lambda a, b: K.fuse_finest_u8(i1, i2, wt, g1, acc1, out, a, b), h, [h // 2])
    assert np.abs(out.astype(int) - ref).max() <= 1
    naive = np.empty_like(i1)
    _bands(lambda a, b: K.fuse_naive_u8(i1, i2, wt, naive, a, b), h, [h // 2])
    ref = np.clip(np.rint(np.moveaxis(d * wt, 0, 2) * 255 + i2), 0, 255)
    assert np.abs(naive.astype(int) - ref).max() <= 1


def test_compensation_kernel_is_the_rounded_formula() -> None:
    img = _smooth_u8(21, 34, seed=9)
    for k_r, k_b in ((1.2, 0.4), (-0.5, 0.0), (3.0, -2.0)):
        out = np.empty_like(img)
        _bands(lambda a, b, k_r=k_r, k_b=k_b, out=out: K.compensate_u8(
            img, out, k_r, k_b, a, b), 21, [7])
        f = img.astype(np.float64)
        exp = f.copy()
        exp[..., 0] += k_r * f[..., 1] * (255 - f[..., 0]) / 255
        exp[..., 2] += k_b * f[..., 1] * (255 - f[..., 2]) / 255
        exp = np.clip(np.rint(exp), 0, 255)
        assert np.abs(out.astype(int) - exp).max() <= 1
        np.testing.assert_array_equal(out[..., 1], img[..., 1])


def test_kernels_check_shapes_and_rows() -> None:
    img = np.zeros((6, 6, 3), np.uint8)
    y = np.zeros((6, 6), np.uint8)
    with pytest.raises(ValueError, match="dst must have shape"):
        K.unsharp_u8(img, np.zeros((6, 5, 3), np.uint8), _half_kernel(1.0), 1.0, 0, 6)
    with pytest.raises(ValueError, match="row range"):
        K.unsharp_u8(img, img.copy(), _half_kernel(1.0), 1.0, 4, 2)
    with pytest.raises(ValueError, match="luma of src"):
        K.weight_u8(img, np.zeros((5, 6), np.uint8), np.zeros((6, 6), np.float32), 0, 6)
    with pytest.raises(ValueError, match="3 channels"):
        K.weight_u8(np.zeros((6, 6, 4), np.uint8), y, np.zeros((6, 6), np.float32), 0, 6)
    with pytest.raises(ValueError, match="out must have shape"):
        K.diff_down_u8(img, img, np.zeros((3, 3, 2), np.float32), 0, 3)


# ---------------------------------------------------------------- normalized detail
@settings(max_examples=40, deadline=None)
@given(h=st.integers(1, 40), w=st.integers(1, 40), seed=st.integers(0, 2**16))
def test_band_range_and_detail_match_the_opencv_chain(h: int, w: int, seed: int) -> None:
    """The two kernels of the default's detail input against subtract / minMaxLoc /
    multiply / add / addWeighted in float32."""
    rng = np.random.default_rng(seed)
    x = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    near = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    far = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    lo, hi = K.band_range_u8(near, far, 0, h)
    band = near.astype(np.int16) - far.astype(np.int16)
    assert lo == tuple(int(v) for v in band.reshape(-1, 3).min(0))
    assert hi == tuple(int(v) for v in band.reshape(-1, 3).max(0))
    cut = h // 2
    parts = [K.band_range_u8(near, far, 0, cut), K.band_range_u8(near, far, cut, h)]
    assert tuple(min(p[0][c] for p in parts) for c in range(3)) == lo
    a = np.array([127.5 / (hi[c] - lo[c]) if hi[c] > lo[c] else 0.0 for c in range(3)],
                 np.float32)
    b = np.array([-lo[c] * a[c] if hi[c] > lo[c] else 63.75 for c in range(3)], np.float32)
    out = np.empty_like(x)
    _bands(lambda r0, r1: K.detail_u8(x, near, far, a, b, out, r0, r1), h, [cut])
    chain = cv2.add(cv2.multiply(band.astype(np.float32), tuple(float(v) for v in a) + (0.0,)),
                    tuple(float(v) for v in b) + (0.0,))
    expected = np.clip(np.rint(0.5 * x.astype(np.float32) + chain), 0, 255)
    assert np.abs(out.astype(int) - expected.astype(int)).max() <= 1  # float rounding order
    # ties of 0.5 x, summed in another order: a few per cent (one value of a tiny image)
    assert np.sum(out != expected) <= max(1, 0.05 * out.size)


def test_detail_rejects_bad_shapes() -> None:
    x = np.zeros((4, 5, 3), np.uint8)
    ab = np.zeros(3, np.float32)
    with pytest.raises(ValueError, match="far"):
        K.band_range_u8(x, np.zeros((4, 6, 3), np.uint8), 0, 4)
    with pytest.raises(ValueError, match="3 values"):
        K.detail_u8(x, x, x, np.zeros(2, np.float32), ab, x.copy(), 0, 4)
