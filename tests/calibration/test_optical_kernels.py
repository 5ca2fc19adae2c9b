"""The optical corner detector's compiled and stacked paths against their plain forms."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.special import ndtr

import sonoptic.calibration.optical_corners as oc
from sonoptic.calibration import _kernels
from sonoptic.calibration.phantom import TargetModel
from sonoptic.sim import Phantom


def _band_image(sigma: float = 3.0, x0: float = 90.3, width: float = 9.6) -> np.ndarray:
    """A vertical frame band (two edges ``width`` apart) on a plate, blurred, noisy."""
    h, w = 120, 180
    xx = np.arange(w, dtype=np.float64)
    inside = np.clip(xx + 0.5 - x0, 0, 1) - np.clip(xx + 0.5 - x0 - width, 0, 1)
    row = (1 - inside)[:, None] * np.array([0.5, 0.3, 0.2]) + inside[:, None] * np.array(
        [0.1, 0.15, 0.4])
    img = np.ascontiguousarray(np.broadcast_to(row.astype(np.float32)[None], (h, w, 3)))
    img = cv2.GaussianBlur(img, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
    img = img + np.random.default_rng(3).normal(0, 0.004, img.shape)
    return np.clip(img, 0, 1).astype(np.float32)


def _random_band_problem(seed: int, n: int, n_s: int, n_g: int, *, start: float
                         ) -> tuple[np.ndarray, ...]:
    """Random profiles for the band kernels: sample positions (unit steps from about
    ``start``), windows, colours, their weighted sums of squares, band widths and offsets."""
    rng = np.random.default_rng(seed)
    s = (np.floor(rng.uniform(start, start + 4, n))[:, None] + np.arange(n_s)[None, :]) * 1.0
    j_lo = rng.integers(0, 4, n).astype(np.intp)
    j_hi = (n_s - rng.integers(0, 4, n)).astype(np.intp)
    col = rng.uniform(size=(n, n_s, 3))
    w = np.zeros((n, n_s))
    for i in range(n):
        w[i, j_lo[i]:j_hi[i]] = 1
    yy = np.einsum("ns,nsc,nsc->n", w, col, col)
    sep = rng.uniform(6, 11, n)
    u = rng.uniform(-8, -2, (n, n_g))
    return s, j_lo, j_hi, col, yy, sep, u


def _lsq_residual(x: np.ndarray, y: np.ndarray) -> float:
    """Residual sum of squares of ``y`` on the columns ``x``, with the kernels' ridge of
    1e-7 on the normal matrix."""
    lev = np.linalg.solve(x.T @ x + 1e-7 * np.eye(x.shape[1]), x.T @ y)
    return float((y * y).sum() - (lev * (x.T @ y)).sum())


def test_band_kernel_residuals_are_least_squares():
    n, n_s, n_g = 7, 30, 5
    s, j_lo, j_hi, col, yy, sep, u = _random_band_problem(0, n, n_s, n_g, start=-16)
    sigma, sharp, near = 2.5, 0.5, 6
    out = np.empty((n, n_g))
    _kernels.band_sse(s, j_lo, j_hi, col, yy, sep, u, sigma, sharp, 1.0, near, out)
    for i in range(n):
        for g in range(n_g):
            d = s[i, j_lo[i]:j_hi[i]] - u[i, g]
            x = np.stack([np.ones_like(d), ndtr(d / sigma), ndtr((d - sep[i]) / sigma),
                          ndtr(d / sharp), ndtr((d - sep[i]) / sharp)], axis=1)
            y = col[i, j_lo[i]:j_hi[i]]
            assert out[i, g] == pytest.approx(_lsq_residual(x, y), rel=1e-9, abs=1e-12)


def test_band_lattice_kernel_matches_numpy_lattice_and_exact_residuals(monkeypatch):
    rng = np.random.default_rng(2)
    n, n_s, n_g = 6, 34, 9
    s = (np.floor(rng.uniform(-18, -14, n))[:, None] + np.arange(n_s)[None, :]) * 1.0
    w = np.zeros((n, n_s))
    j_lo = rng.integers(0, 4, n).astype(np.intp)
    j_hi = (n_s - rng.integers(0, 4, n)).astype(np.intp)
    for i in range(n):
        w[i, j_lo[i]:j_hi[i]] = 1
    col = np.ascontiguousarray(rng.uniform(size=(n, n_s, 3)) * w[:, :, None])
    yy = np.einsum("ns,nsc,nsc->n", w, col, col)
    sep = rng.uniform(6, 11, n)
    u0 = rng.uniform(-12, -9, n)
    got = {}
    for flag in (True, False):
        monkeypatch.setattr(oc, "_BAND_KERNEL", flag)
        got[flag] = oc._band_lattice(s, w, col, yy, u0, n_g, sep, 2.5, 0.5, 1.0)
    np.testing.assert_allclose(got[True], got[False], rtol=1e-9, atol=1e-12)
    # the lattice is the exact residual at those offsets (the sharp steps in full there)
    exact = np.empty((n, n_g))
    _kernels.band_sse(s, j_lo, j_hi, col, yy, sep, u0[:, None] + np.arange(n_g)[None, :],
                      2.5, 0.5, 1.0, 10 * n_s, exact)
    np.testing.assert_allclose(got[True], exact, rtol=1e-9, atol=1e-12)


def test_band_kernel_checks_shapes():
    s = np.zeros((3, 10))
    idx = np.zeros(3, np.intp)
    with pytest.raises(ValueError, match="inconsistent shapes"):
        _kernels.band_sse(s, idx, idx + 10, np.zeros((3, 10, 3)), np.zeros(3), np.zeros(3),
                          np.zeros((3, 4)), 2.0, 0.5, 1.0, 6, np.empty((3, 5)))
    with pytest.raises(ValueError, match="of profile 0 outside"):
        _kernels.band_sse(s, idx, idx + 11, np.zeros((3, 10, 3)), np.zeros(3), np.zeros(3),
                          np.zeros((3, 4)), 2.0, 0.5, 1.0, 6, np.empty((3, 4)))
    with pytest.raises(ValueError, match="inconsistent shapes"):
        _kernels.band_lattice(s, idx, idx + 10, np.zeros((3, 10, 3)), np.zeros(3),
                              np.zeros(3), np.zeros(2), 2.0, 0.5, 1.0, np.empty((3, 5)))
    with pytest.raises(ValueError, match="of profile 0 outside"):
        _kernels.band_lattice(s, idx, idx + 11, np.zeros((3, 10, 3)), np.zeros(3),
                              np.zeros(3), np.zeros(3), 2.0, 0.5, 1.0, np.empty((3, 5)))


def _assert_scans_agree(got: dict, *, off_tol: float, se_rtol: float, snr_rtol: float
                        ) -> np.ndarray:
    """The compiled (``got[True]``) and NumPy (``got[False]``) band scans' offsets, their
    standard errors and SNRs agree; returns the compiled offsets."""
    off_k, se_k, snr_k = got[True]
    off_n, se_n, snr_n = got[False]
    assert np.all(np.isfinite(off_k)) and np.array_equal(np.isfinite(off_n), np.isfinite(off_k))
    assert np.abs(off_k - off_n).max() < off_tol
    np.testing.assert_allclose(se_k, se_n, rtol=se_rtol)
    np.testing.assert_allclose(snr_k, snr_n, rtol=snr_rtol)
    return np.asarray(off_k)


def test_band_fit_compiled_scan_matches_numpy_scan(monkeypatch):
    img = _band_image()
    ys = np.arange(20.0, 101.0, 8.0)
    centre = np.stack([np.full(ys.size, 88.0), ys], axis=1)
    normal = np.tile([1.0, 0.0], (ys.size, 1))
    lo, hi = np.full(ys.size, -14.0), np.full(ys.size, 25.0)
    sep = np.full(ys.size, 9.6)
    got = {}
    for flag in (True, False):
        monkeypatch.setattr(oc, "_BAND_KERNEL", flag)
        got[flag] = oc._fit_band(img, centre, normal, lo, hi, sep, sigma=3.0, along=3)
    off_k = _assert_scans_agree(got, off_tol=1e-8, se_rtol=1e-5, snr_rtol=1e-8)
    # and the band is where it was drawn (the first edge 2.3 px right of the centre)
    assert np.abs(np.median(off_k) - 2.3) < 0.1


def test_lit_band_kernel_residuals_are_least_squares():
    """The lit band model's kernel (turbid blur: seven columns, the ramp and the
    lit-slope term z Phi(z) + phi(z) at the band's middle) against explicit least
    squares."""
    n, n_s, n_g = 6, 40, 4
    s, j_lo, j_hi, col, yy, sep, u = _random_band_problem(4, n, n_s, n_g, start=-22)
    ramp = s / np.abs(s).max(axis=1, keepdims=True)
    sigma, sharp, near = 13.0, 0.5, 6
    out = np.empty((n, n_g))
    _kernels.band_sse_lit(s, j_lo, j_hi, col, yy, sep, u, ramp, sigma, sharp, 1.0, near, out)
    for i in range(n):
        for g in range(n_g):
            sl = slice(j_lo[i], j_hi[i])
            d = s[i, sl] - u[i, g]
            z = (d - 0.5 * sep[i]) / sigma
            x = np.stack([np.ones_like(d), ndtr(d / sigma), ndtr((d - sep[i]) / sigma),
                          ndtr(d / sharp), ndtr((d - sep[i]) / sharp), ramp[i, sl],
                          z * ndtr(z) + np.exp(-0.5 * z * z) / np.sqrt(2 * np.pi)], axis=1)
            y = col[i, sl]
            assert out[i, g] == pytest.approx(_lsq_residual(x, y), rel=1e-8, abs=1e-11)
    with pytest.raises(ValueError, match=r"band_sse_lit: inconsistent shapes.*ramp \(6, 39\)"):
        _kernels.band_sse_lit(s, j_lo, j_hi, col, yy, sep, u, np.ascontiguousarray(ramp[:, 1:]),
                              sigma, sharp, 1.0, near, out)


def test_lit_band_fit_compiled_scan_matches_numpy_scan(monkeypatch):
    """``_fit_band(..., ramp=True)`` (the lit model, blur >= 12 px) through the compiled
    scan gives the NumPy scan's offsets (main's code ran it in NumPy only)."""
    img = _band_image(sigma=12.0, width=9.6)
    # a lighting gradient across the band, as in turbid water
    img = np.clip(img * np.linspace(1.2, 0.8, img.shape[1], dtype=np.float32)[None, :, None],
                  0, 1).astype(np.float32)
    ys = np.arange(20.0, 101.0, 10.0)
    centre = np.stack([np.full(ys.size, 92.0), ys], axis=1)
    normal = np.tile([1.0, 0.0], (ys.size, 1))
    lo, hi = np.full(ys.size, -36.0), np.full(ys.size, 40.0)
    sep = np.full(ys.size, 9.6)
    calls = []
    real = _kernels.band_sse_lit

    def spy(*a):
        calls.append(a[0].shape)
        real(*a)

    got = {}
    for flag in (True, False):
        monkeypatch.setattr(oc, "_BAND_KERNEL", flag)
        monkeypatch.setattr(oc._kernels, "band_sse_lit", spy)
        got[flag] = oc._fit_band(img, centre, normal, lo, hi, sep, sigma=12.0, along=3,
                                 ramp=True)
        if flag:
            assert calls, "the lit scan did not run compiled"
    off_k = _assert_scans_agree(got, off_tol=1e-7, se_rtol=1e-4, snr_rtol=1e-7)
    # the band is where it was drawn (its first edge at 90.3 px, 1.7 px left of the centre)
    assert np.abs(np.median(off_k) + 1.7) < 0.5


def test_stacked_lit_fits_equal_single_fits():
    model = TargetModel(Phantom())
    pts, codes = oc._plate_points(model)
    rng = np.random.default_rng(5)
    albedo = {m.code: m.albedo_rgb for m in model.phantom.materials}
    albedo["F"] = model.phantom.frame_albedo_rgb
    base = np.array([albedo[c] for c in codes], np.float32)
    light = 1.0 - 0.4 * (pts[:, 1] - pts[:, 1].min()) / np.ptp(pts[:, 1])
    stack = np.stack([
        base * light[:, None] * 0.6 + 0.1,                                 # lit and veiled
        base[rng.permutation(len(codes))],                                 # shuffled plates
        rng.uniform(0, 1, base.shape).astype(np.float32),                  # clutter
        base * 0.5 + 0.05 + rng.normal(0, 0.01, base.shape).astype(np.float32),
    ]).astype(np.float32)
    many = oc._lit_fits(model, stack, codes, pts)
    single = np.array([oc._lit_fit(model, c, codes, pts) for c in stack])
    np.testing.assert_allclose(many, single, rtol=1e-12, atol=1e-15)
    # the scores of the one-at-a-time fit before the batching (commit 240631b), pinned
    before = [2.7069749115736322e-05, 0.7801666803028592, 0.9034344741321707,
              0.0034279445628816302]
    np.testing.assert_allclose(many, before, rtol=1e-9)
    assert many[0] < 0.05 and many[3] < 0.05 and many[1] > 0.2 and many[2] > 0.2


def test_band_kernels_refuse_bad_input_by_name():
    s, col, j = np.zeros((2, 5)), np.zeros((2, 5, 3)), np.zeros(2, np.intp)
    args = (np.zeros(2), np.zeros(2), np.zeros((2, 3)), 1.0, 0.5)
    with pytest.raises(ValueError, match=r"window \[3, 2\) of profile 0 outside its 5"):
        _kernels.band_sse(s, np.array([3, 0], np.intp), np.array([2, 5], np.intp), col,
                          *args, 1.0, 2, np.zeros((2, 3)))
    with pytest.raises(ValueError, match="step nan"):
        _kernels.band_sse(s, j, j, col, *args, float("nan"), 2, np.zeros((2, 3)))
    with pytest.raises(ValueError, match="got 0 samples"):
        _kernels.band_sse(np.zeros((2, 0)), j, j, np.zeros((2, 0, 3)), *args, 1.0, 2,
                          np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"yy 3"):
        _kernels.band_lattice(s, j, j, col, np.zeros(3), np.zeros(2), np.zeros(2), 1.0, 0.5,
                              1.0, np.zeros((2, 3)))


def test_bilinear_add_is_exact_bilinear_interpolation():
    """The sonar footprint model's texture look-up: exact bilinear interpolation (zero
    outside), where cv2.remap rounds positions to 1/32 pixel -- the model must not be
    piecewise constant in the pose."""
    rng = np.random.default_rng(3)
    img = rng.random((20, 30, 2), dtype=np.float32)
    mx = rng.uniform(-2.0, 31.0, (40, 25)).astype(np.float32)
    my = rng.uniform(-2.0, 21.0, (40, 25)).astype(np.float32)
    out = np.full((40, 25, 2), 0.5, np.float32)
    _kernels.bilinear_add(img, mx, my, out)
    x, y = mx.astype(np.float64), my.astype(np.float64)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    ref = np.full((40, 25, 2), 0.5)
    for dy in (0, 1):
        for dx in (0, 1):
            wgt = (np.where(dx, x - x0, 1 - (x - x0)) * np.where(dy, y - y0, 1 - (y - y0)))
            xi, yi = x0 + dx, y0 + dy
            ok = (xi >= 0) & (xi < 30) & (yi >= 0) & (yi < 20)
            ref[ok] += wgt[ok][:, None] * img[yi[ok], xi[ok]]
    np.testing.assert_allclose(out, ref, atol=2e-6)
    # a shift of 1/100 pixel changes the value (cv2.remap's 1/32 grid would not)
    one = np.zeros((1, 1, 2), np.float32)
    two = np.zeros((1, 1, 2), np.float32)
    _kernels.bilinear_add(img, np.array([[5.0]], np.float32), np.array([[5.0]], np.float32), one)
    _kernels.bilinear_add(img, np.array([[5.01]], np.float32), np.array([[5.0]], np.float32), two)
    assert np.all(np.abs(two - one) > 0) and np.allclose(two - one, 0.01 * (img[5, 6] - img[5, 5]),
                                                        atol=1e-6)
    with pytest.raises(ValueError, match="inconsistent shapes"):
        _kernels.bilinear_add(img, mx, my[:3], out)


def test_band_kernels_normal_cdf_is_scipys_to_rounding():
    """The band scans' piecewise-polynomial ``Phi`` (and lit-slope term) against
    ``scipy.special.ndtr`` over the whole line, the tails, the interval joints and the
    special values; the AVX2 loop (where it runs) gives the portable loop's values."""
    joints = -9.0 + 0.125 * np.arange(73)
    z = np.concatenate([np.linspace(-14.0, 14.0, 400_001), joints, -joints,
                        np.nextafter(joints, 0), np.nextafter(joints, -20),
                        np.random.default_rng(5).normal(0.0, 4.0, 100_000)])
    out = np.empty_like(z)
    _kernels.normal_cdf(z, out)
    ref = ndtr(z)
    assert np.abs(out - ref).max() <= 3e-16
    tail = (z < 0) & (z > -6)
    assert np.max(np.abs(out - ref)[tail] / ref[tail]) < 1e-11
    lit = np.empty_like(z)
    _kernels.normal_cdf(z, lit, lit=True)
    ref_lit = z * ref + np.exp(-0.5 * z * z) / np.sqrt(2 * np.pi)
    assert np.max(np.abs(lit - ref_lit) / np.maximum(1.0, np.abs(ref_lit))) <= 1e-15
    for flag in (False, True):
        a, b = np.empty_like(z), np.empty_like(z)
        _kernels.normal_cdf(z, a, lit=flag)
        _kernels.normal_cdf(z, b, lit=flag, simd=False)
        assert np.array_equal(a, b)
    special = np.array([np.nan, np.inf, -np.inf, 0.0, -0.0, 9.5, -9.5])
    got = np.empty_like(special)
    _kernels.normal_cdf(special, got)
    np.testing.assert_allclose(got, [np.nan, 1.0, 0.0, 0.5, 0.5, 1.0, 0.0], rtol=0, atol=1e-16)
    assert got[[1, 2, 5, 6]].tolist() == [1.0, 0.0, 1.0, 0.0]
    with pytest.raises(ValueError, match="normal_cdf: out has 3 values, z 7"):
        _kernels.normal_cdf(special, np.empty(3))


@pytest.mark.parametrize("lit", [False, True])
def test_band_kernels_offsets_are_independent(lit):
    """The scans evaluate four offsets at a time: an offset's residual is the one it has
    when scanned alone (bit for bit), whatever the number of offsets (1..9)."""
    rng = np.random.default_rng(6)
    n, n_s = 5, 36
    s = (np.floor(rng.uniform(-20, -16, n))[:, None] + np.arange(n_s)[None, :]) * 1.0
    j_lo = rng.integers(0, 4, n).astype(np.intp)
    j_hi = (n_s - rng.integers(0, 4, n)).astype(np.intp)
    col = rng.uniform(size=(n, n_s, 3))
    yy = np.einsum("nsc,nsc->n", col, col)
    sep = rng.uniform(6, 11, n)
    ramp = s / np.abs(s).max(axis=1, keepdims=True)

    def run(u):
        out = np.full(u.shape, np.nan)
        if lit:
            _kernels.band_sse_lit(s, j_lo, j_hi, col, yy, sep, u, ramp, 13.0, 0.5, 1.0, 6, out)
        else:
            _kernels.band_sse(s, j_lo, j_hi, col, yy, sep, u, 2.5, 0.5, 1.0, 6, out)
        return out

    for n_g in (1, 3, 4, 5, 8, 9):
        u = np.ascontiguousarray(rng.uniform(-8, -2, (n, n_g)))
        together = run(u)
        assert np.isfinite(together).all()
        for g in range(n_g):
            alone = run(np.ascontiguousarray(u[:, g:g + 1]))
            np.testing.assert_array_equal(together[:, g], alone[:, 0])


def _edges_image(edges: list[float], sigma: float, *, ramp: float = 0.0,
                 seed: int = 7) -> np.ndarray:
    """Vertical step edges at columns ``edges`` between colour bands, blurred by
    ``sigma``, lit by a left-to-right ramp of relative slope ``ramp`` per 100 px, noisy."""
    h, w = 90, 260
    xx = np.arange(w, dtype=np.float64)
    colours = np.array([[0.55, 0.35, 0.2], [0.1, 0.15, 0.4], [0.6, 0.6, 0.5],
                        [0.2, 0.4, 0.1], [0.45, 0.2, 0.3]])
    band = np.zeros(w, np.int64)
    for x0 in edges:
        band += (xx + 0.5 > x0).astype(np.int64)
    row = colours[band] * (1.0 + ramp * (xx - w / 2) / 100.0)[:, None]
    img = np.ascontiguousarray(np.broadcast_to(row.astype(np.float32)[None], (h, w, 3)))
    img = cv2.GaussianBlur(img, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
    img = img + np.random.default_rng(seed).normal(0, 0.004, img.shape)
    return np.clip(img, 0, 1).astype(np.float32)


def _step_problem(edges: list[float], n: int, *, seed: int = 8):
    """Profiles across the edges (normals along +x, centred on the first edge) with
    random windows and starts up to 1.5 px off the edges."""
    rng = np.random.default_rng(seed)
    rows = rng.uniform(15, 75, n)
    centre = np.stack([np.full(n, edges[0]) + rng.uniform(-0.5, 0.5, n), rows], axis=1)
    normal = np.tile([1.0, 0.0], (n, 1))
    rel = np.array(edges) - edges[0]
    lo = -14.0 - rng.uniform(0, 4, n) + min(0.0, rel.min())
    hi = 14.0 + rng.uniform(0, 4, n) + rel.max()
    init = rel[None, :] + rng.uniform(-1.5, 1.5, (n, len(edges)))
    return centre, normal, lo, hi, init


@pytest.mark.parametrize("edges,sigma,fixed,ramp", [
    ([120.3], 1.7, None, False),
    ([120.3], 9.0, None, True),
    ([101.1, 120.4, 137.8], 2.5, None, False),
    ([101.1, 120.4, 137.8], 6.0, 6.0, True),
])
def test_step_fit_kernel_matches_numpy_step_fit(monkeypatch, edges, sigma, fixed, ramp):
    """The compiled Levenberg-Marquardt of the step fits gives the NumPy path's offsets,
    standard errors, contrast-to-noise ratios and blurs (to rounding: the two sum and
    solve in other orders)."""
    img = _edges_image(edges, sigma, ramp=0.4 if ramp else 0.0)
    centre, normal, lo, hi, init = _step_problem(edges, 40)
    kw = dict(sigma=fixed, sigma_init=1.5 if fixed is None else fixed, along=3, ramp=ramp)
    monkeypatch.setattr(oc, "_STEP_KERNEL", False)
    ref = oc._fit_steps(img, centre, normal, lo, hi, init, **kw)
    monkeypatch.setattr(oc, "_STEP_KERNEL", True)
    got = oc._fit_steps(img, centre, normal, lo, hi, init, **kw)
    for a, b in zip(ref, got, strict=True):
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    ok = np.isfinite(ref[0])
    assert ok.sum() >= 30
    np.testing.assert_allclose(got[0][ok], ref[0][ok], rtol=0, atol=1e-8)
    for a, b in zip(ref[1:], got[1:], strict=True):
        np.testing.assert_allclose(b[ok], a[ok], rtol=1e-7)
    # and the fits found the edge (between the last pixel of one band and the first of
    # the next), relative to the profiles' centres
    true = np.ceil(edges[0] - 0.5) - 0.5 - centre[:, 0]
    err = np.abs(got[0][ok] - true[ok])
    assert err.max() < max(0.3, 0.15 * sigma)
    assert err.mean() < np.abs(init[ok, 0] - true[ok]).mean()
    if fixed is None:
        assert abs(float(np.median(got[3][ok])) - sigma) < 0.25 * sigma


def test_step_fit_kernel_levels_are_least_squares():
    """Without iterations the kernel's levels, SSE and parameters are those of linear least
    squares on the explicit design (scipy's ndtr), inside each profile's window."""
    rng = np.random.default_rng(9)
    n, n_s, k_e = 6, 40, 2
    s = np.arange(n_s, dtype=np.float64) - 20.0
    w = np.zeros((n, n_s))
    for i in range(n):
        w[i, rng.integers(0, 5):n_s - rng.integers(0, 5)] = 1.0
    col = rng.uniform(size=(n, n_s, 3))
    s_ramp = s / np.abs(s).max()
    theta = np.concatenate([rng.uniform(-6, 6, (n, k_e)), np.full((n, 1), np.log(3.0))], axis=1)
    for ramp in (False, True):
        n_lin = 1 + 2 * k_e + (1 + k_e if ramp else 0)
        th = theta.copy()
        cur, hess, lin = np.empty(n), np.full((n, k_e + 1, k_e + 1), 7.0), np.empty((n, n_lin, 3))
        _kernels.step_fits(s, w, col, s_ramp, th, cur, hess, lin, True, ramp, 0, 0.5,
                           np.log(0.7), np.log(40.0))
        np.testing.assert_array_equal(th, theta)
        assert (hess == 0).all()
        for i in range(n):
            z = (s[:, None] - theta[i, None, :k_e]) / 3.0
            cols = [np.ones(n_s), *ndtr(z).T, *ndtr((s[:, None] - theta[i, None, :k_e]) / 0.5).T]
            if ramp:
                cols += [s_ramp, *(z * ndtr(z) + np.exp(-0.5 * z * z) / np.sqrt(2 * np.pi)).T]
            x = np.stack(cols, axis=1)[w[i] > 0]
            y = col[i][w[i] > 0]
            lev = np.linalg.solve(x.T @ x + 1e-7 * np.eye(n_lin), x.T @ y)
            # (ill-conditioned: blurred and sharp steps at the same offsets)
            np.testing.assert_allclose(lin[i], lev, rtol=1e-7, atol=1e-7)
            assert cur[i] == pytest.approx(float(((y - x @ lev) ** 2).sum()), rel=1e-9)


def test_step_fit_kernel_refuses_bad_input_by_name():
    s, w, col = np.zeros(5), np.ones((2, 5)), np.zeros((2, 5, 3))
    good = dict(cur=np.zeros(2), hess=np.zeros((2, 2, 2)), lin=np.zeros((2, 3, 3)))

    def call(theta, s_=s, w_=w, col_=col, hess=good["hess"], lin=good["lin"], iters=5):
        _kernels.step_fits(s_, w_, col_, s_, theta, good["cur"], hess, lin, True, False,
                           iters, 0.5, -0.3, 3.7)

    call(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="expected 1-4 edges per profile, got 5"):
        call(np.zeros((2, 6)))
    with pytest.raises(ValueError, match=r"step_fits: inconsistent shapes.*lin \(2, 5, 3\) "
                                         r"\(expected L = 3\)"):
        call(np.zeros((2, 2)), lin=np.zeros((2, 5, 3)))
    with pytest.raises(ValueError, match=r"w \(2, 4\)"):
        call(np.zeros((2, 2)), w_=np.ones((2, 4)))
    with pytest.raises(ValueError, match="iters >= 0, got 0.5, -1"):
        call(np.zeros((2, 2)), iters=-1)


@pytest.mark.parametrize("compiled", [False, True])
def test_outline_edges_are_the_station_loops(monkeypatch, compiled):
    """The outline fit's vectorised and compiled edge searches equal the
    station-by-station loop they replaced (outermost clear rise, climbed inwards to its
    peak, parabola)."""
    monkeypatch.setattr(oc, "_OUTLINE_KERNEL", compiled)
    rng = np.random.default_rng(10)
    for trial in range(40):
        k_st, n_g = 12, int(rng.integers(3, 60))
        grad = rng.uniform(0, 1, (k_st, n_g)) ** 3
        if trial % 3 == 0:
            grad = np.round(grad, 1)  # ties between neighbours
        clear = grad > rng.uniform(0.2, 0.9)
        s = np.arange(n_g + 1) - n_g / 2.0
        base = rng.uniform(0, 100, (k_st, 2))
        n_hat = np.array([0.6, -0.8])
        want = []
        for k in range(k_st):
            above = np.nonzero(clear[k])[0]
            if above.size == 0:
                continue
            j = int(above.max())
            while j > 0 and grad[k, j - 1] >= grad[k, j]:
                j -= 1
            off = 0.0
            if 0 < j < n_g - 1:
                g0, g1, g2 = grad[k, j - 1], grad[k, j], grad[k, j + 1]
                den = g0 - 2 * g1 + g2
                off = 0.5 * (g0 - g2) / den if den < 0 else 0.0
            want.append(base[k] + (s[j] + 0.5 + off) * n_hat)
        got = oc._outline_edges(grad, clear, s, base, n_hat)
        np.testing.assert_array_equal(got, np.asarray(want).reshape(-1, 2))


def test_plate_colours_batch_equals_one_homography_at_a_time():
    model = TargetModel(Phantom())
    pts, _codes = oc._plate_points(model)
    img = np.random.default_rng(11).uniform(size=(300, 400, 3)).astype(np.float32)
    homs = [np.array([[300.0 + 9 * k, 12.0, 200.0], [-8.0, 310.0 - 5 * k, 150.0],
                      [0.02 * k, -0.01, 1.0]]) for k in range(5)]
    many = oc._plate_colours(model, img, homs, pts)
    for k, hom in enumerate(homs):
        px = oc._apply_h(hom, pts)
        rad = np.linalg.norm(oc._apply_h(hom, pts + [model.phantom.plate_size_m * 0.15, 0])
                             - px, axis=1, keepdims=True)
        offs = np.array([[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1]], dtype=np.float64)
        one = oc._sample(img, (px[None] + offs[:, None, :] * rad[None]).reshape(-1, 2))
        # (bit-identical here; a BLAS whose 3x3 products fuse multiply-adds may differ
        # in the last bit of the positions)
        np.testing.assert_allclose(many[k], one.reshape(5, -1, 3).mean(axis=0), rtol=0,
                                   atol=1e-6)
    assert oc._plate_colours(model, img, [], pts).shape == (0, pts.shape[0], 3)


@pytest.mark.parametrize("fused", [True, False])
def test_sampler_simd_loop_equals_the_portable_loop(fused):
    """Whatever OpenCV this is (the tests above need one whose remap the kernel
    reproduces): the SIMD loop gives the portable loop's colours bit for bit in both
    variants, with point counts that end in the scalar tail, positions far outside the
    image and the last pixel's corner."""
    rng = np.random.default_rng(29)
    for h, w in [(57, 83), (1, 40), (30, 1), (200, 311)]:
        img = (rng.uniform(size=(h, w, 3)) * 4.0 - 1.0).astype(np.float32)
        for n in (5003, 7, 1):
            pts = _sampler_points(rng, h, w, max(n, 8))[-n:]
            pts[: n // 3] = rng.uniform(-1e5, 1e5, (n // 3, 2)).astype(np.float32)
            a = np.empty((n, 3), np.float32)
            b = np.empty((n, 3), np.float32)
            assert _kernels.sample_points(img, pts, fused, a, True)
            assert _kernels.sample_points(img, pts, fused, b, False)
            np.testing.assert_array_equal(a.view(np.uint32), b.view(np.uint32))
            assert np.all(np.isfinite(a))


@pytest.mark.parametrize("per_profile", [False, True])
def test_profile_sampling_kernels_equal_numpy_sampling(monkeypatch, per_profile):
    """The compiled profile points and line means give the NumPy path's colours bit for
    bit (one offset row for all profiles, or one per profile)."""
    rng = np.random.default_rng(12)
    img = rng.uniform(size=(160, 220, 3)).astype(np.float32)
    n = 23
    centre = rng.uniform([30, 30], [190, 130], (n, 2))
    ang = rng.uniform(0, 2 * np.pi, n)
    normal = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    s = np.arange(-12.0, 13.0) * 0.75
    if per_profile:
        s = s[None, :] + rng.uniform(-2, 2, (n, 1))
    for along in (0, 2, 13):
        monkeypatch.setattr(oc, "_PROFILE_KERNEL", False)
        ref = oc._profile_colours(img, centre, normal, s, along)
        monkeypatch.setattr(oc, "_PROFILE_KERNEL", True)
        got = oc._profile_colours(img, centre, normal, s, along)
        assert got.shape == ref.shape == (n, 25, 3) and got.dtype == np.float64
        np.testing.assert_array_equal(got, ref)


def test_profile_sampling_kernels_refuse_bad_input_by_name():
    centre, normal = np.zeros((3, 2)), np.ones((3, 2))
    with pytest.raises(ValueError, match=r"profile_points: .*s \(2, 4\)"):
        _kernels.profile_points(centre, normal, np.zeros((2, 4)), 1,
                                np.zeros((100, 2), np.float32))
    with pytest.raises(ValueError, match=r"expected >= 36 points"):
        _kernels.profile_points(centre, normal, np.zeros((1, 4)), 1,
                                np.zeros((35, 2), np.float32))
    with pytest.raises(ValueError, match="line_means: expected >= 1 line and an output of 6"):
        _kernels.line_means(np.zeros((2, 6), np.float32), np.zeros(5))


def test_outline_kernels_equal_numpy_lines():
    """The outline fit's compiled points, profiles, gradients, medians and clear rises are
    the NumPy lines' values bit for bit (odd and even rows, ties, a NaN row)."""
    rng = np.random.default_rng(13)
    for trial in range(30):
        k_st, n_a, n_s = 12, 5, int(rng.integers(2, 90))
        col = rng.uniform(size=(k_st, n_a, n_s, 3)).astype(np.float32)
        if trial % 3 == 2:  # channels of very different levels (turbid water's colours)
            col = (col * np.array([0.02, 0.3, 0.6], np.float32)).astype(np.float32)
        if trial % 4 == 1:
            col = np.round(col * 4) / 4  # ties in the gradients and their deviations
        if trial == 2:
            col[3, 1, n_s // 2, 0] = np.nan
        grad = np.empty((k_st, n_s - 1))
        clear = np.empty((k_st, n_s - 1), np.uint8)
        _kernels.outline_gradients(np.ascontiguousarray(col, dtype=np.float32), grad, clear)
        prof = col.mean(axis=1).astype(np.float64)
        d = np.diff(prof, axis=1)
        g_ref = np.sqrt((d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]) + d[..., 2] * d[..., 2])
        with np.errstate(invalid="ignore"):
            med = np.median(g_ref, axis=1, keepdims=True)
            noise = 1.4826 * np.median(np.abs(g_ref - med), axis=1, keepdims=True) + 1e-9
            c_ref = g_ref > med + 4.0 * noise
        np.testing.assert_array_equal(grad, g_ref)
        np.testing.assert_array_equal(clear.view(np.bool_), c_ref)
    base = rng.uniform(0, 200, (12, 2))
    t_hat = np.array([0.6, 0.8])
    n_hat = np.array([0.8, -0.6])
    along, s = np.linspace(-0.4, 0.4, 5) * 7.3, np.arange(-20.0, 20.5, 1.0)
    out = np.zeros((12 * 5 * s.size, 2), np.float32)
    _kernels.outline_points(base[:, 0].copy(), base[:, 1].copy(), *t_hat, *n_hat, along, s, out)
    ref = (base[:, None, None, :] + along[None, :, None, None] * t_hat
           + s[None, None, :, None] * n_hat).reshape(-1, 2).astype(np.float32)
    np.testing.assert_array_equal(out, ref)
    with pytest.raises(ValueError, match=r"outline_gradients: .*grad \(12, 4\)"):
        _kernels.outline_gradients(np.zeros((12, 5, 6, 3), np.float32), np.zeros((12, 4)),
                                   np.zeros((12, 5), np.uint8))
    with pytest.raises(ValueError, match=r"outline_points: .*expected >= 2460"):
        _kernels.outline_points(base[:, 0].copy(), base[:, 1].copy(), *t_hat, *n_hat, along,
                                s, out[:-1])


def test_outline_fit_compiled_equals_numpy(monkeypatch):
    """A whole outline fit with the compiled station profiles gives the NumPy fit's
    outline exactly."""
    img = np.full((240, 320, 3), 0.15, np.float32)
    quad = np.array([[80.0, 60.0], [250.0, 70.0], [240.0, 200.0], [90.0, 190.0]])
    cv2.fillConvexPoly(img, np.round(quad).astype(np.int32), (0.7, 0.6, 0.5))
    img = cv2.GaussianBlur(img, (0, 0), 3.0)
    img = (img + np.random.default_rng(14).normal(0, 0.01, img.shape)).astype(np.float32)
    start = quad + np.array([[-9.0, -6.0], [7.0, -8.0], [8.0, 9.0], [-7.0, 6.0]])
    monkeypatch.setattr(oc, "_OUTLINE_KERNEL", False)
    ref = oc._fit_outline(img, start)
    monkeypatch.setattr(oc, "_OUTLINE_KERNEL", True)
    got = oc._fit_outline(img, start)
    assert ref is not None and got is not None
    np.testing.assert_array_equal(got, ref)
    assert np.abs(got - quad).max() < 3.0


def test_lit_fit_kernel_equals_numpy_lit_fits(monkeypatch):
    """The compiled alternating least squares of the lit colour model gives the NumPy
    path's scores (to rounding): lit and veiled plates, steep light (slopes clamped),
    dark sets (gains set to 0), clutter, with and without the frame points, 16 points
    per plate."""
    model = TargetModel(Phantom())
    rng = np.random.default_rng(15)
    albedo = {m.code: m.albedo_rgb for m in model.phantom.materials}
    albedo["F"] = model.phantom.frame_albedo_rgb
    for per_side, frame in ((1, True), (4, False)):
        pts, codes = oc._plate_points(model, per_side=per_side, frame=frame)
        base = np.array([albedo[c] for c in codes])
        v = (pts[:, 1] - pts[:, 1].min()) / np.ptp(pts[:, 1])
        stack = [base * (1.0 - 0.4 * v)[:, None] * 0.6 + 0.1,
                 base * (1.0 - 1.5 * v)[:, None] + 0.3 * v[:, None],       # clamped slopes
                 0.2 - 0.1 * base + rng.normal(0, 0.01, base.shape),        # negative gains
                 base[rng.permutation(len(codes))],
                 rng.uniform(0, 1, base.shape)]
        colours = np.stack(stack).astype(np.float32)
        monkeypatch.setattr(oc, "_LIT_KERNEL", False)
        ref = oc._lit_fits(model, colours, codes, pts)
        monkeypatch.setattr(oc, "_LIT_KERNEL", True)
        got = oc._lit_fits(model, colours, codes, pts)
        np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-15)
        assert got[0] < 0.05 and got[3] > 0.2 and got[4] > 0.2


def test_lit_fit_kernel_refuses_bad_input_by_name():
    y, alb, op, p = np.zeros((2, 4, 3)), np.zeros((4, 3)), np.ones(4), np.zeros((4, 2))
    with pytest.raises(ValueError, match=r"lit_fits: tidx\[2\] = 1 outside -1..0"):
        _kernels.lit_fits(y, alb, op, np.array([-1, -1, 1, 0], np.intp), 1, p, 12, 0.85,
                          np.zeros(2))
    with pytest.raises(ValueError, match=r"lit_fits: inconsistent shapes: .*p \(4, 3\)"):
        _kernels.lit_fits(y, alb, op, np.full(4, -1, np.intp), 1, np.zeros((4, 3)), 12,
                          0.85, np.zeros(2))


def test_line_inliers_kernel_equals_numpy_search(monkeypatch):
    """The compiled inlier line search picks the NumPy search's points (most inliers,
    ties by the summed distance, summed in point order by both, then the first pair)."""
    rng = np.random.default_rng(16)
    for trial in range(60):
        n = int(rng.integers(0, 30))
        t = rng.uniform(0, 50, n)
        pts = np.stack([t, 0.3 * t + 5], axis=1) + rng.normal(0, 0.8, (n, 2))
        out = rng.random(n) < 0.3
        pts[out] += rng.uniform(-20, 20, (int(out.sum()), 2))
        if trial % 5 == 0:
            pts = np.round(pts)  # ties
        if trial % 7 == 0 and n > 2:
            pts[1] = pts[0]      # a degenerate pair
        if trial % 6 == 3 and n > 3:
            # mirror-symmetric: lines of equal counts whose distances are the same
            # numbers in another order (their sums differ in the last bit by order)
            half = pts[: n // 2]
            pts = np.concatenate([half, half * np.array([-1.0, 1.0])])
        monkeypatch.setattr(oc, "_OUTLINE_KERNEL", False)
        ref = oc._line_inliers(pts, tol=2.0)
        monkeypatch.setattr(oc, "_OUTLINE_KERNEL", True)
        got = oc._line_inliers(pts, tol=2.0)
        np.testing.assert_array_equal(got, ref)
    with pytest.raises(ValueError, match="line_inliers: expected"):
        _kernels.line_inliers(np.zeros((3, 2)), 2.0, np.zeros(2, np.uint8))


def test_closed_form_outline_homographies_and_lit_ranking():
    """The lit labelling ranks outlines through closed-form four-point homographies: they
    take the frame's outer corners exactly to the rolled outline (cv2.findHomography
    stops ~3e-5 px short), and the ranking (best orientation per outline, best outline
    first) is the one through cv2.findHomography's."""
    model = TargetModel(Phantom())
    ni, nj = model.node_shape
    outer = np.array([model.node_uv(0, 0), model.node_uv(0, nj - 1),
                      model.node_uv(ni - 1, nj - 1), model.node_uv(ni - 1, 0)])
    rng = np.random.default_rng(17)
    quads = []
    for _ in range(12):
        c = rng.uniform([150, 120], [250, 180])
        r = rng.uniform(60, 90)
        ang = rng.uniform(0, 6.3) + np.arange(4) * np.pi / 2 + rng.uniform(-0.2, 0.2, 4)
        quads.append(np.stack([c[0] + r * np.cos(ang), c[1] + r * np.sin(ang)], axis=1))
    closed = oc._outer_hs_closed(model, quads)
    for q, hs in zip(quads, closed, strict=True):
        for k, h in enumerate(hs):
            assert h is not None
            np.testing.assert_allclose(oc._apply_h(h, outer), np.roll(q, -k, axis=0), atol=1e-9)
            ref = oc._outer_h(model, q, k)
            np.testing.assert_allclose(oc._apply_h(ref, outer), oc._apply_h(h, outer), atol=1e-3)
    assert oc._outer_hs_closed(model, [np.zeros((4, 2))])[0] == [None] * 4
    # a phantom image: the true outline and distorted variants, scored both ways
    hom_true = oc._outer_h(model, quads[0], 0)
    assert hom_true is not None
    img = np.full((300, 400, 3), 0.2, np.float32)
    pts, codes = oc._plate_points(model, per_side=6, reach=0.45)
    albedo = {m.code: m.albedo_rgb for m in model.phantom.materials}
    albedo["F"] = model.phantom.frame_albedo_rgb
    for p, c in zip(oc._apply_h(hom_true, pts), codes, strict=True):
        cv2.circle(img, (round(p[0]), round(p[1])), 3, albedo.get(c, (0.2, 0.2, 0.2)), -1)
    cands = [oc._order_quad(oc._apply_h(hom_true, outer))] + quads[1:]
    ranked = oc._lit_ranking(model, img, cands)
    want = []
    for i, scored in enumerate(oc._orientation_scores_many(model, img, cands, lit=True)):
        _h, score, _second = oc._best_orientation(scored)
        if np.isfinite(score):
            want.append((score, i))
    want.sort(key=lambda t: t[0])
    assert [i for _s, i, _k in ranked] == [i for _s, i in want]
    np.testing.assert_allclose([s for s, _i, _k in ranked], [s for s, _i in want], rtol=1e-3)
    assert ranked[0][1] == 0


@pytest.mark.parametrize("size", [1, 2, 3, 10, 11, 1000, 4097])
def test_median_kernel_equals_numpy_median(size):
    rng = np.random.default_rng(size)
    for a in (rng.random(size, dtype=np.float32),
              rng.integers(0, 4, size).astype(np.float32),            # ties
              (rng.random(size) ** 8).astype(np.float32) * np.float32(1e-30),  # tiny
              np.abs(rng.standard_normal(size).astype(np.float32) - np.float32(0.3))):
        assert oc._median_f32(a) == float(np.median(a))
        lo, hi = _kernels.order_stats_f32(a, (size - 1) // 2)
        s = np.sort(a)
        assert lo == s[(size - 1) // 2] and hi == s[min((size - 1) // 2 + 1, size - 1)]


def test_median_kernel_falls_back_for_negative_values():
    rng = np.random.default_rng(5)
    a = rng.standard_normal(1001).astype(np.float32)
    assert _kernels.order_stats_f32(a, 500) is None
    assert oc._median_f32(a) == float(np.median(a))
    z = np.array([0.0, -0.0, 1.0, 2.0], np.float32)
    assert _kernels.order_stats_f32(z, 1) is None
    assert oc._median_f32(z) == float(np.median(z))
    with pytest.raises(ValueError, match="rank 4 outside the 4 values"):
        _kernels.order_stats_f32(z, 4)


def test_candidates_use_the_exact_median(monkeypatch):
    img = _band_image()
    got = oc._candidates(img)
    monkeypatch.setattr(oc, "_MEDIAN_KERNEL", False)
    ref = oc._candidates(img)
    assert len(got) == len(ref) and all(np.array_equal(a, b) for a, b in zip(got, ref, strict=True))


@pytest.mark.parametrize("t", [1, 2, 3])
def test_pinv00_equals_pinv(t):
    rng = np.random.default_rng(t)
    a = rng.random((300, t, t))
    h = a @ a.transpose(0, 2, 1)
    h[0] = 0.0
    h[1] = 1e-300
    h[2] *= 1e200
    h[3] *= 1e-200
    if t == 2:
        h[4] = [[1.0, 1.0], [1.0, 1.0]]                 # singular
        h[5] = [[1.0, 1e-9], [1e-9, 1e-12]]             # ill-conditioned: pinv's own
    ref = np.linalg.pinv(h)[:, 0, 0]
    got = oc._pinv00(h)
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=0.0)
    if t == 2:
        assert got[4] == ref[4] and got[5] == ref[5]


def _remap(img: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """``cv2.remap``'s bilinear colours at ``pts`` (n, 2), as the detector calls it."""
    m = oc._sample_buffer(pts.shape[0])
    m[:pts.shape[0]] = pts
    return oc._remap_at(img, m, pts.shape[0])


def _sampler_points(rng: np.random.Generator, h: int, w: int, n: int) -> np.ndarray:
    """Positions inside, on and beyond the edges of an (h, w) image, whole and half
    pixels among them, and the last pixel's corner."""
    pts = np.stack([rng.uniform(-3.0, w + 2.0, n), rng.uniform(-3.0, h + 2.0, n)], axis=1)
    pts[: n // 8] = np.round(pts[: n // 8] * 2.0) / 2.0
    pts[-4:] = [[w - 1, h - 1], [w - 0.5, h - 0.75], [w - 1.25, h - 1.0], [-0.5, h - 1]]
    return pts.astype(np.float32)


@pytest.mark.parametrize("simd", [True, False])
def test_sampler_kernel_equals_cv2_remap(simd):
    """The compiled bilinear sampler gives cv2.remap's colours bit for bit (in the
    variant ``_remap_mode`` picked on this machine), portable loop and SIMD loop alike,
    on images down to one pixel wide or high."""
    fused = oc._remap_mode()
    if fused is None:
        pytest.skip("no variant of the compiled sampler reproduces this OpenCV's remap")
    rng = np.random.default_rng(13)
    for h, w in [(57, 83), (1, 40), (30, 1), (2, 2), (200, 311)]:
        img = (rng.uniform(size=(h, w, 3)) * 4.0 - 1.0).astype(np.float32)
        pts = _sampler_points(rng, h, w, 5003)  # not a multiple of 8: the scalar tail
        got = np.empty((pts.shape[0], 3), np.float32)
        assert _kernels.sample_points(img, pts, fused, got, simd)
        np.testing.assert_array_equal(got.view(np.uint32), _remap(img, pts).view(np.uint32))
        # the other variant is a different arithmetic (fused or separate roundings)
        other = np.empty_like(got)
        assert _kernels.sample_points(img, pts, not fused, other, simd)
        if h > 1 and w > 1:
            assert not np.array_equal(other, got)
            np.testing.assert_allclose(other, got, rtol=0, atol=1e-6)


@pytest.mark.parametrize("per_profile", [False, True])
def test_profile_colours_kernel_equals_cv2_sampling(monkeypatch, per_profile):
    """The one-pass profile kernel (points, cv2.remap's interpolation, line means) gives
    the colours of profile_points + cv2.remap + line_means bit for bit: sample counts
    below, at and past the SIMD width of 8, profiles running off the image, along 0 to
    13, the portable loop and the SIMD loop."""
    fused = oc._remap_mode()
    if fused is None:
        pytest.skip("no variant of the compiled sampler reproduces this OpenCV's remap")
    rng = np.random.default_rng(14)
    img = rng.uniform(size=(160, 220, 3)).astype(np.float32)
    n = 29
    centre = rng.uniform([-5, -5], [225, 165], (n, 2))
    centre[-1] = [219.0, 159.0]  # the last pixel
    ang = rng.uniform(0, 2 * np.pi, n)
    normal = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    for n_s in (1, 7, 8, 25):
        s = np.arange(n_s) * 0.75 - n_s * 0.375
        if per_profile:
            s = s[None, :] + rng.uniform(-2, 2, (n, 1))
        for along in (0, 1, 2, 10, 13):
            monkeypatch.setattr(oc, "_SAMPLE_KERNEL", False)
            ref = oc._profile_colours(img, centre, normal, s, along)
            monkeypatch.setattr(oc, "_SAMPLE_KERNEL", True)
            got = oc._profile_colours(img, centre, normal, s, along)
            assert got.shape == ref.shape == (n, n_s, 3) and got.dtype == np.float64
            np.testing.assert_array_equal(got, ref)
            s2 = np.ascontiguousarray(np.atleast_2d(s))
            out = np.empty(n * n_s * 3)
            assert _kernels.profile_colours(img, centre, normal, s2, along, fused, out,
                                            False)
            np.testing.assert_array_equal(out.reshape(n, n_s, 3), ref)


def test_sampler_kernels_leave_unusable_positions_to_cv2(monkeypatch):
    """A position that is not finite or beyond 1e6 px makes the kernels decline, and the
    detector's samplers then give cv2.remap's colours (whatever it makes of them)."""
    if oc._remap_mode() is None:
        pytest.skip("no variant of the compiled sampler reproduces this OpenCV's remap")
    rng = np.random.default_rng(15)
    img = rng.uniform(size=(40, 50, 3)).astype(np.float32)
    for bad in (np.nan, np.inf, 2e6, -3e6):
        pts = _sampler_points(rng, 40, 50, 100)
        pts[37, 1] = bad
        out = np.empty((100, 3), np.float32)
        assert not _kernels.sample_points(img, pts, True, out)
        ref = _remap(img, pts)
        got = oc._sample(img, pts.astype(np.float64))
        np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
        np.testing.assert_array_equal(got[np.isfinite(ref)], ref[np.isfinite(ref)])
        centre = np.array([[20.0, 20.0], [10.0, bad]])
        normal = np.array([[1.0, 0.0], [0.0, 1.0]])
        s = np.arange(-4.0, 5.0)
        prof = np.empty(2 * 9 * 3)
        assert not _kernels.profile_colours(img, centre, normal, s[None], 1, True, prof)
        got_p = oc._profile_colours(img, centre, normal, s, 1)
        monkeypatch.setattr(oc, "_SAMPLE_KERNEL", False)
        ref_p = oc._profile_colours(img, centre, normal, s, 1)
        monkeypatch.setattr(oc, "_SAMPLE_KERNEL", True)
        np.testing.assert_array_equal(got_p, ref_p)


def test_sampler_kernels_refuse_bad_input_by_name():
    img = np.zeros((4, 5, 3), np.float32)
    with pytest.raises(ValueError, match=r"sample_points: .*points \(3, 2\), output \(2, 3\)"):
        _kernels.sample_points(img, np.zeros((3, 2), np.float32), True,
                               np.zeros((2, 3), np.float32))
    with pytest.raises(ValueError, match=r"sample_points: .*image \(4, 5, 2\)"):
        _kernels.sample_points(np.zeros((4, 5, 2), np.float32), np.zeros((3, 2), np.float32),
                               True, np.zeros((3, 3), np.float32))
    with pytest.raises(ValueError, match=r"profile_colours: .*out 17 \(expected 18\)"):
        _kernels.profile_colours(img, np.zeros((2, 2)), np.ones((2, 2)), np.zeros((1, 3)), 1,
                                 True, np.zeros(17))


@pytest.mark.parametrize("k_e", [1, 2, 3, 4])
def test_step_fit_kernel_shapes_equal_the_general_loop(k_e):
    """The step kernel's copies unrolled for each shape (edges, blur free or fixed, lit
    ramp) give the general loop's offsets, blur, SSE, Gauss-Newton matrix and levels bit
    for bit."""
    rng = np.random.default_rng(16 + k_e)
    n, n_s = 12, 48
    s = np.arange(n_s, dtype=np.float64) - 24.0
    w = np.zeros((n, n_s))
    for i in range(n):
        w[i, rng.integers(0, 6):n_s - rng.integers(0, 6)] = 1.0
    s_ramp = s / np.abs(s).max()
    edges = np.sort(rng.uniform(-12, 12, (n, k_e)), axis=1)
    z = (s[None, :, None] - edges[:, None, :]) / 2.5
    col = (0.2 + (ndtr(z) * rng.uniform(-0.3, 0.3, (n, 1, k_e))).sum(axis=2))[..., None] \
        * np.array([1.0, 0.8, 0.6]) + rng.normal(0, 0.01, (n, n_s, 3))
    theta0 = np.concatenate([edges + rng.uniform(-1, 1, edges.shape),
                             np.full((n, 1), np.log(1.5))], axis=1)
    for fit_sigma in (False, True):
        for ramp in (False, True):
            n_lin = 1 + 2 * k_e + (1 + k_e if ramp else 0)
            n_th = k_e + fit_sigma
            res = []
            for special in (True, False):
                th = theta0.copy()
                cur, hess, lin = np.empty(n), np.empty((n, n_th, n_th)), np.empty((n, n_lin, 3))
                _kernels.step_fits(s, w, col, s_ramp, th, cur, hess, lin, fit_sigma, ramp, 5,
                                   0.5, np.log(0.7), np.log(40.0), special=special)
                res.append((th, cur, hess, lin))
            assert np.isfinite(res[0][1]).all()
            assert (res[0][0] != theta0).any()
            for a, b in zip(*res, strict=True):
                np.testing.assert_array_equal(a, b)


def test_edge_scan_kernel_equals_numpy_edge_offsets(monkeypatch):
    """The compiled template scan of the edge offsets gives the NumPy lines' offsets,
    contrasts and blurs bit for bit: edges of several blurs, windows of several sizes,
    profiles that see no edge (flat) or run off the image."""
    rng = np.random.default_rng(17)
    for sigma in (0.9, 2.5, 6.0):
        img = _edges_image([100.2, 131.7], sigma, ramp=0.3)
        n = 60
        centres = np.stack([rng.uniform(95, 137, n), rng.uniform(10, 80, n)], axis=1)
        centres[:5, 0] = rng.uniform(5, 20, 5)      # flat: no edge
        centres[5:8, 0] = rng.uniform(-30, -10, 3)  # off the image
        ang = rng.uniform(-0.3, 0.3, n)
        normals = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        half = rng.choice([6.0, 9.5, 14.0], n)
        monkeypatch.setattr(oc, "_EDGE_KERNEL", False)
        ref = oc._edge_offsets(img, centres, normals, half)
        ref_sig = oc._LAST_SIGMA[0].copy()
        monkeypatch.setattr(oc, "_EDGE_KERNEL", True)
        got = oc._edge_offsets(img, centres, normals, half)
        assert np.isfinite(ref[0]).sum() >= 25
        for a, b in zip((*ref, ref_sig), (*got, oc._LAST_SIGMA[0]), strict=True):
            np.testing.assert_array_equal(a, b)


def test_edge_scan_kernel_refuses_bad_input_by_name():
    n, g = 3, 5
    z = np.zeros
    args = [z((n, g)), z((1, g)), np.ones((1, g)), np.zeros(n, np.intp), np.ones(n), z(n),
            z(n), np.ones(n), np.arange(g, dtype=np.float64), 1.0, np.full(n, np.inf),
            z(n), z(n)]
    _kernels.edge_scan(*args)
    bad = list(args)
    bad[0] = z((n, 2))
    bad[1], bad[2], bad[8] = z((1, 2)), np.ones((1, 2)), np.arange(2.0)
    with pytest.raises(ValueError, match=r"edge_scan: .*sxy \(3, 2\) \(expected >= 3"):
        _kernels.edge_scan(*bad)
    bad = list(args)
    bad[3] = np.array([0, 1, 0], np.intp)
    with pytest.raises(ValueError, match="window index 1 of profile 1 outside the 1"):
        _kernels.edge_scan(*bad)


def test_outline_edges_kernel_refuses_bad_input_by_name():
    with pytest.raises(ValueError, match=r"outline_edges: .*s 3 \(expected >= 4\)"):
        _kernels.outline_edges(np.zeros((2, 4)), np.zeros((2, 4), np.uint8), np.zeros(3),
                               np.zeros((2, 2)), 1.0, 0.0, np.zeros((2, 2)))
