"""Automatic optical corners of the RGB phantom, sub-pixel, labelled by id.

Method
------
1. *Find the phantom*: on a reduced copy the multichannel gradient magnitude is
   thresholded (relative to its own noise level), closed, hole-filled and every large
   blob whose outline is close to a quadrilateral is a candidate.
2. *Label it*: for each candidate and each of the four ways the quadrilateral can be
   the frame's outline, the plate centres are sampled through the homography and the
   phantom description's albedos are fitted to the observed colours (per channel
   ``observed = gain * albedo + offset`` for the opaque plates and frame, one free
   colour per transparent material). The layout has no rotational symmetry, so the
   best fit names every corner; the fit quality tells a phantom from clutter. When no
   candidate fits decisively (hazy and turbid water: the phantom's lower half darker
   and hazier), a lit and veiled model with one lighting and one veil field shared by
   the channels labels instead (:func:`_lit_fit`); in turbid water the candidates are
   completed and fitted to the frame's outer edge (:func:`_fit_outline`), and the
   orientation is decided again after step 4 through the refined grid, with a margin,
   or nothing is reported (:func:`_oriented`).
3. *Coarse homography*: the interior corners (long arms, away from the thin frame) are
   located by intersecting short edge-line fits around each of them; a homography
   through them predicts every grid line of the target.
4. *Whole-grid refinement*: along every grid line of the target (each plate edge, the
   mosaic border and the frame's outer edge), wherever two different cells flank it,
   edge-normal colour profiles are sampled (averaged over every line along the edge up to
   the next profile, in linear intensity; windows and corner gaps sized to the image's
   edge blur). Each profile is fitted by a model of blurred steps
   ``a + sum_k [b_k Phi((s - s_k) / sigma) + c_k Phi((s - s_k) / 0.5)]`` per colour
   channel (levels per channel, positions shared; the unblurred part models the
   backscatter veil that forward scattering does not blur) by variable-projection
   Gauss-Newton. Below the turbid blur (``_RAMP_ABOVE``) the view's lighting field
   (:mod:`sonoptic.calibration.optical_lighting`: one per view, from every plate's
   interior) gives each profile its lit-step terms with known coefficients, which are
   taken off its colours first (a light falling off across the phantom under the blur
   otherwise moves the constant-level edges: +0.2 % in focal length on the harbour rig).
   A profile crossing the thin frame band holds both of its edges
   (mosaic border and outer edge, 7-15 px apart), with the blur fixed at the one the
   image's single edges show and their distance at the band's width through the
   homography (:func:`_fit_band`). The grid pass is repeated through the homography of
   its own corners while that moves the target's nodes by more than a tenth of a window.
   Lens distortion curves the grid lines (straight lines fitted
   in the distorted image pulled the corners inwards, a -0.06 % scale), so the edge
   points are undistorted with the one-parameter division model (about the image
   centre) that makes all grid lines straightest. Robust, weighted parabola fits through
   all the edge points of a grid line give the line (with its covariance; the parabola
   takes up what the one-parameter model leaves); every corner is the intersection of
   its two curves, mapped back into the image, so border and frame corners inherit the
   accuracy of the whole edges. In turbid blur (from ``_TIED_FROM`` px) every grid
   line's undistorted edge points are also fitted at once by ONE homography
   (:mod:`sonoptic.calibration.optical_tied`), and a corner found by its own lines takes
   that model's node where the two agree and the node is the better determined (its
   sigma from that fit, a per-line error included); a corner far from it is dropped.
5. A corner is *found* only when both of its lines carry at least two confirmed edge
   profiles within a quarter of a plate beyond the gap the profiles keep from it
   (contrast above ``min_snr`` times the fit's noise) and it lies where the homography
   through all found corners expects it; every other corner the layout defines is
   reported in ``missing`` (or ``outside`` when it falls outside the image) -- never
   guessed.

References
----------
.. [1] R. Hartley, A. Zisserman, *Multiple View Geometry*, 2nd ed., 2003 (homographies).
.. [3] A. W. Fitzgibbon, "Simultaneous linear estimation of multiple view geometry and
   lens distortion", CVPR 2001 (division model).
.. [2] "Underwater Optical-Sonar Image Fusion Systems", Sensors 22, 2022, section 2.3.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from sonoptic.calibration import _kernels
from sonoptic.calibration.model import CalibrationError
from sonoptic.calibration.optical_lighting import fit_light_field
from sonoptic.calibration.optical_tied import fit_tied_lines
from sonoptic.calibration.phantom import TargetModel
from sonoptic.sim.scene import Phantom

__all__ = ["OpticalCorners", "detect_optical_corners"]

F64 = NDArray[np.float64]
F32 = NDArray[np.float32]


@dataclass
class OpticalCorners:
    """Corners found in one camera frame.

    Attributes
    ----------
    ids : list of str
        Corner ids (``n<r><c>``, ``f0..f3``), in the order of the rows of ``uv``.
    uv : ndarray (N, 2)
        Pixel positions (column, row; pixel centres at integers).
    sigma_px : ndarray (N,)
        One-sigma position uncertainty of each corner (pixels, per image coordinate),
        propagated from the edge-profile fits and scaled to the measured scatter
        against ground truth (about 95 % of corners within 2 sigma per coordinate),
        where the image's edge blur exceeds 5 % of a plate (hazy water) by
        ``1 + 10 (blur / plate - 0.05)``, and from an edge blur of 8 px to 12 px
        (turbid water, constant-level profiles) with the lighting gradient's bias
        ``0.4 blur**2 / plate`` added in quadrature.
    missing : list of str
        Corners of the layout inside the image that were not found.
    outside : list of str
        Corners of the layout that fall outside the image.
    homography : ndarray (3, 3) or None
        Phantom plane ``(u, v, 1)`` in metres -> pixels, fitted to the found corners.
    found : bool
        Whether the phantom itself was found.
    """

    ids: list[str]
    uv: F64
    sigma_px: F64
    missing: list[str] = field(default_factory=list)
    outside: list[str] = field(default_factory=list)
    homography: F64 | None = None
    found: bool = True
    score: float = math.nan

    def as_dict(self) -> dict[str, F64]:
        """``{id: uv}``."""
        return {i: self.uv[k] for k, i in enumerate(self.ids)}


# --------------------------------------------------------------------------- utilities
def _as_float_rgb(image: ArrayLike, linearize: float) -> F32:
    img = np.asarray(image)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise CalibrationError(f"image: expected an RGB image (H, W, 3), got shape {img.shape}")
    img = img[..., :3]
    if img.dtype == np.uint8:
        lut = ((np.arange(256, dtype=np.float32) / 255.0) ** np.float32(linearize))
        return np.asarray(cv2.LUT(np.ascontiguousarray(img), lut), dtype=np.float32)
    if not np.issubdtype(img.dtype, np.floating):
        raise CalibrationError(f"image: expected uint8 or float in [0, 1], got {img.dtype}")
    f = np.clip(np.nan_to_num(img.astype(np.float32)), 0.0, 1.0)
    return f if linearize == 1.0 else np.power(f, np.float32(linearize))


def _apply_h(h: F64, pts: F64) -> F64:
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    ph = np.empty((p.shape[0], 3))  # homogeneous coordinates (np.c_ is slow on a hot path)
    ph[:, :2] = p
    ph[:, 2] = 1.0
    q = ph @ h.T
    return q[:, :2] / q[:, 2:3]


def _order_quad(quad: F64) -> F64:
    """Quadrilateral vertices clockwise in image coordinates (y down), from any start."""
    c = quad.mean(axis=0)
    ang = np.arctan2(quad[:, 1] - c[1], quad[:, 0] - c[0])
    return quad[np.argsort(ang)]


def _hull_quad(hull: NDArray[Any]) -> F64 | None:
    """The quadrilateral a convex hull simplifies to (Douglas-Peucker at growing
    tolerances, 2-10 % of its perimeter), or None when it does not become one."""
    peri = cv2.arcLength(hull, True)
    for eps in (0.02, 0.04, 0.06, 0.08, 0.1):
        ap = cv2.approxPolyDP(hull, eps * peri, True)
        if len(ap) == 4:
            return np.asarray(ap.reshape(4, 2), dtype=np.float64)
        if len(ap) < 4:
            return None
    return None


def _median_f32(a: F32) -> float:
    """``float(numpy.median(a))`` of a float32 array: for non-negative values from the
    two middle order statistics (:func:`_kernels.order_stats_f32`, a radix select;
    ``numpy.median`` partitions, several times slower), their mean in float32 as
    ``numpy.median`` forms it; otherwise ``numpy.median`` itself."""
    v = np.ascontiguousarray(a, dtype=np.float32).reshape(-1)
    n = v.size
    got = _kernels.order_stats_f32(v, (n - 1) // 2) if _MEDIAN_KERNEL and n else None
    if got is None:
        return float(np.median(a))
    lo, hi = np.float32(got[0]), np.float32(got[1])
    return float(lo) if n % 2 else float((lo + hi) / np.float32(2))


def _candidates(img: F32, *, max_side: int = 480) -> list[F64]:
    """Quadrilateral outlines (full-resolution pixels) of phantom-like blobs."""
    h, w = img.shape[:2]
    s = min(1.0, max_side / max(h, w))
    small = cv2.resize(img, (max(8, round(w * s)), max(8, round(h * s))),
                       interpolation=cv2.INTER_AREA) if s < 1 else img
    small = cv2.GaussianBlur(small, (0, 0), 1.0)
    mag2 = np.zeros(small.shape[:2], np.float32)
    for ch in range(3):
        gx = cv2.Sobel(small[..., ch], cv2.CV_32F, 1, 0, ksize=3)
        gy = cv2.Sobel(small[..., ch], cv2.CV_32F, 0, 1, ksize=3)
        mag2 += gx * gx + gy * gy
    mag = np.sqrt(mag2)
    med = _median_f32(mag)
    mad = _median_f32(np.abs(mag - med)) + 1e-9
    out: list[F64] = []
    seen_area: list[float] = []
    floor = 0.25 * float(np.percentile(mag, 99.5))
    for k in (12.0, 6.0, 24.0):
        thr = max(med + k * mad, floor)
        bw = (mag > thr).astype(np.uint8)
        bw = np.asarray(cv2.morphologyEx(bw, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8)),
                        np.uint8)
        n, lab, stats, _ = cv2.connectedComponentsWithStats(bw, connectivity=8)
        order = np.argsort(-stats[1:, cv2.CC_STAT_AREA]) + 1
        for lbl in order[:6]:
            if stats[lbl, cv2.CC_STAT_AREA] < 40:
                break
            # the component within its bounding box and a 1 px margin (the same
            # contour, shifted back by findContours' offset; no full-image mask)
            bx, by = int(stats[lbl, cv2.CC_STAT_LEFT]), int(stats[lbl, cv2.CC_STAT_TOP])
            cx0, cy0 = max(bx - 1, 0), max(by - 1, 0)
            cx1 = min(bx + int(stats[lbl, cv2.CC_STAT_WIDTH]) + 1, lab.shape[1])
            cy1 = min(by + int(stats[lbl, cv2.CC_STAT_HEIGHT]) + 1, lab.shape[0])
            comp = (lab[cy0:cy1, cx0:cx1] == lbl).astype(np.uint8)
            cnts, _ = cv2.findContours(comp, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE,
                                       offset=(cx0, cy0))
            cnt = max(cnts, key=cv2.contourArea)
            hull = cv2.convexHull(cnt)
            area = cv2.contourArea(hull)
            if area < 200:
                continue
            quad = _hull_quad(hull)
            if quad is None or not cv2.isContourConvex(quad.astype(np.float32)):
                continue
            qa = cv2.contourArea(quad.astype(np.float32))
            if qa < 0.7 * area or any(abs(qa - a) < 0.02 * qa for a in seen_area):
                continue
            seen_area.append(qa)
            # the blob's outline is the frame's outer edge blurred by the gradient kernel
            out.append(_order_quad((quad + 0.5) / s - 0.5))
    return out


def _sample(img: F32, pts: F64) -> F32:
    """Bilinear colours at ``pts`` (N, 2) (column, row)."""
    p = pts.reshape(-1, 2)
    m = _sample_buffer(p.shape[0])
    m[:p.shape[0]] = p
    return _sample_at(img, m, p.shape[0])


def _sample_buffer(n: int) -> F32:
    """Map buffer (rows * 1024, 2) for ``n`` points, the tail beyond them zero."""
    rows = -(-n // 1024) if n else 1
    m = np.empty((rows * 1024, 2), np.float32)
    m[n:] = 0.0
    return m


def _sample_at(img: F32, m: F32, n: int) -> F32:
    """Bilinear colours at the first ``n`` points of a :func:`_sample_buffer`."""
    fused = _remap_mode() if _SAMPLE_KERNEL else None
    if fused is not None and _kernel_image(img):
        # cv2.remap's arithmetic compiled, only the n points (no map rows, no threads)
        got = np.empty((n, 3), np.float32)
        if _kernels.sample_points(img, m[:n], fused, got):
            return got
    return _remap_at(img, m, n)


def _kernel_image(img: F32) -> bool:
    """Whether the compiled samplers take ``img`` (C-contiguous float32, 3 channels)."""
    return bool(img.dtype == np.float32 and img.ndim == 3 and img.shape[2] == 3
                and img.shape[0] > 0 and img.shape[1] > 0 and img.flags.c_contiguous)


@lru_cache(maxsize=1)
def _remap_mode() -> bool | None:
    """The variant of the compiled bilinear sampler that gives ``cv2.remap``'s colours
    on this machine (True: OpenCV interpolates by fused multiply-adds, its AVX2 loops;
    False: by products and sums), or None when neither does (then ``cv2.remap`` is
    used). Decided once per process (a later ``cv2.setUseOptimized`` is not seen) on
    random colours at random positions, inside, on and beyond the image's edges, far
    outside it (to 5e5 px, which the kernel still takes) and on whole and half pixels,
    with a point count that is not a multiple of the SIMD width (its scalar tail)."""
    rng = np.random.default_rng(20261217)
    img = rng.random((37, 53, 3), dtype=np.float32) * np.float32(3.0) - np.float32(1.0)
    n = 8 * 1024 - 3
    m = _sample_buffer(n)
    m[:, 0] = rng.uniform(-3.0, 56.0, m.shape[0])
    m[:, 1] = rng.uniform(-3.0, 40.0, m.shape[0])
    m[:512] = np.round(m[:512] * 2.0) / 2.0
    m[512:576] = rng.uniform(-5e5, 5e5, (64, 2))
    m[576:640] = rng.uniform(-1e3, 1e3, (64, 2))
    ref = _remap_at(img, m, n)
    for fused in (True, False):
        got = np.empty((n, 3), np.float32)
        if (_kernels.sample_points(img, m[:n], fused, got)
                and np.array_equal(got.view(np.uint32), ref.view(np.uint32))):
            return fused
    return None


def _remap_at(img: F32, m: F32, n: int) -> F32:
    """:func:`_sample_at` by ``cv2.remap`` (the map's rows of 1024 points)."""
    rows, cols = m.shape[0] // 1024, 1024
    m3 = m.reshape(rows, cols, 2)
    # one two-channel map (no copies of its strided halves)
    out = cv2.remap(img, m3, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return np.asarray(out, dtype=np.float32).reshape(-1, 3)[:n]


def _colour_fit(model: TargetModel, colours: F32, codes: list[str]) -> float:
    """Unexplained fraction of the colour variance under the albedo model (0 best)."""
    ph = model.phantom
    trans = {m.code for m in ph.materials if m.transmittance > 0.5}
    albedo: dict[str, tuple[float, float, float]] = {m.code: m.albedo_rgb for m in ph.materials}
    albedo["F"] = ph.frame_albedo_rgb
    total = float(((colours - colours.mean(axis=0)) ** 2).sum()) + 1e-12
    rss = 0.0
    opaque = [k for k, c in enumerate(codes) if c not in trans]
    for code in trans:
        idx = [k for k, c in enumerate(codes) if c == code]
        if idx:
            x = colours[idx]
            rss += float(((x - x.mean(axis=0)) ** 2).sum())
    if opaque:
        a = np.array([albedo[codes[k]] for k in opaque], dtype=np.float64)
        y = colours[opaque].astype(np.float64)
        for ch in range(3):
            x = np.asarray(a[:, ch], dtype=np.float64)
            xm, ym = x.mean(), y[:, ch].mean()
            var = float(((x - xm) ** 2).sum())
            gain = float(((x - xm) * (y[:, ch] - ym)).sum() / var) if var > 0 else 0.0
            gain = max(gain, 0.0)
            rss += float(((y[:, ch] - ym - gain * (x - xm)) ** 2).sum())
    return rss / total


def _lit_fit(model: TargetModel, colours: F32, codes: list[str], uv: F64, *,
             iters: int = 12, max_slope: float = 0.85) -> float:
    """Unexplained fraction of the colour variance under a lit, veiled albedo model.

    Per channel ``c``: ``observed = gain_c * albedo_c * L(u, v) + veil_c * V(u, v)`` for
    the opaque plates and the frame, ``colour_c * V(u, v)`` for a transparent material,
    with ONE lighting field ``L = 1 + l . (u, v)`` and ONE veil field
    ``V = 1 + m . (u, v)`` shared by all channels (plane coordinates in half frame
    sizes; each field kept above ``1 - max_slope`` on the target). Light falling off
    across the phantom (lit from above) and a veil growing towards the surface then
    change every channel alike, so they cannot turn one plate colour into another.
    Alternating least squares: the per-channel levels with the fields fixed, then the
    four field slopes with the levels fixed.
    """
    return float(_lit_fits(model, np.asarray(colours)[None], codes, uv, iters=iters,
                           max_slope=max_slope)[0])


def _lit_fits(model: TargetModel, colours: F32, codes: list[str], uv: F64, *,
              iters: int = 12, max_slope: float = 0.85) -> F64:
    """:func:`_lit_fit` of a stack of colour sets (B, n, 3) sampled at the same plane
    points ``uv`` (n, 2) of the same cells ``codes``: (B,) scores, each fit stopping
    where it would alone."""
    ph = model.phantom
    trans_codes = sorted({m.code for m in ph.materials if m.transmittance > 0.5})
    albedo: dict[str, tuple[float, float, float]] = {m.code: m.albedo_rgb for m in ph.materials}
    albedo["F"] = ph.frame_albedo_rgb
    y = np.asarray(colours, np.float64)                               # (B, n, 3)
    n_b, n = y.shape[:2]
    total = ((y - y.mean(axis=1, keepdims=True)) ** 2).reshape(n_b, -1).sum(axis=1) + 1e-12
    p = np.asarray(uv, np.float64) / (0.5 * ph.frame_size_m)
    nb = p.shape[1]
    trans = np.array([c in trans_codes for c in codes])
    tidx = np.array([trans_codes.index(c) if t else 0 for c, t in zip(codes, trans, strict=True)])
    nt = len(trans_codes)
    a = np.array([albedo[c] if not t else (0.0, 0.0, 0.0)
                  for c, t in zip(codes, trans, strict=True)], np.float64)  # (n, 3)
    onehot = np.zeros((n, nt))
    if nt:
        onehot[np.arange(n)[trans], tidx[trans]] = 1.0
    op = (~trans).astype(np.float64)
    if _LIT_KERNEL and nb == 2 and nt <= 8:
        # the same alternating least squares compiled, fit by fit (_kernels.lit_fits)
        rss = np.empty(n_b)
        _kernels.lit_fits(np.ascontiguousarray(y), np.ascontiguousarray(a), op,
                          np.where(trans, tidx, -1).astype(np.intp), nt,
                          np.ascontiguousarray(p), iters, max_slope, rss)
        return np.asarray(rss / total, dtype=np.float64)
    l_s = np.zeros((n_b, nb))
    m_s = np.zeros((n_b, nb))
    rss = np.full(n_b, math.inf)
    q = 2 + nt
    ridge = 1e-12 * np.eye(q)
    yt = np.swapaxes(y, 1, 2)                                         # (B, 3, n)
    idx = np.arange(n_b)  # the fits still iterating
    for _ in range(iters):
        m_a = idx.size
        ya, yta = y[idx], yt[idx]
        lf = 1.0 + l_s[idx] @ p.T                                     # (B', n)
        vf = 1.0 + m_s[idx] @ p.T
        x = np.empty((m_a, 3, n, q))
        x[..., 0] = a.T[None] * lf[:, None, :]
        x[..., 1] = (vf * op)[:, None, :]
        x[..., 2:] = (onehot[None] * vf[:, :, None])[:, None]
        xtx = np.einsum("bcnq,bcnr->bcqr", x, x) + ridge
        xty = np.einsum("bcnq,bcn->bcq", x, yta)
        lev = np.linalg.solve(xtx, xty[..., None])[..., 0]           # (B', 3, q)
        bi, ci = np.nonzero(lev[..., 0] < 0)  # no light reflected: the veil alone
        if bi.size:
            lev[bi, ci, 0] = 0.0
            lev[bi, ci, 1:] = np.linalg.solve(xtx[bi, ci, 1:, 1:], xty[bi, ci, 1:, None])[..., 0]
        res_ = yta - np.einsum("bcnq,bcq->bcn", x, lev)
        rss_new = (res_ ** 2).reshape(m_a, -1).sum(axis=1)
        done = rss_new > rss[idx] * (1.0 - 1e-4)
        rss[idx] = np.minimum(rss[idx], rss_new)
        go = ~done
        if not go.any():
            break
        idx, lev, ya = idx[go], lev[go], ya[go]
        m_a = idx.size
        # the field slopes with the levels fixed: y - base = (gain a) (l.p) + (veil) (m.p)
        gl = a[None] * lev[:, None, :, 0]                             # (B', n, 3)
        vl = (op[None, :, None] * lev[:, None, :, 1]
              + np.einsum("nt,bct->bnc", onehot, lev[:, :, 2:]))     # (B', n, 3)
        base = gl + vl
        r = np.swapaxes(ya - base, 1, 2).reshape(m_a, -1)              # (B', 3n)
        dm = np.empty((m_a, 3 * n, 2 * nb))
        for k in range(nb):
            dm[:, :, k] = np.swapaxes(gl * p[None, :, k:k + 1], 1, 2).reshape(m_a, -1)
            dm[:, :, nb + k] = np.swapaxes(vl * p[None, :, k:k + 1], 1, 2).reshape(m_a, -1)
        dmt = np.swapaxes(dm, 1, 2)
        sl = np.linalg.solve(dmt @ dm + 1e-12 * np.eye(2 * nb), (dmt @ r[..., None]))[..., 0]
        for s_, out in ((sl[:, :nb], l_s), (sl[:, nb:], m_s)):
            tot = np.abs(s_).sum(axis=1)
            out[idx] = s_ * np.where(tot > max_slope, max_slope / np.maximum(tot, 1e-300),
                                     1.0)[:, None]
    return np.asarray(rss / total, dtype=np.float64)


def _plate_samples(model: TargetModel, img: F32, hom: F64, *, per_side: int = 1,
                   reach: float = 0.25, frame: bool = True) -> tuple[F32, list[str], F64]:
    """Colours sampled through ``hom`` (plane -> pixels) inside every plate (and the
    middle of every frame side when ``frame``): ``per_side`` x ``per_side`` points per
    plate spread over +-``reach`` plate from its centre (one: the centre), each the
    mean of five points a sixth of that plate apart in the image. Returns the colours,
    the cell codes and the plane coordinates of the points."""
    pts, codes = _plate_points(model, per_side=per_side, reach=reach, frame=frame)
    return _plate_colours(model, img, [hom], pts)[0], codes, pts


def _plate_points(model: TargetModel, *, per_side: int = 1, reach: float = 0.25,
                  frame: bool = True) -> tuple[F64, list[str]]:
    """The plane points and cell codes :func:`_plate_samples` samples."""
    pts, codes = model.plate_centres()
    if not frame:
        keep = [k for k, c in enumerate(codes) if c != "F"]
        pts, codes = pts[keep], [codes[k] for k in keep]
    if per_side > 1:
        t = np.linspace(-reach, reach, per_side) * model.phantom.plate_size_m
        d = np.stack(np.meshgrid(t, t), axis=-1).reshape(-1, 2)
        pts = (pts[:, None, :] + d[None]).reshape(-1, 2)
        codes = [c for c in codes for _ in range(d.shape[0])]
    return pts, codes


def _plate_colours(model: TargetModel, img: F32, homs: list[F64], pts: F64) -> F32:
    """The colours (H, P, 3) of :func:`_plate_samples` at the plane points ``pts`` through
    each of the homographies ``homs``, in one sampling call."""
    if not homs:
        return np.zeros((0, pts.shape[0], 3), np.float32)
    offs = np.array([[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1]], dtype=np.float64)
    h = np.asarray(homs, dtype=np.float64)                             # (H, 3, 3)
    # both point sets through every homography at once (the products of _apply_h)
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    ph = np.empty((2, p.shape[0], 3))
    ph[0, :, :2] = p
    ph[1, :, :2] = p + [model.phantom.plate_size_m * 0.15, 0]
    ph[:, :, 2] = 1.0
    q = ph[None] @ np.swapaxes(h, 1, 2)[:, None]                       # (H, 2, P, 3)
    uv = q[..., :2] / q[..., 2:3]
    px = uv[:, 0]
    rad = np.linalg.norm(uv[:, 1] - px, axis=2, keepdims=True)         # (H, P, 1)
    at = px[:, None] + offs[None, :, None, :] * rad[:, None]           # (H, 5, P, 2)
    samples = _sample(img, at.reshape(-1, 2))
    return np.asarray(samples.reshape(len(homs), 5, -1, 3).mean(axis=1), dtype=np.float32)


def _outer_h(model: TargetModel, quad: F64, k: int) -> F64 | None:
    """Plane -> pixel homography taking the frame's outer corners to ``quad`` rolled by
    ``k`` (one of the four ways the outline can be the frame)."""
    ni, nj = model.node_shape
    outer = np.array([model.node_uv(0, 0), model.node_uv(0, nj - 1),
                      model.node_uv(ni - 1, nj - 1), model.node_uv(ni - 1, 0)])
    hom_raw, _ = cv2.findHomography(outer, np.asarray(quad)[[(i + k) % 4 for i in range(4)]])
    return None if hom_raw is None else np.asarray(hom_raw, dtype=np.float64)


def _outer_hs(model: TargetModel, quads: list[F64]) -> list[list[F64 | None]]:
    """:func:`_outer_h` of every quadrilateral and roll (``cv2.findHomography`` of
    each; its four-point fits stop about 3e-5 px short of exact, and the grid passes
    carry that on, so no closed form replaces it)."""
    ni, nj = model.node_shape
    outer = np.array([model.node_uv(0, 0), model.node_uv(0, nj - 1),
                      model.node_uv(ni - 1, nj - 1), model.node_uv(ni - 1, 0)])
    rolls = [np.array([(i + k) % 4 for i in range(4)]) for k in range(4)]
    out: list[list[F64 | None]] = []
    for quad in quads:
        q = np.asarray(quad)
        hs: list[F64 | None] = []
        for r in rolls:
            hom_raw, _ = cv2.findHomography(outer, q[r])
            hs.append(None if hom_raw is None else np.asarray(hom_raw, dtype=np.float64))
        out.append(hs)
    return out


def _square_to_quads(quads: F64) -> F64:
    """Homographies (N, 3, 3) taking the unit square's corners (0, 0), (1, 0), (1, 1),
    (0, 1) to the quadrilaterals ``quads`` (N, 4, 2), in closed form (Heckbert's
    projective mapping); a degenerate quadrilateral gives non-finite entries."""
    x, y = quads[:, :, 0], quads[:, :, 1]
    sx = x[:, 0] - x[:, 1] + x[:, 2] - x[:, 3]
    sy = y[:, 0] - y[:, 1] + y[:, 2] - y[:, 3]
    dx1, dx2 = x[:, 1] - x[:, 2], x[:, 3] - x[:, 2]
    dy1, dy2 = y[:, 1] - y[:, 2], y[:, 3] - y[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        den = dx1 * dy2 - dx2 * dy1
        g = (sx * dy2 - dx2 * sy) / den
        h = (dx1 * sy - sx * dy1) / den
    out = np.empty((quads.shape[0], 3, 3))
    out[:, 0, 0] = x[:, 1] - x[:, 0] + g * x[:, 1]
    out[:, 0, 1] = x[:, 3] - x[:, 0] + h * x[:, 3]
    out[:, 0, 2] = x[:, 0]
    out[:, 1, 0] = y[:, 1] - y[:, 0] + g * y[:, 1]
    out[:, 1, 1] = y[:, 3] - y[:, 0] + h * y[:, 3]
    out[:, 1, 2] = y[:, 0]
    out[:, 2, 0] = g
    out[:, 2, 1] = h
    out[:, 2, 2] = 1.0
    return out


def _outer_hs_closed(model: TargetModel, quads: list[F64]) -> list[list[F64 | None]]:
    """:func:`_outer_hs` in closed form, in one batch: the exact four-point homographies
    (the square-to-outline mapping after the inverse of the square-to-frame one, scaled
    to a last entry of 1; None where degenerate). They differ from
    ``cv2.findHomography``'s by its shortfall (~3e-5 px at the corners): good for
    ranking outlines, not for the outline that is used (:func:`_lit_ranking`)."""
    if not quads:
        return []
    ni, nj = model.node_shape
    outer = np.array([model.node_uv(0, 0), model.node_uv(0, nj - 1),
                      model.node_uv(ni - 1, nj - 1), model.node_uv(ni - 1, 0)])
    q = np.asarray(quads, dtype=np.float64).reshape(-1, 4, 2)
    rolled = np.stack([np.roll(q, -k, axis=1) for k in range(4)], axis=1)  # (N, 4, 4, 2)
    hom = _square_to_quads(rolled.reshape(-1, 4, 2)) @ np.linalg.inv(
        _square_to_quads(outer[None])[0])
    with np.errstate(divide="ignore", invalid="ignore"):
        hom = hom / hom[:, 2:3, 2:3]
    ok = [bool(np.isfinite(h).all()) for h in hom]
    homs = [h if good else None for h, good in zip(hom, ok, strict=True)]
    return [homs[4 * i:4 * i + 4] for i in range(q.shape[0])]


def _lit_ranking(model: TargetModel, img: F32, quads: list[F64]
                 ) -> list[tuple[float, int, int]]:
    """The lit labelling's ranking of outlines: for each quadrilateral its best
    orientation's :func:`_lit_fit` score (as :func:`_best_orientation` of
    :func:`_orientation_scores_many`, ``lit``), as ``(score, quad index, roll)``, the
    finite ones, best first (stable). The scores come through the closed-form
    homographies (:func:`_outer_hs_closed`: 4 x ~270 ``cv2.findHomography`` calls per
    turbid frame saved); the caller takes the homographies it uses, and the score it
    reports, from :func:`_outer_h`."""
    homs = _outer_hs_closed(model, quads)
    flat = [(i, k, h) for i, hs in enumerate(homs) for k, h in enumerate(hs) if h is not None]
    if not flat:
        return []
    pts, codes = _plate_points(model)
    scores = _lit_fits(model, _plate_colours(model, img, [h for _i, _k, h in flat], pts),
                       codes, pts).tolist()
    best: dict[int, tuple[float, int]] = {}
    for (i, k, _h), sc in zip(flat, scores, strict=True):
        if i not in best or sc < best[i][0]:
            best[i] = (sc, k)
    out = [(sc, i, k) for i, (sc, k) in sorted(best.items()) if math.isfinite(sc)]
    out.sort(key=lambda t: t[0])
    return out


def _orientation_scores(model: TargetModel, img: F32, quad: F64, *, lit: bool = False
                        ) -> list[tuple[float, F64]]:
    """``(score, homography)`` for each of the four ways ``quad`` can be the frame's
    outline (:func:`_colour_fit`, or :func:`_lit_fit` when ``lit``)."""
    return _orientation_scores_many(model, img, [quad], lit=lit)[0]


def _orientation_scores_many(model: TargetModel, img: F32, quads: list[F64], *,
                             lit: bool = False) -> list[list[tuple[float, F64]]]:
    """:func:`_orientation_scores` of every quadrilateral, the plates sampled in one call
    and the lit fits stacked (:func:`_lit_fits`)."""
    homs = [[h for h in hs if h is not None] for hs in _outer_hs(model, quads)]
    flat = [h for hs in homs for h in hs]
    pts, codes = _plate_points(model)
    colours = _plate_colours(model, img, flat, pts)
    scores = (_lit_fits(model, colours, codes, pts) if lit and flat
              else [_colour_fit(model, c, codes) for c in colours])
    out: list[list[tuple[float, F64]]] = []
    k = 0
    for hs in homs:
        out.append([(float(scores[k + i]), h) for i, h in enumerate(hs)])
        k += len(hs)
    return out


def _label(model: TargetModel, img: F32, quad: F64, *, lit: bool = False
           ) -> tuple[F64, float, float]:
    """Best plane->pixel homography for a quadrilateral, its colour-fit score and the
    runner-up orientation's score."""
    return _best_orientation(_orientation_scores(model, img, quad, lit=lit))


def _best_orientation(scored: list[tuple[float, F64]]) -> tuple[F64, float, float]:
    """``(homography, score, runner-up's score)`` of the best-scoring orientation."""
    scores = sorted(scored, key=lambda s: s[0])
    if not scores:
        return np.eye(3), math.inf, math.inf
    return scores[0][1], scores[0][0], scores[1][0] if len(scores) > 1 else math.inf


#: Largest colour-fit score of an accepted outline (:func:`_colour_fit`, then
#: :func:`_lit_fit`), and the factor by which the runner-up orientation must fit worse.
_MAX_SCORE, _MAX_LIT_SCORE = 0.5, 0.3
_MIN_MARGIN, _MIN_LIT_MARGIN = 1.3, 1.1
#: Fewest corners a lit (turbid) labelling must confirm: a homography through fewer
#: grid corners does not check the outline (a single corner 20 px off came through;
#: six, up to 45 px off, with a pinhole misfit of only 0.03).
_MIN_LIT_CORNERS = 8
#: Largest :func:`_pinhole_misfit` of a lit labelling's refined homography (true
#: views: <= 0.011 on the toe-in turbid set, wrong grids: >= 0.12; a hazy 6 m view
#: whose corners were up to 3.6 px off: 0.023).
_MAX_PINHOLE_MISFIT = 0.02
#: The same for a lit outline before the refinement (fitted outlines sit a few pixels
#: outside the frame's edge; one caught 260 px below it: 0.4).
_MAX_OUTLINE_MISFIT = 0.08
#: Factors by which :func:`_outline_variants` extends a candidate's sides.
_EXTENSIONS = (1.15, 1.3, 1.45, 1.6)


def _outline_variants(quad: F64) -> list[F64]:
    """Outlines a square frame may have when ``quad`` is the outline of its brighter
    part (a phantom lit from above in turbid water shows a blob that stops short of its
    dim lower part or cuts a dim corner): each vertex replaced by the parallelogram's
    fourth point of the other three, and for each side taken as the frame's full side,
    the two sides leaving it extended by 15-60 %."""
    out = []
    for i in range(4):
        a, b, c = quad[(i + 1) % 4], quad[(i + 2) % 4], quad[(i + 3) % 4]
        q = quad.copy()
        q[i] = a + c - b
        if cv2.isContourConvex(q.astype(np.float32)):
            out.append(_order_quad(q))
    for i in range(4):
        a, b, c, d = (quad[(i + k) % 4] for k in range(4))
        for f in _EXTENSIONS:
            out.append(_order_quad(np.array([a, b, b + (c - b) * f, a + (d - a) * f])))
    return out


def _line_inliers(pts: F64, *, tol: float) -> F64:
    """The points within ``tol`` of the line through two of them that holds the most
    (ties: the smallest summed distance) -- a side's edge points where some stations
    caught an inner plate edge or noise."""
    n = pts.shape[0]
    if _OUTLINE_KERNEL and n <= 128:
        # the same search compiled (no (pairs, points) arrays)
        keep = np.empty(n, np.uint8)
        _kernels.line_inliers(np.ascontiguousarray(pts, dtype=np.float64), tol, keep)
        return pts[keep.view(np.bool_)]
    ii, jj = np.triu_indices(n, 1)          # the pairs in the order of a double loop
    d = pts[jj] - pts[ii]                                              # (P, 2)
    ln = np.hypot(d[:, 0], d[:, 1])
    use = ln >= 1e-6
    ii, d, ln = ii[use], d[use], ln[use]
    if not ii.size:
        return pts[:0]
    dist = np.abs((pts[None, :, 0] - pts[ii, 0][:, None]) * d[:, 1:2]
                  - (pts[None, :, 1] - pts[ii, 1][:, None]) * d[:, 0:1]) / ln[:, None]
    ok = dist <= tol                                                   # (P, n)
    count = ok.sum(axis=1)
    # the most points, ties: the smallest summed distance, then the first pair
    cand = np.flatnonzero(count == count.max())
    # summed in point order (as the compiled search does: ties break alike)
    sums = [float(np.cumsum(dist[k][ok[k]])[-1]) if count[k] else 0.0 for k in cand.tolist()]
    k = int(cand[int(np.argmin(sums))])
    return pts[ok[k]] if count[k] > 0 else pts[:0]


def _outline_edges(grad: F64, clear: NDArray[np.bool_], s: F64, base: F64, n_hat: F64
                   ) -> F64:
    """The edge point (M, 2) of every station (row of ``grad``, (K, S-1), the profile's
    gradient magnitude between samples ``s``) with a clear rise (``clear``): its
    outermost clear sample, climbed inwards to the peak (while the next inner sample is
    no lower), refined by a parabola through the peak and its neighbours."""
    k_st, n_g = grad.shape
    if _OUTLINE_KERNEL:
        # station by station, compiled (the same points)
        out = np.empty((k_st, 2))
        m = _kernels.outline_edges(np.ascontiguousarray(grad, dtype=np.float64),
                                   np.ascontiguousarray(clear).view(np.uint8),
                                   np.ascontiguousarray(s, dtype=np.float64),
                                   np.ascontiguousarray(base, dtype=np.float64),
                                   float(n_hat[0]), float(n_hat[1]), out)
        return out[:m]
    idx = np.arange(n_g)
    has = clear.any(axis=1)
    j0 = np.where(clear, idx[None, :], -1).max(axis=1)                 # outermost clear
    # the climb from j stops at the largest i <= j whose inner neighbour is lower
    stop = np.zeros((k_st, n_g), dtype=np.int64)
    stop[:, 1:] = np.where(grad[:, :-1] < grad[:, 1:], idx[None, 1:], 0)
    stop = np.maximum.accumulate(stop, axis=1)
    rows = np.flatnonzero(has)
    j = stop[rows, j0[rows]]
    inner = (j > 0) & (j < n_g - 1)
    jm, jp = np.maximum(j - 1, 0), np.minimum(j + 1, n_g - 1)
    g0, g1, g2 = grad[rows, jm], grad[rows, j], grad[rows, jp]
    den = g0 - 2 * g1 + g2
    with np.errstate(divide="ignore", invalid="ignore"):
        off = np.where(inner & (den < 0), 0.5 * (g0 - g2) / den, 0.0)
    return np.asarray(base[rows] + (s[j] + 0.5 + off)[:, None] * n_hat[None, :],
                      dtype=np.float64).reshape(-1, 2)


def _fit_outline(img: F32, quad: F64, *, iters: int = 3, stations: int = 12,
                 reach: float = 0.25, small: F32 | None = None) -> F64 | None:
    """The outline moved onto the frame's outer edge: along each side, at ``stations``
    places, a colour profile normal to the side (+-``reach`` of its length, averaged
    along a twelfth of it, on a half-resolution copy) whose outermost clear rise of the
    gradient magnitude (above 4 noise levels) is the edge; a robust line through those
    points per side, and the new outline from the lines' intersections. Repeated
    ``iters`` times with a window of 0.4 times that after the first. A side without
    enough agreeing edge points stays where it is; None when more than one side has too
    few in the first pass. ``small``: that copy (:func:`_outline_copy`) when already made."""
    if small is None:
        small = _outline_copy(img)
    q = (np.asarray(quad, np.float64) + 0.5) * 0.5 - 0.5
    unfitted = 0
    tt = np.linspace(0.1, 0.9, stations)
    along_unit = np.linspace(-0.4, 0.4, 5)
    for it in range(iters):
        c = q.mean(axis=0)
        lines = []
        frac = reach if it == 0 else 0.4 * reach  # then only the last metres' corrections
        # the four sides' profiles sampled in one call
        geo = []
        for i in range(4):
            a, b = q[i], q[(i + 1) % 4]
            side = float(np.linalg.norm(b - a))
            if side < 8:
                return None
            t_hat = (b - a) / side
            n_hat = np.array([t_hat[1], -t_hat[0]])
            if float(np.dot((a + b) / 2 - c, n_hat)) < 0:
                n_hat = -n_hat
            half = max(6.0, frac * side)
            s = np.arange(-half, half + 0.5, 1.0)
            along = along_unit * side / stations
            base = a[None, :] + (tt * side)[:, None] * t_hat[None, :]          # (K, 2)
            geo.append((a, t_hat, n_hat, s, base, along))
        sizes = [stations * along_unit.size * g[3].size for g in geo]
        pts_map = _sample_buffer(sum(sizes))
        start = 0
        for (_a, t_hat, n_hat, s, base, along), size in zip(geo, sizes, strict=True):
            if _OUTLINE_KERNEL:
                _kernels.outline_points(np.ascontiguousarray(base[:, 0]),
                                        np.ascontiguousarray(base[:, 1]), float(t_hat[0]),
                                        float(t_hat[1]), float(n_hat[0]), float(n_hat[1]),
                                        along, s, pts_map[start:start + size])
            else:
                pts_map[start:start + size] = (
                    base[:, None, None, :] + along[None, :, None, None] * t_hat
                    + s[None, None, :, None] * n_hat).reshape(-1, 2)        # (K, A, S, 2)
            start += size
        col_all = _sample_at(small, pts_map, start)
        start = 0
        for (a, t_hat, n_hat, s, base, _along), size in zip(geo, sizes, strict=True):
            col = col_all[start:start + size].reshape(stations, along_unit.size, s.size, 3)
            start += size
            if _OUTLINE_KERNEL:
                grad = np.empty((stations, s.size - 1))
                clear = np.empty((stations, s.size - 1), np.uint8)
                _kernels.outline_gradients(col, grad, clear)
                good = _outline_edges(grad, clear.view(np.bool_), s, base, n_hat)
            else:
                prof = col.mean(axis=1).astype(np.float64)                      # (K, S, 3)
                d = np.diff(prof, axis=1)                                      # (K, S-1, 3)
                # summed in channel order (as the compiled path does)
                grad = np.sqrt((d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1])
                               + d[..., 2] * d[..., 2])
                med = np.median(grad, axis=1, keepdims=True)
                noise = 1.4826 * np.median(np.abs(grad - med), axis=1, keepdims=True) + 1e-9
                good = _outline_edges(grad, grad > med + 4.0 * noise, s, base, n_hat)
            inl = _line_inliers(good, tol=2.0)
            if inl.shape[0] < max(4, 0.4 * stations):
                unfitted += it == 0
                if unfitted > 1:
                    return None
                lines.append((a, t_hat))  # keep the side where it is
                continue
            line = cv2.fitLine(inl.astype(np.float32), cv2.DIST_L2, 0, 0.01, 0.01)
            vx, vy, x0, y0 = (float(v) for v in np.asarray(line).ravel())
            lines.append((np.array([x0, y0]), np.array([vx, vy])))
        new = []
        for i in range(4):
            (p1, d1), (p2, d2) = lines[(i - 1) % 4], lines[i]
            m = np.array([d1, -d2]).T
            if abs(np.linalg.det(m)) < 1e-6:
                return None
            ab = np.linalg.solve(m, p2 - p1)
            new.append(p1 + ab[0] * d1)
        q_new = np.asarray(new)
        if not cv2.isContourConvex(q_new.astype(np.float32)):
            return None
        moved = float(np.abs(q_new - q).max())
        q = q_new
        if moved < 1.0:
            break
    return (q + 0.5) * 2.0 - 0.5


def _outline_copy(img: F32) -> F32:
    """The half-resolution, smoothed copy :func:`_fit_outline` samples."""
    return np.asarray(cv2.GaussianBlur(
        cv2.resize(img, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA), (0, 0), 1.5),
        dtype=np.float32)


def _choose_outline(model: TargetModel, img: F32, quads: list[F64], *,
                    box: tuple[float, float, float, float] | None = None
                    ) -> tuple[F64 | None, float, bool]:
    """The labelled outline: ``(homography, score, lit)``; homography None when none
    fits. First the plain albedo fit (clear water: a decisive fit). When a candidate
    fits but its best two orientations do not differ clearly (hazy water), the lit and
    veiled model (:func:`_lit_fit`) chooses between those two. When none fits (turbid
    water), the lit model labels the candidates and their completions
    (:func:`_outline_variants`), and the best three outlines are fitted to the frame's
    outer edge (:func:`_fit_outline`); only outlines clear of the image border and
    close to a pinhole view of a square (:func:`_pinhole_misfit`) are used. A lit
    labelling's orientation is checked again after the grid refinement
    (:func:`_oriented`). ``box`` (x0, y0, x1, y1): the whole image in
    ``img``'s pixels; a lit outline reaching within 1 % of its border is not used (the
    outline fit cannot tell the frame's edge from the image's: a phantom cut by the
    image came out squashed); when none inside it is usable, :func:`_cut_outline`
    labels an outline the image border cuts.
    """
    best: tuple[F64 | None, float, float] = (None, math.inf, math.inf)
    best_scores: list[tuple[float, F64]] = []
    for scored in _orientation_scores_many(model, img, quads):
        scores = sorted(scored, key=lambda t: t[0])
        if scores and scores[0][0] < best[1]:
            second = scores[1][0] if len(scores) > 1 else math.inf
            best, best_scores = (scores[0][1], scores[0][0], second), scores
    if best[0] is not None and best[1] <= _MAX_SCORE and best[2] >= _MIN_MARGIN * best[1]:
        return best[0], best[1], False
    first = best[1]
    if best_scores and best[1] <= _MAX_SCORE:
        # the outline fits, its two best orientations differ too little (hazy water):
        # the lit model chooses between those two
        plain = best_scores[:2]
        pts, codes = _plate_points(model)
        lit_s = list(zip(_lit_fits(model, _plate_colours(model, img, [h for _s, h in plain], pts),
                                   codes, pts).tolist(), [h for _s, h in plain], strict=True))
        score_b, hom_b = min(lit_s, key=lambda t: t[0])
        return (hom_b, score_b, True) if score_b <= _MAX_LIT_SCORE else (None, first, False)
    ni, nj = model.node_shape
    outer = np.array([model.node_uv(0, 0), model.node_uv(0, nj - 1),
                      model.node_uv(ni - 1, nj - 1), model.node_uv(ni - 1, 0)])
    cands = quads + [v for q in quads for v in _outline_variants(q)]
    tried = _lit_ranking(model, img, cands)
    exact: dict[tuple[int, int], F64 | None] = {}

    def hom_of(i: int, k: int) -> F64 | None:
        """The homography of candidate ``i`` rolled by ``k``, as ``cv2.findHomography``
        gives it (the one refined)."""
        if (i, k) not in exact:
            exact[(i, k)] = _outer_h(model, cands[i], k)
        return exact[(i, k)]

    def usable(hom: F64) -> bool:
        """Inside the image, clear of its border, and a pinhole view of a square."""
        if box is None:
            return True
        q = _apply_h(hom, outer)
        m = 0.01 * max(box[2] - box[0], box[3] - box[1])
        if (q[:, 0].min() < box[0] + m or q[:, 1].min() < box[1] + m
                or q[:, 0].max() > box[2] - m or q[:, 1].max() > box[3] - m):
            return False
        to_image = np.array([[1.0, 0.0, -box[0]], [0.0, 1.0, -box[1]], [0.0, 0.0, 1.0]])
        shape = (round(box[3] - box[1]), round(box[2] - box[0]))
        return _pinhole_misfit(to_image @ hom, shape) <= _MAX_OUTLINE_MISFIT

    # the lit fit hardly sees where a dim lower side ends, the frame's outer edge does:
    # the best three distinct outlines moved onto it, the best fitting usable one kept
    starts: list[F64] = []
    for _score, i, k in tried:
        hom_e = hom_of(i, k)
        if hom_e is None:
            continue
        q = _order_quad(_apply_h(hom_e, outer))
        if all(float(np.abs(q - o).max()) > 10.0 for o in starts):
            starts.append(q)
        if len(starts) == 3:
            break
    lit: tuple[F64 | None, float] = (None, math.inf)
    small = _outline_copy(img) if starts else None  # one copy for every start
    for q in starts:
        f = _fit_outline(img, q, small=small)
        if f is None:
            continue
        hom, score, _second = _label(model, img, f, lit=True)
        if usable(hom) and score < lit[1]:
            lit = (hom, score)
    if lit[0] is None or lit[1] > _MAX_LIT_SCORE:
        # no fitted outline: the best usable candidate or completion as it is
        for _score, i, k in tried:
            hom_e = hom_of(i, k)
            if hom_e is not None and usable(hom_e):
                pts, codes = _plate_points(model)
                lit = (hom_e, float(_lit_fits(model, _plate_colours(model, img, [hom_e], pts),
                                              codes, pts)[0]))
                break
        else:
            lit = (None, math.inf)
    if (lit[0] is None or not lit[1] <= _MAX_LIT_SCORE) and box is not None and _CUT_OUTLINES:
        # none inside the image: a phantom the image border cuts (_cut_outline)
        lit = _cut_outline(model, img, quads, box, small)
    if lit[0] is None or not lit[1] <= _MAX_LIT_SCORE:  # NaN: no labelling either
        return None, first, False
    return lit[0], lit[1], True


#: Whether :func:`_choose_outline` labels outlines the image border cuts
#: (:func:`_cut_outline`); the factors by which :func:`_cut_outline` extends a
#: candidate's sides, and how many of its best completions it fits to the frame's edge.
_CUT_OUTLINES = True
_CUT_EXTENSIONS = (1.15, 1.3, 1.45, 1.6, 1.8, 2.0, 2.25, 2.5)
_CUT_FIT = 40


def _cut_ranking(model: TargetModel, img: F32, quads: list[F64]
                 ) -> list[tuple[float, int, int]]:
    """:func:`_lit_ranking` with 16 points per plate and none on the frame (as
    :func:`_oriented` samples): one point per plate does not tell where the dim lower
    rows of a cut phantom end (the true outline of a cut view scored 0.10 there, wrong
    ones 0.06; with 16 points 0.028, the best)."""
    homs = _outer_hs_closed(model, quads)
    flat = [(i, k, h) for i, hs in enumerate(homs) for k, h in enumerate(hs) if h is not None]
    if not flat:
        return []
    pts, codes = _plate_points(model, per_side=4, frame=False)
    scores = _lit_fits(model, _plate_colours(model, img, [h for _i, _k, h in flat], pts),
                       codes, pts).tolist()
    out = [(sc, i, k) for (i, k, _h), sc in zip(flat, scores, strict=True)
           if math.isfinite(sc)]
    out.sort(key=lambda t: t[0])
    return out


def _cut_usable(q: F64, box: tuple[float, float, float, float]) -> bool:
    """Whether an outline ``q`` (the frame's outer corners, pixels of the crop) is one
    the image border cuts and that can be used: at least one corner beyond the border
    (1 % of the image size), at least two clear inside it, none further out than the
    image's size, and no side along a border (both its corners within that 1 % of the
    same border: an outline fit that took the image's edge for the frame's)."""
    m = 0.01 * max(box[2] - box[0], box[3] - box[1])
    w, h = box[2] - box[0], box[3] - box[1]
    inside = ((q[:, 0] > box[0] + m) & (q[:, 1] > box[1] + m)
              & (q[:, 0] < box[2] - m) & (q[:, 1] < box[3] - m))
    if int(inside.sum()) < 2 or bool(inside.all()):
        return False
    on = np.stack([np.abs(q[:, 0] - box[0]), np.abs(q[:, 1] - box[1]),
                   np.abs(q[:, 0] - box[2]), np.abs(q[:, 1] - box[3])], axis=1) <= m
    if any(bool((on[i] & on[(i + 1) % 4]).any()) for i in range(4)):
        return False
    far = ((q[:, 0] < box[0] - w) | (q[:, 0] > box[2] + w)
           | (q[:, 1] < box[1] - h) | (q[:, 1] > box[3] + h))
    return not bool(far.any())


def _cut_outline(model: TargetModel, img: F32, quads: list[F64],
                 box: tuple[float, float, float, float], small: F32 | None
                 ) -> tuple[F64 | None, float]:
    """The labelling of a phantom the image border cuts, ``(homography, score)`` or
    ``(None, inf)``: the candidates, then their completions (each candidate's pairs of
    opposite sides extended by :data:`_CUT_EXTENSIONS`, up to 2.5 times), of which the
    first :data:`_CUT_FIT` are fitted to the frame's outer edge (:func:`_fit_outline`: a
    side beyond the image finds no edge and stays); the fitted outlines ranked by
    :func:`_cut_ranking`, and the best that the border cuts (:func:`_cut_usable`) and
    that is close to a pinhole view of a square (:data:`_MAX_OUTLINE_MISFIT`) is the
    labelling. Its corners are then found and checked as every lit labelling's
    (:func:`_oriented`)."""
    ni, nj = model.node_shape
    outer = np.array([model.node_uv(0, 0), model.node_uv(0, nj - 1),
                      model.node_uv(ni - 1, nj - 1), model.node_uv(ni - 1, 0)])
    shape = (round(box[3] - box[1]), round(box[2] - box[0]))
    to_image = np.array([[1.0, 0.0, -box[0]], [0.0, 1.0, -box[1]], [0.0, 0.0, 1.0]])
    m = 0.01 * max(box[2] - box[0], box[3] - box[1])
    if not any(bool(((c[:, 0] < box[0] + m) | (c[:, 1] < box[1] + m) | (c[:, 0] > box[2] - m)
                     | (c[:, 1] > box[3] - m)).any())
               for c in list(quads) + [v for q in quads for v in _outline_variants(q)]):
        # not even the in-image completions (sides extended by up to 1.6 times) reach
        # the border: a phantom inside the image (or none), not a cut one
        return None, math.inf
    cands = list(quads)
    for quad in quads:
        for i in range(4):
            a, b, c, d = (quad[(i + k) % 4] for k in range(4))
            for f in _CUT_EXTENSIONS:
                cands.append(_order_quad(np.array([a, b, b + (c - b) * f, a + (d - a) * f])))

    def good(hom: F64 | None) -> bool:
        return (hom is not None and _cut_usable(_apply_h(hom, outer), box)
                and _pinhole_misfit(to_image @ hom, shape) <= _MAX_OUTLINE_MISFIT)

    starts = cands[:_CUT_FIT]
    if small is None:
        small = _outline_copy(img)
    fitted = [f for f in (_fit_outline(img, q, small=small) for q in starts) if f is not None]
    for _score, i, k in _cut_ranking(model, img, fitted):
        hom = _outer_h(model, fitted[i], k)
        if hom is not None and good(hom):
            return hom, float(_score)
    return None, math.inf


def _pinhole_misfit(hom: F64, shape: tuple[int, int]) -> float:
    """How far a plane -> pixel homography is from any square-pixel pinhole view of the
    plane with the principal point at the image centre: with ``K = diag(f, f, 1)`` the
    columns ``K^-1 h1``, ``K^-1 h2`` of a true view are orthogonal and of equal length
    (Zhang's constraints); the misfit is the smallest, over focal lengths of 0.3-5
    image sizes, of the larger of ``|cos(angle)|`` and ``|1 - |r1| / |r2||``. A grid
    whose rows locked one line off (stretched by half a plate) is 0.2-0.5 off; true
    views are within a few per cent (lens distortion, principal point offset)."""
    h, w = shape
    t = np.array([[1.0, 0.0, -(w - 1) / 2], [0.0, 1.0, -(h - 1) / 2], [0.0, 0.0, 1.0]])
    hc = t @ hom
    f = np.geomspace(0.3, 5.0, 60) * max(h, w)
    r1 = np.stack([hc[0, 0] / f, hc[1, 0] / f, np.full_like(f, hc[2, 0])], axis=1)
    r2 = np.stack([hc[0, 1] / f, hc[1, 1] / f, np.full_like(f, hc[2, 1])], axis=1)
    n1, n2 = np.linalg.norm(r1, axis=1), np.linalg.norm(r2, axis=1)
    ok = (n1 > 0) & (n2 > 0)
    if not ok.any():
        return math.inf
    cos = np.abs((r1 * r2).sum(axis=1))[ok] / (n1[ok] * n2[ok])
    return float(np.maximum(cos, np.abs(1.0 - n1[ok] / n2[ok])).min())


def _loo_checked(model: TargetModel, res: OpticalCorners, *, max_px: float = 2.0
                 ) -> OpticalCorners:
    """``res`` without the corners more than ``max_px`` from the homography through all
    the other found corners (they move to ``missing``): the turbid grid's weakest
    corners (on the toe-in turbid set this drops 4 of 197 corners, among them the one
    3.7 px off; the others are within 2.5 px)."""
    if len(res.ids) < 5:
        return res
    at = {c: (i, j) for c, i, j in model.corner_nodes()}
    src = np.array([model.node_uv(*at[c]) for c in res.ids])
    keep = []
    for k in range(len(res.ids)):
        others = np.arange(len(res.ids)) != k
        h_raw, _ = cv2.findHomography(src[others], res.uv[others], 0)
        if h_raw is None:
            keep.append(False)
            continue
        p = _apply_h(np.asarray(h_raw, dtype=np.float64), src[k:k + 1])[0]
        keep.append(float(np.linalg.norm(p - res.uv[k])) <= max_px)
    if all(keep):
        return res
    kk = np.asarray(keep)
    dropped = [c for c, ok in zip(res.ids, keep, strict=True) if not ok]
    return OpticalCorners([c for c, ok in zip(res.ids, keep, strict=True) if ok],
                          res.uv[kk], res.sigma_px[kk], res.missing + dropped,
                          res.outside, res.homography, res.found, res.score)


def _oriented(model: TargetModel, img: F32, res: OpticalCorners, off_xy: F64,
              shape: tuple[int, int]) -> OpticalCorners:
    """The result, without the corners :func:`_loo_checked` drops, relabelled to the
    orientation the lit colour model prefers through
    the refined homography (16 points per plate), or nothing found when that
    orientation is not clearly (:data:`_MIN_LIT_MARGIN`) better than every other, or
    is a quarter turn from the one refined (its corner set differs), or fewer than
    :data:`_MIN_LIT_CORNERS` corners were confirmed, or their homography is no pinhole
    view of a square grid (:func:`_pinhole_misfit` above :data:`_MAX_PINHOLE_MISFIT`:
    rows or columns locked one grid line off)."""
    nodes = model.corner_nodes()
    all_ids = [c for c, _, _ in nodes]
    res = _loo_checked(model, res)
    if (res.homography is None or len(res.ids) < _MIN_LIT_CORNERS
            or _pinhole_misfit(res.homography, shape) > _MAX_PINHOLE_MISFIT):
        return OpticalCorners([], np.zeros((0, 2)), np.zeros(0), all_ids, [], None, False,
                              res.score)
    shift = np.array([[1.0, 0.0, -off_xy[0]], [0.0, 1.0, -off_xy[1]], [0.0, 0.0, 1.0]])
    hom = shift @ res.homography
    rots = [np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]),
            np.array([[0.0, -1, 0], [1.0, 0, 0], [0, 0, 1.0]]),
            np.array([[-1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0]]),
            np.array([[0.0, 1, 0], [-1.0, 0, 0], [0, 0, 1.0]])]
    pts, codes = _plate_points(model, per_side=4, frame=False)
    scores = _lit_fits(model, _plate_colours(model, img, [hom @ rot for rot in rots], pts),
                       codes, pts).tolist()
    order = np.argsort(scores)
    k = int(order[0])
    if (scores[order[1]] < _MIN_LIT_MARGIN * scores[k] or k in (1, 3)
            or scores[k] > _MAX_LIT_SCORE):
        return OpticalCorners([], np.zeros((0, 2)), np.zeros(0), all_ids, [], None, False,
                              float(scores[k]))
    if k == 0:
        res.score = float(scores[k])
        return res
    # half a turn: the corner at plane point P is the one the other labelling put at -P
    ni, nj = model.node_shape
    at = {(i, j): c for c, i, j in nodes}
    turn = {c: at.get((ni - 1 - i, nj - 1 - j)) for c, i, j in nodes}
    got = res.as_dict()
    sig = dict(zip(res.ids, res.sigma_px, strict=True))
    new = {turn[c]: (got[c], sig[c]) for c in res.ids if turn[c] is not None}
    hom_new = res.homography @ rots[2]
    pred = _apply_h(hom_new, np.array([model.node_uv(i, j) for _c, i, j in nodes]))
    ids, missing, outside = [], [], []
    for (c, _i, _j), p in zip(nodes, pred, strict=True):
        if not (-0.5 <= p[0] <= shape[1] - 0.5 and -0.5 <= p[1] <= shape[0] - 0.5):
            outside.append(c)
        elif c in new:
            ids.append(c)
        else:
            missing.append(c)
    return OpticalCorners(
        ids, np.array([new[c][0] for c in ids], dtype=np.float64).reshape(-1, 2),
        np.array([new[c][1] for c in ids], dtype=np.float64), missing, outside, hom_new,
        True, float(scores[k]))


# --------------------------------------------------------------------------- refinement
#: Edge blur widths (pixels) the step model tries.
_STEP_SIGMAS = (0.8, 1.8, 3.5, 7.0)
_LAST_SIGMA: list[F64] = [np.zeros(0)]


@lru_cache(maxsize=8)
def _step_table_cached(n_s: int, step: float) -> tuple[F64, tuple[F64, ...]]:
    from scipy.special import ndtr

    s = np.arange(-n_s, n_s + 1, dtype=np.float64) * step
    s0 = np.arange(-0.6 * n_s * step, 0.6 * n_s * step + 1e-9, 0.5)
    tabs = tuple(ndtr((s[None, :] - s0[:, None]) / sig) for sig in _STEP_SIGMAS)
    return s0, tabs


def _step_table(s: F64, step: float) -> tuple[F64, tuple[F64, ...]]:
    """Blurred-step templates on the profile grid ``s``: s0 grid and one table per sigma."""
    return _step_table_cached((s.size - 1) // 2, float(step))


def _edge_offsets(img: F32, centres: F64, normals: F64, half: F64, step: float = 0.5
                  ) -> tuple[F64, F64]:
    """Signed sub-pixel edge offset along ``normals`` at every centre, and its contrast.

    Each profile spans ``2 * half`` pixels and is averaged over three lines along the
    edge; the colours are projected on the difference of the two ends and the edge is
    the centroid of the squared rising slope. NaN where no edge is seen.
    """
    n = centres.shape[0]
    n_s = int(np.ceil(float(half.max()) / step)) if n else 1
    s = np.arange(-n_s, n_s + 1, dtype=np.float64) * step  # (S,)
    col = _profile_colours(img, centres, normals, s, 1)
    rows = np.arange(n)
    q = np.clip(np.round(half / step).astype(int), 2, n_s)
    lo_idx = n_s - q
    hi_idx = n_s + q
    k_end = np.maximum(1, q // 3)
    cs = np.cumsum(np.concatenate([np.zeros((n, 1, 3)), col], axis=1), axis=1)
    lo_mean = (cs[rows, lo_idx + k_end] - cs[rows, lo_idx]) / k_end[:, None]
    hi_mean = (cs[rows, hi_idx + 1] - cs[rows, hi_idx + 1 - k_end]) / k_end[:, None]
    d = hi_mean - lo_mean
    contrast = np.linalg.norm(d, axis=1)
    e = d / np.maximum(contrast, 1e-12)[:, None]
    p = np.einsum("nsc,nc->ns", col, e)
    inside = np.abs(s)[None, :] <= half[:, None] + 1e-9
    # least-squares fit of a blurred step a + b * Phi((s - s0) / sigma) to every profile:
    # for each (s0, sigma) on a grid the best a, b are linear (sums as matrix products),
    # then a parabola through the best three s0 of the best sigma
    s0_grid, x_tab = _step_table(s, step)
    w_in = inside.astype(np.float64)
    wp = w_in * p
    sw = w_in.sum(axis=1)[:, None]
    sy = wp.sum(axis=1)[:, None]
    syy = (wp * p).sum(axis=1)[:, None]
    lim = 0.6 * half[:, None]
    ok_s0 = np.abs(s0_grid[None, :]) <= lim
    best_sse = np.full(n, np.inf)
    best_off = np.full(n, np.nan)
    best_sig = np.full(n, np.nan)
    ds0 = float(s0_grid[1] - s0_grid[0])
    # the windows' sums of the templates and their determinants, once per distinct
    # window (a profile's window sums are its window's: the same 0 / 1 weights)
    h_u, h_inv = np.unique(half, return_inverse=True)
    w_u = (np.abs(s)[None, :] <= h_u[:, None] + 1e-9).astype(np.float64)
    sw_u = w_u.sum(axis=1)[:, None]
    compiled = _EDGE_KERNEL and s0_grid.size >= 3
    for x, sig_b in zip(x_tab, _STEP_SIGMAS, strict=True):  # one (G, S) table per sigma
        sx_u = w_u @ x.T
        det_u = sw_u * (w_u @ (x * x).T) - sx_u * sx_u
        if compiled:
            # the lines below profile by profile, compiled (the same values)
            _kernels.edge_scan(np.ascontiguousarray(wp @ x.T), np.ascontiguousarray(sx_u),
                               np.ascontiguousarray(det_u), h_inv.astype(np.intp),
                               sw[:, 0], sy[:, 0], syy[:, 0], lim[:, 0], s0_grid,
                               sig_b, best_sse, best_off, best_sig)
            continue
        det = np.where(np.abs(det_u) < 1e-12, 1e-12, det_u)[h_inv]
        sx = sx_u[h_inv]
        sxy = wp @ x.T
        bb = (sw * sxy - sx * sy) / det
        aa = (sy - bb * sx) / sw
        sse = syy - aa * sy - bb * sxy
        sse = np.where((bb > 0) & ok_s0, sse, np.inf)
        k = np.argmin(sse, axis=1)
        kk = np.clip(k, 1, s0_grid.size - 2)
        y0, y1, y2 = sse[rows, kk - 1], sse[rows, kk], sse[rows, kk + 1]
        with np.errstate(invalid="ignore"):
            den = y0 - 2 * y1 + y2
            good = np.isfinite(den) & (den > 0)
            shift = np.clip(np.where(good, 0.5 * (y0 - y2) / np.where(good, den, 1.0), 0.0),
                            -1.0, 1.0)
        cur = sse[rows, k]
        interior = np.isfinite(y0) & np.isfinite(y2) & (k == kk)
        better = interior & (cur < best_sse)
        best_sse = np.where(better, cur, best_sse)
        best_off = np.where(better, s0_grid[kk] + shift * ds0, best_off)
        best_sig = np.where(better, sig_b, best_sig)
    off = np.where(contrast > 0, best_off, np.nan)
    _LAST_SIGMA[0] = best_sig
    return off, contrast


@dataclass
class _Fit:
    uv: F64
    sigma: float
    n: int
    rms: float
    tied: bool = False  # from the view's tied lines (_tie_corners), sigma from their fit
    tied_off: float = 0.0  # distance (px) from the tied corner where they disagree


def _median(a: F64) -> float:
    """``numpy.median`` of a non-empty 1-D array, without its per-call overhead."""
    n = a.size
    part = np.partition(a, [(n - 1) // 2, n // 2])
    return float(part[n // 2]) if n % 2 else float((part[n // 2 - 1] + part[n // 2]) / 2)


def _principal_direction(q: F64) -> F64:
    """Unit direction of the largest spread of the centred points ``q`` (N, 2): the
    first right singular vector of ``q`` (up to its sign), from the 2 x 2 scatter
    matrix in closed form (``numpy.linalg.svd`` costs more than the rest of a line fit)."""
    x, y = q[:, 0], q[:, 1]
    sxx = float(x @ x)
    syy = float(y @ y)
    sxy = float(x @ y)
    theta = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
    return np.array([math.cos(theta), math.sin(theta)])


def _fit_line(points: F64) -> tuple[F64, F64, float, int] | None:
    """Robust TLS line: (point, direction, residual rms, inliers)."""
    if points.shape[0] < 3:
        return None
    keep = np.ones(points.shape[0], bool)
    for _ in range(3):
        p = points[keep]
        if p.shape[0] < 3:
            return None
        c = p.mean(axis=0)
        d = _principal_direction(p - c)
        nrm = np.array([-d[1], d[0]])
        res = (points - c) @ nrm
        mad = _median(np.abs(res[keep])) * 1.4826 + 0.05
        new = np.abs(res) <= 3.0 * mad
        if np.array_equal(new, keep):
            break
        keep = new
    p = points[keep]
    c = p.mean(axis=0)
    d = _principal_direction(p - c)
    nrm = np.array([-d[1], d[0]])
    rms = float(np.sqrt(np.mean(((p - c) @ nrm) ** 2)))
    return c, d, rms, int(keep.sum())


def _node_arms(model: TargetModel) -> dict[tuple[int, int], list[tuple[int, int, int, int]]]:
    """:meth:`TargetModel.arms` of every node (computed once per layout)."""
    key = tuple(model.phantom.layout)  # the arms follow the cells' codes only
    arms = _ARMS_CACHE.get(key)
    if arms is None:
        ni, nj = model.node_shape
        arms = {(i, j): model.arms(i, j) for i in range(ni) for j in range(nj)}
        _ARMS_CACHE[key] = arms
    return arms


_ARMS_CACHE: dict[Any, dict[tuple[int, int], list[tuple[int, int, int, int]]]] = {}


def _refine(model: TargetModel, img: F32, hom: F64, nodes: list[tuple[str, int, int]],
            *, half_cap: float, min_samples: int = 4, min_window_sigmas: float = 0.0
            ) -> dict[str, _Fit]:
    """Refine each node by intersecting its two edge lines (see the module notes)."""
    ni, nj = model.node_shape
    h, w = img.shape[:2]
    centres: list[F64] = []
    normals: list[F64] = []
    halves: list[F64] = []
    owner: list[F64] = []  # (node index, axis: 0 horizontal line, 1 vertical)
    # every node's predicted pixel position, once
    grid_uv = np.empty((ni, nj, 2))
    grid_uv[..., 0] = model.breaks_u[None, :]
    grid_uv[..., 1] = model.breaks_v_top_down[:, None]
    node_px = _apply_h(hom, grid_uv.reshape(-1, 2)).reshape(ni, nj, 2)
    arms_of = _node_arms(model)
    for k, (_cid, i, j) in enumerate(nodes):
        p0 = node_px[i, j]
        arms = arms_of[(i, j)]
        if not arms:
            continue
        # perpendicular arm lengths (pixels) bound the profile half-length
        lens = {(di, dj): (float(np.linalg.norm(node_px[i + di, j + dj] - p0))
                           if 0 <= i + di < ni and 0 <= j + dj < nj else math.inf)
                for di, dj in ((0, 1), (0, -1), (1, 0), (-1, 0))}
        for di, _dj, ie, je in arms:
            end = node_px[ie, je]
            arm_len = float(np.linalg.norm(end - p0))
            other = min(lens[(1, 0)], lens[(-1, 0)]) if di == 0 else min(lens[(0, 1)],
                                                                          lens[(0, -1)])
            half = float(min(half_cap, 0.42 * other))
            if half < 1.5 or not math.isfinite(arm_len):
                continue
            t0 = max(2.5, 0.6 * half)
            t1 = min(arm_len - max(2.5, 0.6 * half), 0.45 * arm_len + 6.0, 40.0)
            if t1 <= t0:
                continue
            n_t = int(min(10, max(3, (t1 - t0) / 2.0)))
            dvec = (end - p0) / max(arm_len, 1e-9)
            nvec = np.array([-dvec[1], dvec[0]])
            c = p0 + np.linspace(t0, t1, n_t)[:, None] * dvec
            c = c[(half <= c[:, 0]) & (c[:, 0] <= w - 1 - half)
                  & (half <= c[:, 1]) & (c[:, 1] <= h - 1 - half)]
            centres.append(c)
            normals.append(np.broadcast_to(nvec, c.shape))
            halves.append(np.full(c.shape[0], half))
            owner.append(np.broadcast_to(np.array([k, 0 if di == 0 else 1]), c.shape))
    out: dict[str, _Fit] = {}
    if not centres or not sum(c.shape[0] for c in centres):
        return out
    c_arr = np.concatenate(centres)
    n_arr = np.concatenate(normals)
    h_arr = np.concatenate(halves)
    off = np.zeros(len(c_arr))
    for _ in range(2):  # re-centre the profiles on the edge found so far
        o, _contrast = _edge_offsets(img, c_arr + np.nan_to_num(off)[:, None] * n_arr, n_arr,
                                     h_arr)
        off = off + o
        off[~(np.abs(off) <= 1.5 * h_arr)] = np.nan
        blur = _LAST_SIGMA[0]
    # an edge is only located when the window holds enough of it on both sides
    if min_window_sigmas > 0:
        off[~(h_arr >= min_window_sigmas * np.nan_to_num(blur, nan=np.inf))] = np.nan
    edge_pts = c_arr + off[:, None] * n_arr
    own = np.concatenate(owner).astype(np.int64)
    # the located samples of every (node, axis), in their order (one grouping pass)
    found = np.flatnonzero(np.isfinite(off))
    key = 2 * own[found, 0] + own[found, 1]
    order = np.argsort(key, kind="stable")
    bounds = np.searchsorted(key[order], np.arange(2 * len(nodes) + 1))
    groups = found[order]
    for k, (cid, _i, _j) in enumerate(nodes):
        lines = []
        for axis in (0, 1):
            sel = groups[bounds[2 * k + axis]:bounds[2 * k + axis + 1]]
            if sel.size < min_samples:
                break
            fit = _fit_line(edge_pts[sel])
            if fit is None or fit[3] < min_samples:
                break
            lines.append(fit)
        if len(lines) != 2:
            continue
        (c1, d1, r1, n1), (c2, d2, r2, n2) = lines
        a = np.array([d1, -d2]).T
        det = float(np.linalg.det(a))
        if abs(det) < 0.2:  # lines closer than ~12 degrees to parallel
            continue
        t = np.linalg.solve(a, c2 - c1)
        uv = c1 + t[0] * d1
        sig = math.sqrt((r1 ** 2 / n1 + r2 ** 2 / n2) / 2) / abs(det) + 0.02
        out[cid] = _Fit(uv, sig, n1 + n2, max(r1, r2))
    return out


# --------------------------------------------------------------------------- whole-grid
@dataclass
class _Profiles:
    """Edge-normal profiles of the grid lines and their blurred-step fits."""

    line: NDArray[np.int64]       # index into the list of grid lines
    centre: F64                   # (N, 2) pixel position on the predicted line
    normal: F64                   # (N, 2)
    offset: F64                   # (N,) fitted edge offset along ``normal`` (NaN: rejected)
    se: F64                       # (N,) standard error of ``offset``
    snr: F64                      # (N,) edge contrast over the fit's noise
    blur: float | None = None     # the image's edge blur (px), from its single edges
    widen: bool = False           # a probe for the blur: only single edges fitted


def _profile_colours(img: F32, centre: F64, normal: F64, s: F64, along: int) -> F64:
    """Colours (N, S, 3) at offsets ``s`` ((S,), or (N, S) per profile) along ``normal``
    from every centre, averaged over the ``2 * along + 1`` lines 1 px apart along the
    edge."""
    n = centre.shape[0]
    s2 = s[None, :, None] if s.ndim == 1 else s[:, :, None]
    # every line's points in one sampling call
    shape = (2 * along + 1, n, s2.shape[1])
    n_pts = math.prod(shape)
    fused = _remap_mode() if _SAMPLE_KERNEL and _PROFILE_KERNEL else None
    if fused is not None and _kernel_image(img):
        # points, cv2.remap's interpolation and the line means in one compiled pass
        got = np.empty(n * s2.shape[1] * 3)
        if _kernels.profile_colours(img, np.ascontiguousarray(centre, dtype=np.float64),
                                    np.ascontiguousarray(normal, dtype=np.float64),
                                    np.ascontiguousarray(s2[:, :, 0], dtype=np.float64),
                                    along, fused, got):
            return got.reshape(n, s2.shape[1], 3)
    m = _sample_buffer(n_pts)
    if _PROFILE_KERNEL:
        # the same points and line means compiled (no temporaries of N S (2 along + 1))
        _kernels.profile_points(np.ascontiguousarray(centre, dtype=np.float64),
                                np.ascontiguousarray(normal, dtype=np.float64),
                                np.ascontiguousarray(s2[:, :, 0], dtype=np.float64), along,
                                m)
        out = np.empty(shape[1:] + (3,))
        _kernels.line_means(_sample_at(img, m, n_pts).reshape(shape[0], -1),
                            out.reshape(-1))
        return out
    tang = np.stack([normal[:, 1], -normal[:, 0]], axis=1)
    a = np.arange(-along, along + 1, dtype=np.float64)[:, None, None]
    # the points summed in float64 straight into the float32 map (no float64 copy)
    np.add((centre[None] + a * tang[None])[:, :, None, :], (s2 * normal[:, None, :])[None],
           out=m[:n_pts].reshape(shape + (2,)), casting="same_kind")
    col = _sample_at(img, m, n_pts).reshape(shape + (3,))
    return np.asarray(col.sum(axis=0, dtype=np.float64) / (2 * along + 1), dtype=np.float64)


def _fit_steps(img: F32, centre: F64, normal: F64, lo: F64, hi: F64, init: F64,
               *, sigma: float | None = None, sigma_init: float = 1.5, step: float = 1.0,
               iters: int = 5, along: int = 2, ramp: bool = False,
               nuisance: Callable[[F64, F64], F64] | None = None
               ) -> tuple[F64, F64, F64, F64]:
    """Fit ``a + sum_k b_k Phi((s - s_k) / sigma)`` per colour channel to every profile.

    ``init`` (N, K) holds the starting edge offsets (the first one is the edge sought,
    the others neighbouring edges of the same profile, e.g. the frame's two sides);
    the offsets and the common blur ``sigma`` are shared by the channels, the levels
    ``a``, ``b_k`` are per channel. Levenberg-Marquardt, vectorized over the profiles.
    Returns the first offset, its standard error, the contrast-to-noise ratio of the
    first edge and the blur (all (N,)); ``sigma`` fixes the blur (else it is fitted,
    from ``sigma_init``). With ``ramp``, a lighting gradient across the window is
    modelled too: per channel ``r s`` and per edge ``c_k`` times the blurred image of a
    lit step's slope, ``z Phi(z) + phi(z)`` with ``z = (s - s_k) / sigma`` (the
    convolution of ``s H(s)`` with the Gaussian, over ``sigma``). ``nuisance(s, col)``,
    when given, replaces the sampled colours (N, S, 3) first: they less the known
    lit-step terms of :meth:`sonoptic.calibration.optical_lighting.LightField.nuisance`.
    """
    from scipy.special import ndtr

    n, k_e = init.shape
    s = np.arange(float(np.floor(lo.min() / step)), float(np.ceil(hi.max() / step)) + 1) * step
    w = ((s[None, :] >= lo[:, None]) & (s[None, :] <= hi[:, None])).astype(np.float64)
    col = _profile_colours(img, centre, normal, s, along)
    if nuisance is not None:
        col = nuisance(s, col)
    n_lin = 1 + 2 * k_e + (1 + k_e if ramp else 0)
    n_par = 3 * n_lin + k_e + 1
    s_ramp = s / max(float(np.abs(s).max()), 1.0)
    sharp = 0.5  # the unblurred part of an edge (backscatter veil, pixel footprint)

    def design(theta: F64) -> tuple[F64, F64, F64, F64]:
        sig = np.exp(theta[:, -1])[:, None, None]
        ds = s[None, :, None] - theta[:, None, :k_e]
        z = ds / sig                                                   # (N, S, K)
        z0 = ds / sharp
        dens = np.exp(-0.5 * z * z) / math.sqrt(2 * math.pi)
        dens0 = np.exp(-0.5 * z0 * z0) / math.sqrt(2 * math.pi)
        x = np.empty((n, s.size, n_lin))  # the columns written in place
        x[:, :, 0] = 1.0
        ndtr(z, out=x[:, :, 1:1 + k_e])
        ndtr(z0, out=x[:, :, 1 + k_e:1 + 2 * k_e])
        if ramp:
            # a lighting gradient across the window: a + r s on the near side, and on
            # the far side the blurred image of the lit step's own slope,
            # G * (s H(s)) / sigma = z Phi(z) + phi(z) per edge
            x[:, :, 1 + 2 * k_e] = s_ramp[None, :]
            x[:, :, 2 + 2 * k_e:] = z * x[:, :, 1:1 + k_e] + dens
        return x, dens, z, dens0

    def linear(x: F64) -> tuple[F64, F64]:
        """Levels (N, 1+2K, 3) and the normal matrix they came from."""
        xw = np.transpose(x * w[:, :, None], (0, 2, 1))
        xtx = xw @ x + 1e-7 * np.eye(n_lin)
        xty = xw @ col
        return np.asarray(np.linalg.solve(xtx, xty), dtype=np.float64), xtx

    def cost(x: F64, lin: F64) -> tuple[F64, F64]:
        """Weighted SSE (N,) and the residuals (N, S, 3)."""
        r = col - x @ lin
        r2 = r[..., 0] * r[..., 0]  # the channels' squares summed in order (a sum over
        r2 += r[..., 1] * r[..., 1]  # a last axis of 3 is slow)
        r2 += r[..., 2] * r[..., 2]
        return np.asarray((r2 * w).sum(axis=1), dtype=np.float64), r

    theta = np.concatenate([init, np.full((n, 1), math.log(sigma or sigma_init))], axis=1)
    n_th = k_e + (0 if sigma else 1)
    if _STEP_KERNEL and k_e <= 4:
        # the same iterations compiled, profile by profile (_kernels.step_fits)
        cur = np.empty(n)
        hess = np.empty((n, n_th, n_th))
        lin = np.empty((n, n_lin, 3))
        _kernels.step_fits(s, np.ascontiguousarray(w), np.ascontiguousarray(col), s_ramp,
                           theta, cur, hess, lin, not sigma, ramp, iters, sharp,
                           math.log(0.7), math.log(_MAX_BLUR_PX))
    else:
        x, dens, z, dens0 = design(theta)
        lin, xtx = linear(x)
        cur, r = cost(x, lin)
        lam = np.full(n, 1e-3)
        hess = np.zeros((n, n_th, n_th))
        for _ in range(iters):
            # variable projection: Gauss-Newton on the offsets (and blur) only, with the
            # Jacobian projected off the span of the per-channel levels (Kaufman)
            sig = np.exp(theta[:, -1])[:, None, None]
            b = lin[:, 1:1 + k_e, :]                                       # (N, K, 3) blurred
            c0 = lin[:, 1 + k_e:1 + 2 * k_e, :]                            # (N, K, 3) sharp
            jt = -((dens / sig)[:, :, :, None] * b[:, None, :, :]
                   + (dens0 / sharp)[:, :, :, None] * c0[:, None, :, :])   # (N, S, K, 3)
            if ramp:
                slope = lin[:, 2 + 2 * k_e:, :]                            # (N, K, 3)
                cdf = x[:, :, 1:1 + k_e]
                jt = jt - (cdf / sig)[:, :, :, None] * slope[:, None, :, :]
            if not sigma:
                js = -np.einsum("nsk,nkc->nsc", dens * z, b)[:, :, None, :]
                if ramp:
                    js = js - np.einsum("nsk,nkc->nsc", z * cdf, slope)[:, :, None, :]
                jt = np.concatenate([jt, js], axis=2)                      # (N, S, K+1, 3)
            xw = x * w[:, :, None]  # xtx and r (N, S, 3) as linear() and cost() left them
            # all three channels' Jacobians at once: (N, S, T * 3)
            jc = jt.reshape(n, s.size, -1)
            coef = np.linalg.solve(xtx, np.transpose(xw, (0, 2, 1)) @ jc)
            jp = np.transpose((jc - x @ coef).reshape(jt.shape), (0, 2, 1, 3)).reshape(
                n, jt.shape[2], -1)                                        # (N, T, S * 3)
            jpw = jp * np.repeat(w, 3, axis=1)[:, None, :]
            hess = jpw @ np.transpose(jp, (0, 2, 1))
            grad = (jpw @ r.reshape(n, -1, 1))[:, :, 0]
            damp = hess + (lam[:, None, None] * np.maximum(
                np.einsum("npp->np", hess), 1e-12)[:, :, None] * np.eye(n_th))
            d_th = np.zeros_like(theta)
            d_th[:, :n_th] = np.linalg.solve(damp, grad[:, :, None])[:, :, 0]
            d_th[:, :k_e] = np.clip(d_th[:, :k_e], -1.0, 1.0)
            d_th[:, -1] = 0.0 if sigma else np.clip(d_th[:, -1], -0.5, 0.5)
            th_new = theta + d_th
            th_new[:, -1] = np.clip(th_new[:, -1], math.log(0.7), math.log(_MAX_BLUR_PX))
            x_new, dens_new, z_new, dens0_new = design(th_new)
            lin_new, xtx_new = linear(x_new)
            c_new, r_new = cost(x_new, lin_new)
            better = c_new < cur
            xtx = np.where(better[:, None, None], xtx_new, xtx)
            r = np.where(better[:, None, None], r_new, r)
            theta = np.where(better[:, None], th_new, theta)
            x = np.where(better[:, None, None], x_new, x)
            dens = np.where(better[:, None, None], dens_new, dens)
            dens0 = np.where(better[:, None, None], dens0_new, dens0)
            z = np.where(better[:, None, None], z_new, z)
            lin = np.where(better[:, None, None], lin_new, lin)
            cur = np.where(better, c_new, cur)
            lam = np.where(better, lam / 3.0, lam * 10.0)
    dof = np.maximum(3 * w.sum(axis=1) - n_par, 1.0)
    var = cur / dof
    se = np.sqrt(np.maximum(var * _pinv00(hess), 0.0))
    contrast = np.linalg.norm(lin[:, 1, :] + lin[:, 1 + k_e, :], axis=1)
    snr = contrast / np.sqrt(np.maximum(var, 1e-12))
    off = theta[:, 0].copy()
    bad = (off < lo + 0.5) | (off > hi - 0.5) | ~np.isfinite(off)
    off[bad] = np.nan
    return off, se, snr, np.exp(theta[:, -1])


#: Largest condition number of a 2 x 2 Hessian whose pseudo-inverse
#: :func:`_pinv00` takes in closed form (its rounding then stays far below 1e-9 of it).
_PINV_CLOSED_COND = 1e6


def _pinv00(hess: F64) -> F64:
    """``numpy.linalg.pinv(hess)[:, 0, 0]`` of a stack (N, T, T) of symmetric
    positive semi-definite matrices: for T = 1 and well-conditioned T = 2 in closed form
    (``pinv`` runs an SVD per matrix), the rest by ``pinv``."""
    n, t = hess.shape[:2]
    if t > 2 or n == 0:
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.asarray(np.linalg.pinv(hess)[:, 0, 0], dtype=np.float64)
    out = np.empty(n)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        if t == 1:
            h = hess[:, 0, 0]
            easy = np.isfinite(h) & (h > 0)
            out[easy] = 1.0 / h[easy]
        else:
            # scaled by the larger diagonal entry (no under- or overflow); the condition
            # number is at most trace^2 / det
            sc = np.maximum(hess[:, 0, 0], hess[:, 1, 1])
            a, b, c = hess[:, 0, 0] / sc, hess[:, 0, 1] / sc, hess[:, 1, 1] / sc
            det = a * c - b * b
            easy = (np.isfinite(sc) & (sc > 0) & (a > 0) & (c > 0) & (det > 0)
                    & (hess[:, 0, 1] == hess[:, 1, 0])
                    & ((a + c) ** 2 < _PINV_CLOSED_COND * det))
            out[easy] = c[easy] / (sc[easy] * det[easy])
        rest = ~easy
        if rest.any():
            out[rest] = np.linalg.pinv(hess[rest])[:, 0, 0]
    return out


def _lsq_residual(ata: list[list[F64]], atb: list[F64], yy: F64) -> F64:
    """``yy - sum_c atb_c^T ata^-1 atb_c``: the residual of linear least squares from its
    normal equations, for stacks of small systems (``ata[i][j]``, i >= j, the lower
    triangle, each (...); ``atb[i]`` (..., C)), by a Cholesky factorization written
    out over the stack (``numpy.linalg.solve`` calls LAPACK once per system)."""
    m = len(atb)
    low: list[list[F64]] = [[] for _ in range(m)]
    for j in range(m):
        v = ata[j][j].copy()
        for k in range(j):
            v -= low[j][k] * low[j][k]
        d = np.sqrt(np.maximum(v, 1e-300))
        for i in range(j + 1, m):
            x = ata[i][j].copy()
            for k in range(j):
                x -= low[i][k] * low[j][k]
            low[i].append(x / d)
        low[j].append(d)
    out = yy - np.zeros(ata[0][0].shape)
    z: list[F64] = []
    for i in range(m):
        # the channels as the leading axis (a sum over a last axis of 3 is slow)
        x = np.moveaxis(atb[i], -1, 0).copy()
        for k in range(i):
            x -= low[i][k] * z[k]
        x /= low[i][i]
        z.append(x)
        sq = x[0] * x[0]
        for c in range(1, x.shape[0]):
            sq += x[c] * x[c]
        out -= sq
    return out


def _band_lattice(s: F64, w: F64, col: F64, yy: F64, u0: F64, n_g: int, sep: F64,
                  sigma: float, sharp: float, step: float) -> F64:
    """Residual (N, n_g) of the band model at the offsets ``u0 + g * step`` (a whole
    sample step apart), on profiles sampled at ``s`` (N, S) one step apart.

    At such offsets every design column is one per-profile sequence shifted by one
    sample per offset: the blurred steps are evaluated once per profile, the normal
    matrices come from running sums over each profile's window (``w``: one contiguous
    run of samples) and the right-hand sides are sliding dot products.
    """
    from scipy.special import ndtr

    n, n_s = s.shape
    if _BAND_KERNEL:
        # the same running-sum scheme compiled (this five-column model only)
        j_lo = np.argmax(w > 0, axis=1).astype(np.intp)
        out = np.empty((n, n_g))
        _kernels.band_lattice(s, j_lo, j_lo + (w > 0).sum(axis=1).astype(np.intp), col, yy,
                              sep, np.ascontiguousarray(u0, dtype=np.float64), sigma, sharp,
                              step, out)
        return out
    # design column value of sample j at offset g: tab[..., j - g + n_g - 1]
    d = (s[:, :1] - u0[:, None]) + np.arange(-(n_g - 1), n_s, dtype=np.float64) * step
    tab = np.empty((n, 5, d.shape[1]))
    tab[:, 0] = 1.0
    ndtr(d / sigma, out=tab[:, 1])
    ndtr(d / sharp, out=tab[:, 3])
    d -= sep[:, None]
    ndtr(d / sigma, out=tab[:, 2])
    ndtr(d / sharp, out=tab[:, 4])
    ia, ib = np.triu_indices(5)
    n_l = d.shape[1] + 1
    cum = np.zeros((n, ia.size, n_l))
    prod = np.empty((n, ia.size, d.shape[1]))
    for p_, (i, j) in enumerate(zip(ia.tolist(), ib.tolist(), strict=True)):
        if i == 0:
            prod[:, p_] = tab[:, j]  # times the constant column's 1
        else:
            np.multiply(tab[:, i], tab[:, j], out=prod[:, p_])
    np.cumsum(prod, axis=2, out=cum[..., 1:])
    j_lo = np.argmax(w > 0, axis=1)
    j_hi = j_lo + (w > 0).sum(axis=1)                        # one past the window
    g = np.arange(n_g)
    # the running sums at each window's ends, by flat indices into ``cum``
    base = (np.arange(n)[:, None] * ia.size + np.arange(ia.size)[None, :])[:, :, None] * n_l
    i_lo = base + (j_lo[:, None] - g[None, :] + n_g - 1)[:, None, :]
    i_hi = base + (j_hi[:, None] - g[None, :] + n_g - 1)[:, None, :]
    cum_f = cum.reshape(-1)
    sums = cum_f[i_hi] - cum_f[i_lo]                         # (N, 15, G)
    ata = [[sums[:, int(np.flatnonzero((ia == min(i, j)) & (ib == max(i, j)))[0])]
            + (1e-7 if i == j else 0.0) for j in range(i + 1)] for i in range(5)]
    win = np.lib.stride_tricks.sliding_window_view(tab, n_s, axis=2)   # (N, 5, G, S)
    xty = (win @ (w[:, :, None] * col)[:, None])[:, :, ::-1]         # (N, 5, G, 3)
    return _lsq_residual(ata, [xty[:, i] for i in range(5)], yy[:, None])


def _fit_band(img: F32, centre: F64, normal: F64, lo: F64, hi: F64, sep: F64, *,
              sigma: float, step: float = 1.0, along: int = 2, ramp: bool = False,
              nuisance: Callable[[F64, F64], F64] | None = None) -> tuple[F64, F64, F64]:
    """Fit two blurred steps a known distance ``sep`` apart (the frame band) to every
    profile: ``a + sum_k [b_k Phi((s - u - d_k) / sigma) + c_k Phi((s - u - d_k) / 0.5)]``
    with ``d = (0, sep)`` and the blur fixed; only the offset ``u`` of the first edge is
    free.

    Under a blur comparable to the band's width its two edges merge into one bump whose
    centre is well determined but whose width is not: with both offsets free their
    difference takes up the noise (0.4-1.3 px standard errors in hazy water). The width
    comes from the phantom description through the homography. ``u`` is found by a
    coarse then a fine scan (levels linear, per channel), the minimum located by a
    parabola; its standard error from the curvature of the residual. Of the coarse
    offsets only the few that the residual at whole-sample offsets (a fraction of the
    cost: :func:`_band_lattice`) ranks best are evaluated exactly. Returns the offset
    (NaN when rejected), its standard error and the first edge's contrast-to-noise ratio.
    With ``ramp``, the lighting gradient across the window is modelled as in
    :func:`_fit_steps`: per channel a ramp ``r s`` and per edge a level times
    ``z Phi(z) + phi(z)`` (``z`` the edge's blurred coordinate); the coarse offsets are then
    all evaluated (the whole-sample preselection knows only the constant model).
    ``nuisance`` as in :func:`_fit_steps`.
    """
    from scipy.special import ndtr

    n = centre.shape[0]
    # every profile sampled on its own window (the sample grid multiples of ``step``)
    k0 = np.floor(lo / step)
    n_s = int((np.ceil(hi / step) - k0).max()) + 1 if n else 1
    s = (k0[:, None] + np.arange(n_s, dtype=np.float64)[None, :]) * step    # (N, S)
    w = ((s >= lo[:, None]) & (s <= hi[:, None])).astype(np.float64)
    col = _profile_colours(img, centre, normal, s, along)
    if nuisance is not None:
        col = nuisance(s, col)
    sharp = 0.5
    yy = np.einsum("ns,nsc,nsc->n", w, col, col)
    n_lin = 7 if ramp else 5
    eye5 = 1e-7 * np.eye(n_lin)
    s_ramp = s / np.maximum(np.abs(s).max(axis=1, keepdims=True), 1.0)

    # the unblurred steps differ from 0 / 1 (by < 1e-23) only within 10 sharp sigmas
    near = np.arange(-math.ceil(10 * sharp / step) - 1, math.ceil(10 * sharp / step) + 2)

    def sharp_steps(d: F64, out: F64) -> None:
        """``ndtr(d / sharp)`` into ``out`` (N, G, S), ``d`` offsets one step apart."""
        np.greater(d, 0.0, out=out)
        # flat indices (a gather / scatter by rows, cheaper than the *_along_axis calls)
        r = np.arange(d.shape[0] * d.shape[1])[:, None]
        j = np.clip(np.rint(-d[:, :, 0] / step).astype(np.int64).reshape(-1, 1) + near,
                    0, n_s - 1)
        o2 = out.reshape(-1, n_s)
        o2[r, j] = ndtr(d.reshape(-1, n_s)[r, j] / sharp)
        if not np.shares_memory(o2, out):
            out[...] = o2.reshape(out.shape)

    def scan(u: F64, levels: bool = True, rows: NDArray[np.bool_] | None = None
             ) -> tuple[F64, F64]:
        """SSE (N, G) and linear levels (N, G, 5, 3; empty unless ``levels``, and
        only those of the middle offset, zeros elsewhere) at offsets ``u`` (N, G);
        with ``rows``, of those profiles only."""
        s_, w_, col_, yy_, sep_ = ((s, w, col, yy, sep) if rows is None else
                                   (s[rows], w[rows], col[rows], yy[rows], sep[rows]))
        mid = u.shape[1] // 2
        sse_k: F64 | None = None
        if _BAND_KERNEL:
            # the same residuals, compiled (the design formed sample by sample inside
            # each window: no (N, G, 5|7, S) arrays); the lit model (``ramp``) has its
            # own kernel with the two more columns
            j_lo = np.argmax(w_ > 0, axis=1).astype(np.intp)
            j_hi = j_lo + (w_ > 0).sum(axis=1).astype(np.intp)
            sse_k = np.empty(u.shape)
            if ramp:
                _kernels.band_sse_lit(s_, j_lo, j_hi, col_, yy_, sep_, np.ascontiguousarray(u),
                                      np.ascontiguousarray(s_ramp if rows is None
                                                           else s_ramp[rows]),
                                      sigma, sharp, step, int(near[-1]), sse_k)
            else:
                _kernels.band_sse(s_, j_lo, j_hi, col_, yy_, sep_, np.ascontiguousarray(u),
                                  sigma, sharp, step, int(near[-1]), sse_k)
            if not levels:
                return sse_k, col_[:0]
            u = u[:, mid:mid + 1]  # the design below only for the levels
        d1 = s_[:, None, :] - u[:, :, None]                            # (N, G, S)
        x = np.empty(d1.shape[:2] + (n_lin, n_s))                      # (N, G, 5|7, S)
        x[:, :, 0] = w_[:, None, :]
        ndtr(d1 / sigma, out=x[:, :, 1])
        sharp_steps(d1, x[:, :, 3])
        if ramp:
            # one lit-slope term at the band's middle (its edges are closer than the blur)
            z = (d1 - 0.5 * sep_[:, None, None]) / sigma
            x[:, :, 6] = z * ndtr(z) + np.exp(-0.5 * z * z) / math.sqrt(2 * math.pi)
            x[:, :, 5] = (s_ramp if rows is None else s_ramp[rows])[:, None, :]
        d1 -= sep_[:, None, None]
        ndtr(d1 / sigma, out=x[:, :, 2])
        sharp_steps(d1, x[:, :, 4])
        # the window's weights are 0 / 1: x zeroed outside it is its weighted copy too
        x[:, :, 1:] *= w_[:, None, None, :]
        xtx = x @ np.swapaxes(x, 2, 3) + eye5
        xty = x @ col_[:, None]                                         # (N, G, 5, 3)
        if sse_k is not None:
            lin = np.zeros(sse_k.shape + (n_lin, 3))
            lin[:, mid] = np.linalg.solve(xtx[:, 0], xty[:, 0])
            return sse_k, lin
        sse = _lsq_residual([[xtx[..., i, j] for j in range(i + 1)] for i in range(n_lin)],
                            [xty[..., i, :] for i in range(n_lin)], yy_[:, None])
        if not levels:
            return sse, xty[:0]
        # the levels are read at the parabola's vertex only, the middle offset (k = 1)
        lin = np.zeros(xty.shape)
        lin[:, mid] = np.linalg.solve(xtx[:, mid], xty[:, mid])
        return sse, lin

    # the first edge's offset, scanned where both edges stay inside the window
    u_lo = lo + 0.5 - np.minimum(sep, 0.0)
    u_hi = hi - 0.5 - np.maximum(sep, 0.0)
    rows = np.arange(n)
    # coarse to fine: offsets across the window, then about the best so far
    du = (u_hi - u_lo) / (_BAND_SCAN[0] - 1)
    uf = u_lo[:, None] + np.linspace(0.0, 1.0, _BAND_SCAN[0])[None, :] * (u_hi - u_lo)[:, None]
    if _BAND_PRESELECT and not ramp:
        # the residual on offsets a whole sample apart costs a fraction of the scan's;
        # interpolated at the scan's offsets it names the few worth evaluating exactly
        g_n = int(np.ceil(float(np.max(u_hi - u_lo, initial=0.0)) / step)) + 2
        lat = _band_lattice(s, w, col, yy, u_lo - step, g_n, sep, sigma, sharp, step)
        pos = np.clip((uf - u_lo[:, None]) / step + 1.0, 0.0, g_n - 1.0)
        i0 = np.minimum(np.floor(pos).astype(np.int64), g_n - 2)
        fr = pos - i0
        approx = ((1.0 - fr) * np.take_along_axis(lat, i0, axis=1)
                  + fr * np.take_along_axis(lat, i0 + 1, axis=1))
        order = np.argsort(approx, axis=1)
        sse = np.full(uf.shape, np.inf, dtype=np.float64).reshape(n, -1)
        # where the scan's offsets are closer than a sample step the interpolation ranks
        # them less well: as many more as they are closer; in windows so small that
        # they are closer than 3/4 of a step (low resolutions) all of them
        for grp in (du >= step, (du < step) & (du >= 0.75 * step), du < 0.75 * step):
            if not grp.any():
                continue
            k_g = int(min(uf.shape[1], max(_BAND_PRESELECT, math.ceil(
                _BAND_PRESELECT * step / float(du[grp].min())))))
            if float(du[grp].min()) < 0.75 * step:
                k_g = uf.shape[1]
            pick = order[grp, :k_g]
            part = np.full((int(grp.sum()), uf.shape[1]), np.inf)
            np.put_along_axis(part, pick, scan(np.take_along_axis(uf[grp], pick, axis=1),
                                               levels=False, rows=grp)[0], axis=1)
            sse[grp] = part
    else:
        sse, lin = scan(uf, levels=False)
    for n_g in _BAND_SCAN[1:]:
        fine = np.linspace(-1.0, 1.0, n_g)
        uf = uf[rows, np.argmin(sse, axis=1)][:, None] + fine[None, :] * du[:, None]
        du = du * (fine[1] - fine[0])
        sse, lin = scan(uf, levels=False)
    h_u: F64 | float = du
    k = np.ones(n, int)
    for _ in range(2):
        # a parabola through the best three, then through three 0.1 px apart about its
        # minimum (the offset and the curvature, whence the standard error)
        k = np.clip(np.argmin(sse, axis=1), 1, sse.shape[1] - 2)
        y0, y1, y2 = sse[rows, k - 1], sse[rows, k], sse[rows, k + 1]
        den = y0 - 2 * y1 + y2
        good = den > 0
        shift = np.clip(np.where(good, 0.5 * (y0 - y2) / np.where(good, den, 1.0), 0.0), -1, 1)
        off = uf[rows, k] + shift * h_u
        if isinstance(h_u, float):
            break
        h_u = 0.1
        uf = off[:, None] + np.array([-0.1, 0.0, 0.1])[None, :]
        sse, lin = scan(uf)
    sse0 = y1 - 0.25 * (y0 - y2) * shift
    dof = np.maximum(3 * w.sum(axis=1) - (3 * n_lin + 1), 1.0)
    var = np.maximum(sse0, 1e-12) / dof
    curv = np.where(good, den / np.maximum(h_u * h_u, 1e-12), np.nan)   # d2 SSE / du2
    with np.errstate(invalid="ignore", divide="ignore"):
        se = np.sqrt(2.0 * var / curv)
    lk = lin[rows, k]                                                   # (N, 5, 3)
    contrast = np.linalg.norm(lk[:, 1, :] + lk[:, 3, :], axis=1)
    snr = contrast / np.sqrt(var)
    bad = ~good | (off < u_lo) | (off > u_hi) | ~np.isfinite(off)
    off[bad] = np.nan
    se[bad] = np.nan
    return off, se, snr


_PER_PLATE = 6
#: Fit the frame band with its known width (False: both of its edges free).
_BAND_TIED = True
#: Most lines (each side) a profile averages along its edge.
_ALONG_MAX = 50
#: Offsets scanned by the band fit: across the window, then about the best.
_BAND_SCAN = (25, 9)
#: Of the band fit's coarse offsets, evaluate only this many (those with the lowest
#: residual interpolated from whole-sample offsets; proportionally more where they are
#: closer than a sample step, all below 3/4 of a step); 0: all.
_BAND_PRESELECT = 4
#: The band fit's residual-only scans by the compiled kernel
#: (:func:`sonoptic.calibration._kernels.band_sse`; False: the NumPy path, which gives
#: the same residuals to rounding).
_BAND_KERNEL = True
#: Run the step fits' iterations compiled (``_kernels.step_fits``; False: NumPy).
_STEP_KERNEL = True
#: Build the profiles' sample points and line means compiled (``_kernels.profile_points``,
#: ``_kernels.line_means``: the same values; False: NumPy).
_PROFILE_KERNEL = True
#: Sample bilinear colours by the compiled sampler (``_kernels.sample_points``,
#: ``_kernels.profile_colours``: ``cv2.remap``'s arithmetic, checked against it once per
#: process, :func:`_remap_mode`; False: ``cv2.remap``).
_SAMPLE_KERNEL = True
#: The outline fit's sample points and station gradients compiled
#: (``_kernels.outline_points``, ``outline_gradients``: the same values; False: NumPy).
_OUTLINE_KERNEL = True
#: Run the lit colour fits compiled (``_kernels.lit_fits``; False: NumPy).
_LIT_KERNEL = True
#: The edge offsets' template scan per blur compiled (``_kernels.edge_scan``: the same
#: values; False: NumPy).
_EDGE_KERNEL = True
#: The candidates' gradient medians by :func:`_kernels.order_stats_f32`.
_MEDIAN_KERNEL = True
_PASSES = 3
#: A grid pass is repeated when the homography through its corners moves the predicted
#: nodes by more than this fraction of the profile half-window.
_REPASS_CAPS = 0.1
#: Largest edge blur (sigma, px) the profile model fits.
_MAX_BLUR_PX = 40.0
#: Profile windows and the gap they keep from a corner, in units of the image's edge
#: blur: a blurred step needs about +-3 sigma to show both of its levels, and a profile
#: closer than ~2.5 sigma to a corner already sees the crossing edge.
_CAP_BLURS, _MARGIN_BLURS = 3.0, 2.5
#: Bounds of those windows and gaps (and of the blur probe's windows) in plates.
_CAP_PLATES, _MARGIN_PLATES, _PROBE_CAP_PLATES = 0.4, 0.3, 0.4
#: From this edge blur (sigma, px, of the previous pass) on, the single-edge and
#: multi-edge profile fits also model a lighting gradient across the window (turbid
#: water: blur 10-20 px, the rig's lights falling off across the phantom). A blurred
#: lit step ``G * ((l0 + l1 s) H(s - s0))`` is not a blurred step plus a ramp: its
#: slope term shifts the apparent edge by ``sigma**2 l1 / l0`` (a few tenths of a pixel
#: at 15 px blur; ~1 px in the unit test), which the constant-level model took for the
#: edge. The lit model has 3 + 3K more levels per profile, so it pays only where the
#: bias exceeds the noise it adds: from 8 px on it cut the toe-in set's RMS (true
#: outline) 0.71 -> 0.53 px, but at 1280 x 720 (blur 8-12 px) it found 244 instead of
#: 305 corners and one 3.4 px off; from 12 px on (1080p beyond ~3 m) the 720p renders
#: are as before (309 corners, 0.44 px). The tank and harbour sets never reach it
#: (bit-identical corners). Measured in docs/calibration.md (Known limits, turbid).
_RAMP_ABOVE = 12.0
#: From this edge blur (px) on, the grid lines are fitted straight after the
#: undistortion instead of as parabolas: with edge points scattered by ~0.5 px the
#: parabola's extrapolation to the line ends costs more than the residual distortion it
#: takes up (true outline, toe-in turbid set, every 2nd pose: 67.6 -> 70.8 % found,
#: RMS 0.63 -> 0.57 px; default-rig turbid 48.1 -> 51.0 %, 0.58 -> 0.53 px).
_STRAIGHT_ABOVE = 12.0
#: In the lit model's passes (``_RAMP_ABOVE``) a single edge's free blur is poorly
#: determined (a ramp and a lit-slope term, windows of +-2-3 blurs): the median over the
#: view ran away to the ``_MAX_BLUR_PX`` clamp (40 px for a true 16-20 px at 4-4.5 m)
#: and then fixed the frame band's and the multi-edge profiles' blur and the next pass's
#: start. A pass median above this factor times the blur it started from (the blur
#: probe's for the first pass -- single edges in windows as wide as the plates allow --
#: the previous pass's after it) is not used, nor one from fewer than 5 good single
#: edges: such a pass keeps the blur it started from (a measured value, not a guess).
_LIT_BLUR_RUNAWAY = 1.5
#: Below ``_RAMP_ABOVE`` (constant-level profiles), take the lit-step terms of the view's
#: lighting field off every profile before its fit
#: (:mod:`sonoptic.calibration.optical_lighting`): one field per view from all the plates'
#: interiors, known coefficients per edge (docs/calibration.md, optical corners).
_LIGHT_FIELD = True
#: ... also off the frame band's tied two-edge profiles (:func:`_fit_band`). Off: on the
#: harbour rig it lost 35 corners (the mosaic border next to the frame: sigma_px 0.14 ->
#: 1.25 px in a 6 m view) for no gain in the focal lengths; the single and multi-edge
#: profiles carry the correction.
_LIGHT_BAND = False
#: A profile whose edge was found more than this many pixels from where the homography
#: predicted it (the coarse first passes) is refitted with the lighting terms moved there
#: (closer, the misplaced terms cost ~(offset / blur)**2 / 2 of the correction).
_LIGHT_REFIT_PX = 2.0
#: In the lit passes (``_RAMP_ABOVE``) a single edge found more than this many pixels
#: from its prediction is fitted on from where it was found: the fit's offset steps are
#: clipped to 1 px, so its 5 steps reach 5 px, and an outline 5-7 px off (turbid water
#: at 3.5-4 m) left whole views' first-pass edges short of the true ones.
_LIT_REFIT_PX = 3.0
#: Whether such a refit is kept only where it is no less well determined than the first
#: fit (against one that wandered to a neighbouring edge). Off: on the toe-in turbid set
#: it raised the RMS from 0.254 to 0.270 px (the refits' larger standard errors are the
#: wider blur they find, not a wrong edge; the tied lines' tests catch those).
_LIT_REFIT_BETTER = False
#: From this edge blur (px, the grid pass's starting blur) on, the corners found by
#: their own two lines are replaced by the nodes of ONE homography fitted to all the
#: grid lines' undistorted edge points (:mod:`sonoptic.calibration.optical_tied`), where
#: the two agree within ``_TIED_AGREE`` times their combined sigma: in turbid blur the
#: local corner is a factor 2-5 above what the whole view's lines determine
#: (benchmarks/bound_optical_corners.py). Clear and harbour water stay below it.
_TIED_FROM = 8.0
_TIED_AGREE = 3.0
#: Floor (px) added to a tied corner's propagated sigma, as to the local corners': the
#: nodes' model error below what the fit resolves.
_TIED_FLOOR = 0.02
#: ... and a corner of the last grid pass farther than this (px) from the tied one is
#: not reported (in a 3.5 m toe-in view whose first-pass edges locked on the wrong
#: edges, 9 corners 7.8 px off passed the homography test: consistent among themselves).
_TIED_DROP_PX = 3.0
#: Factor on a tied corner's propagated sigma for the reported ``sigma_px`` (0: as the
#: local corners, with the blur and lighting inflations).
_TIED_SIGMA = 1.0
#: The blur probe's single edges start from 1.5 px and take 5 damped steps of at most a
#: factor e**0.5 in blur: a blur of 15-18 px (turbid water at 3.5-4 m, 1080p) is at the
#: end of their reach, and there the probe's median came out at 2-10 px in a third of
#: the views (toe-in turbid: 2.2, 4.0, 7.2, 9.4, 9.6 px for a true 14-16 px), so the
#: first pass ran with windows, lighting terms and the constant/lit switch of the wrong
#: blur and lost whole views. When the first pass's own single edges show more than this
#: factor times the probe's blur (and at least ``_PROBE_CHECK_FROM``), the probe is
#: continued from theirs (at most ``_PROBE_FROM_PLATES`` plates) and the pass redone at
#: its result, unless the continued probe ran on (``_PROBE_RUNON``); once per view.
_PROBE_CHECK = 1.5
_PROBE_FROM_PLATES = 0.2
#: ... only where that pass's blur is this large (px: turbid water; the probe's reach
#: is not in question at the tank's and the harbour's 1-7 px).
_PROBE_CHECK_FROM = 8.0
#: ... and its result is used only when within this factor of the blur it was continued
#: from (a constant-level probe started high can run on to the clamp in a lighting
#: gradient).
_PROBE_RUNON = 1.5
# Measured scatter / propagated sigma of the corners (pulls against the simulator's
# ground truth over the 28 article poses x 2 cameras at 1080p, two noise seeds: per-axis
# pull SD 1.03-1.09, 93 % within 2 sigma; x 1.1 gives 94.8-95.2 % -- docs/calibration.md).
_SIGMA_SCALE = 1.1
#: Where the image's edge blur exceeds this fraction of a plate (hazy water: forward
#: scattering), the corners scatter more than their fits propagate: the reported
#: ``sigma_px`` is multiplied by ``1 + _BLUR_SIGMA_GAIN * (blur / plate - _BLUR_SIGMA_FROM)``.
#: Measured against the simulator's truth (per-coordinate pulls): blur / plate 0.03-0.08
#: (median 0.04-0.05) on the tank sets and the harbour rig without forward scattering,
#: 95.7-97.4 % within 2 sigma unscaled; 0.06-0.15 (median 0.08-0.09) in harbour water at
#: 1080p and 640x360, 90.4-92.6 % unscaled, 96.1-96.9 % scaled (docs/calibration.md).
_BLUR_SIGMA_FROM, _BLUR_SIGMA_GAIN = 0.05, 10.0


#: Below ``_RAMP_ABOVE`` the profiles are fitted with constant levels, which a lighting
#: gradient biases by about ``blur**2 l1 / l0`` (see ``_RAMP_ABOVE``). From an edge blur of
#: ``_LIT_BIAS_FROM`` px on (turbid water; the tank and harbour sets stay below 7.5 px) that
#: bias is added to ``sigma_px`` in quadrature as ``_LIT_BIAS_GAIN * blur**2 / plate``
#: (a lighting change of 0.4 of its level per plate): on the toe-in turbid set at 2.5-3 m
#: (blur 8-12 px) 78.7 % of the coordinates were within 2 sigma, 95.5 % with it
#: (docs/calibration.md, Known limits).
_LIT_BIAS_FROM, _LIT_BIAS_GAIN = 8.0, 0.4


def _lit_bias_px(blur: float | None, plate_px: float, *, ramp: bool) -> float:
    """The constant-level profiles' lighting bias (px) added to ``sigma_px`` at an edge
    blur ``blur`` (px) and a plate size ``plate_px`` (see ``_LIT_BIAS_FROM``); none when
    the profiles were fitted with the lit model (``ramp``: the grid pass's own switch, on
    the blur it started from)."""
    if ramp or blur is None or not plate_px > 0 or blur < _LIT_BIAS_FROM:
        return 0.0
    return _LIT_BIAS_GAIN * blur * blur / plate_px


def _blur_sigma_scale(blur: float | None, plate_px: float) -> float:
    """Factor on the reported ``sigma_px`` for an edge blur ``blur`` (px) at a plate size
    of ``plate_px`` (see ``_BLUR_SIGMA_FROM``)."""
    if blur is None or not plate_px > 0 or not math.isfinite(blur):
        return 1.0
    return 1.0 + _BLUR_SIGMA_GAIN * max(0.0, blur / plate_px - _BLUR_SIGMA_FROM)


def _pass_windows(blur: float | None, cap0: float, margin0: float, plate_px: float
                  ) -> tuple[float, float]:
    """A grid pass's profile half-window and corner gap (px) for the edge blur ``blur``
    from the plate-sized defaults ``cap0``, ``margin0`` (widened, see ``_CAP_BLURS``)."""
    if not _widen(blur, cap0, margin0):
        return cap0, margin0
    assert blur is not None
    return (float(min(max(cap0, _CAP_BLURS * blur), _CAP_PLATES * plate_px)),
            float(min(max(margin0, _MARGIN_BLURS * blur), _MARGIN_PLATES * plate_px)))


def _widen(blur: float | None, cap: float, margin: float) -> bool:
    """Whether an edge blur ``blur`` (px) needs wider profile windows or corner gaps."""
    return blur is not None and (_CAP_BLURS * blur > cap or _MARGIN_BLURS * blur > margin)


def _grid_runs(model: TargetModel) -> list[tuple[int, int, list[tuple[int, int]]]]:
    """Grid lines as ``(axis, index, runs)``: axis 0 a row of nodes (horizontal), 1 a
    column; ``runs`` the ``(first, last)`` segment indices of every stretch along which
    the same two different cells flank the line."""
    cells = model.cells
    ni, nj = model.node_shape
    out = []
    for axis, n_lines, n_seg in ((0, ni, nj - 1), (1, nj, ni - 1)):
        for idx in range(n_lines):
            flanks = []
            for g in range(n_seg):
                if axis == 0:
                    flanks.append((str(cells[idx, g + 1]), str(cells[idx + 1, g + 1])))
                else:
                    flanks.append((str(cells[g + 1, idx]), str(cells[g + 1, idx + 1])))
            runs: list[tuple[int, int]] = []
            g = 0
            while g < n_seg:
                if flanks[g][0] == flanks[g][1]:
                    g += 1
                    continue
                e = g
                while e + 1 < n_seg and flanks[e + 1] == flanks[g]:
                    e += 1
                runs.append((g, e))
                g = e + 1
            if runs:
                out.append((axis, idx, runs))
    return out


def _line_plane(model: TargetModel, axis: int, idx: int, t: F64) -> F64:
    """Plane points of grid line (axis, idx) at running coordinate(s) ``t``."""
    t = np.asarray(t, dtype=np.float64)
    out = np.empty(t.shape + (2,))
    out[..., 1 - axis] = model.breaks_v_top_down[idx] if axis == 0 else model.breaks_u[idx]
    out[..., axis] = t
    return out


def _grid_profiles(model: TargetModel, img: F32, hom: F64, lines: list[
        tuple[int, int, list[tuple[int, int]]]], *, cap: float, margin: float,
        blur_init: float | None = None, probe: bool = False,
        probe_from: float | None = None) -> _Profiles:
    """Sample and fit edge profiles along every run of every grid line.

    With ``probe``, only the single edges are fitted (for the image's blur), their free
    blur starting from ``probe_from`` (default 1.5 px).
    """
    h, w = img.shape[:2]
    bu, bv = model.breaks_u, model.breaks_v_top_down
    edge_sets: dict[tuple[int, int], NDArray[np.bool_]] = {}  # segments carrying an edge
    n_seg_max = max(bu.size, bv.size)
    for axis, idx, runs in lines:
        on = np.zeros(n_seg_max, bool)
        for a, b in runs:
            on[a:b + 1] = True
        edge_sets[(axis, idx)] = on
    spacing = max(4.0, _plate_px(model, hom) / _PER_PLATE)
    # every profile averages the lines along the edge up to its neighbours' (all pixels)
    along = int(min(max(2, round(0.5 * spacing - 0.5)), _ALONG_MAX))
    # one row per run of a grid line: its line, axis, the line's fixed plane coordinate,
    # its running-coordinate span and first/last segment; per run the parallel lines
    # that carry an edge (their fixed coordinate and, per segment, whether they do)
    run_rows = []
    par_of: list[list[int]] = []
    for li, (axis, idx, runs) in enumerate(lines):
        brk = bu if axis == 0 else bv
        other = bv if axis == 0 else bu
        par = [jdx for jdx in range(other.size) if jdx != idx
               and (axis, jdx) in edge_sets and edge_sets[(axis, jdx)].any()]
        for a, b in runs:
            run_rows.append((li, axis, float(other[idx]), float(brk[a]), float(brk[b + 1]),
                             a, b))
            par_of.append(par)
    n_par = max(2, max((len(q) for q in par_of), default=0))
    n_r = len(run_rows)
    r_line = np.array([r[0] for r in run_rows], dtype=np.int64)
    r_axis = np.array([r[1] for r in run_rows], dtype=np.int64)
    r_fix = np.array([r[2] for r in run_rows])
    r_t0 = np.array([r[3] for r in run_rows])
    r_t1 = np.array([r[4] for r in run_rows])
    r_a = np.array([r[5] for r in run_rows], dtype=np.int64)
    r_b = np.array([r[6] for r in run_rows], dtype=np.int64)
    par_fix = np.zeros((n_r, n_par))
    par_on = np.zeros((n_r, n_par, n_seg_max), bool)
    for ri, (row, par) in enumerate(zip(run_rows, par_of, strict=True)):
        other = bv if row[1] == 0 else bu
        for qi, jdx in enumerate(par):
            par_fix[ri, qi] = other[jdx]
            par_on[ri, qi] = edge_sets[(row[1], jdx)]

    def plane(axis: NDArray[np.int64], fix: F64, tt: F64) -> F64:
        out = np.empty(np.broadcast_shapes(axis.shape, tt.shape) + (2,))
        ax0 = np.broadcast_to(axis == 0, out.shape[:-1])
        out[..., 0] = np.where(ax0, tt, fix)
        out[..., 1] = np.where(ax0, fix, tt)
        return out

    ends = _apply_h(hom, plane(r_axis[:, None], r_fix[:, None],
                               np.stack([r_t0, r_t1], axis=1)).reshape(-1, 2)).reshape(-1, 2, 2)
    length = np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1)
    ok_r = length > 2 * margin + 1
    with np.errstate(invalid="ignore", divide="ignore"):
        n_t = np.where(ok_r, np.maximum(2, np.ceil((length - 2 * margin) / spacing) + 1), 0
                       ).astype(np.int64)
    # every sample: its run and its place along the run
    rr = np.repeat(np.arange(n_r), n_t)
    kk = np.arange(rr.size) - np.repeat(np.cumsum(n_t) - n_t, n_t)
    f_lo, f_hi = margin / length[rr], 1 - margin / length[rr]
    frac = f_lo + kk * ((f_hi - f_lo) / (n_t[rr] - 1))
    frac = np.where(kk == n_t[rr] - 1, f_hi, frac)
    tt = r_t0[rr] + frac * (r_t1[rr] - r_t0[rr])
    ax = r_axis[rr]
    # the segment of each sample (breaks ascend along u, descend along v)
    segs = np.where(ax == 0, np.searchsorted(bu, tt) - 1, np.searchsorted(-bv, -tt) - 1)
    segs = np.clip(segs, r_a[rr], r_b[rr])
    cc = _apply_h(hom, plane(ax, r_fix[rr], tt))
    c2s = _apply_h(hom, plane(ax, r_fix[rr], tt + 1e-3 * np.sign(r_t1[rr] - r_t0[rr])))
    dv = (c2s - cc) / np.maximum(np.linalg.norm(c2s - cc, axis=1), 1e-12)[:, None]
    nvs = np.stack([-dv[:, 1], dv[:, 0]], axis=1)
    # signed distances (along the normal) to the parallel lines at each sample, where
    # those carry an edge; the nearest two on either side
    q = _apply_h(hom, plane(ax[:, None], par_fix[rr], np.broadcast_to(tt[:, None], (
        tt.size, n_par))).reshape(-1, 2)).reshape(tt.size, n_par, 2) - cc[:, None, :]
    dd = q[..., 0] * nvs[:, None, 0] + q[..., 1] * nvs[:, None, 1]        # (T, P)
    carry = par_on[rr, :, segs]                                         # (T, P)
    near = np.empty((2, n_par, tt.size))                                # (side, rank, T)
    near[0] = np.where(carry & (dd > 0), dd, np.inf).T
    near[1] = np.where(carry & (dd < 0), -dd, np.inf).T
    near.sort(axis=1)
    d1, d2 = near[:, 0], near[:, 1]                                     # (2, T)
    close = d1 <= 2.2 * cap
    with np.errstate(invalid="ignore"):
        lims = np.where(close, d1 + np.minimum(cap, 0.45 * (d2 - d1)), np.minimum(cap, 0.45 * d1))
    init_a = np.full((tt.size, 3), np.nan)
    init_a[:, 0] = 0.0
    init_a[:, 1] = np.where(close[0], d1[0], np.where(close[1], -d1[1], np.nan))
    init_a[:, 2] = np.where(close[0] & close[1], -d1[1], np.nan)
    hi_a, lo_a = lims[0], -lims[1]
    e_lo = cc + lo_a[:, None] * nvs
    e_hi = cc + hi_a[:, None] * nvs
    keep = ~((np.minimum(e_lo.min(axis=1), e_hi.min(axis=1)) < 1)
             | (np.maximum(e_lo[:, 0], e_hi[:, 0]) > w - 2)
             | (np.maximum(e_lo[:, 1], e_hi[:, 1]) > h - 2)
             | (lims[0] < 1.5) | (lims[1] < 1.5))
    line_a = r_line[rr][keep]
    c_arr, n_arr, lo_a, hi_a, init_a = cc[keep], nvs[keep], lo_a[keep], hi_a[keep], init_a[keep]
    n = int(keep.sum())
    off = np.full(n, np.nan)
    se = np.full(n, np.nan)
    snr = np.zeros(n)
    if n:
        k_of = 1 + np.isfinite(init_a[:, 1:]).sum(axis=1)
        # single edges first, free blur; the image's blur then fixes the blur of the
        # profiles holding two close edges (a narrow frame band is otherwise ambiguous)
        blur: float | None = None
        ramp = blur_init is not None and blur_init >= _RAMP_ABOVE
        # the constant-level fits under the view's lighting field: its lit-step terms
        # with known coefficients are taken off the profiles (see _LIGHT_FIELD)
        light = (fit_light_field(model, img, hom) if _LIGHT_FIELD and not ramp
                 and not probe and blur_init is not None else None)
        for k in np.unique(k_of):
            sel = np.flatnonzero(k_of == k)
            start = init_a[sel, :k]
            sig_n = blur if (k > 1 and blur is not None) else blur_init
            band = k == 2 and blur is not None and _BAND_TIED
            nuis = (light.nuisance(model, c_arr[sel], n_arr[sel], start, sig_n, lo_a[sel],
                                   hi_a[sel])
                    if light is not None and sig_n is not None and (_LIGHT_BAND or not band)
                    else None)
            if band:
                assert blur is not None
                # the frame band: its width is known, only its position is fitted
                o, e, r = _fit_band(img, c_arr[sel], n_arr[sel], lo_a[sel], hi_a[sel],
                                    start[:, 1] - start[:, 0], sigma=blur, along=along,
                                    ramp=ramp, nuisance=nuis)
                sig = np.full(sel.size, blur)
            else:
                o, e, r, sig = _fit_steps(img, c_arr[sel], n_arr[sel], lo_a[sel], hi_a[sel],
                                          start, sigma=blur if k > 1 else None,
                                          sigma_init=blur_init or probe_from or 1.5, along=along,
                                          ramp=ramp, nuisance=nuis)
                # the lit passes' single edges, found far from where the homography put
                # them, are fitted on from there (see _LIT_REFIT_PX)
                reach = (_LIGHT_REFIT_PX if nuis is not None
                         else _LIT_REFIT_PX if ramp and k == 1 and not probe else math.inf)
                far = np.flatnonzero(np.isfinite(o) & (np.abs(o - start[:, 0]) > reach))
                if far.size:  # with terms (nuis: a field and a blur), or lit single edges
                    # the terms belong where the edges are, not where a coarse
                    # homography put them: the profiles found far from it are refitted
                    # with the terms moved along (second order below a pixel)
                    refit_i = sel[far]
                    moved = start[far] + (o[far] - start[far, 0])[:, None]
                    nuis2 = None
                    if nuis is not None:
                        assert light is not None and sig_n is not None
                        nuis2 = light.nuisance(model, c_arr[refit_i], n_arr[refit_i], moved,
                                               sig_n, lo_a[refit_i], hi_a[refit_i])
                    o2, e2, r2, s2 = _fit_steps(
                        img, c_arr[refit_i], n_arr[refit_i], lo_a[refit_i], hi_a[refit_i], moved,
                        sigma=blur if k > 1 else None, sigma_init=blur_init or probe_from or 1.5,
                        along=along, ramp=ramp, nuisance=nuis2)
                    # a refit that lost the edge (pushed out of its window) keeps the
                    # first fit, and so does a lit single edge's refit that is less well
                    # determined than the first (one that wandered to another edge)
                    kept = np.isfinite(o2)
                    if nuis is None and _LIT_REFIT_BETTER:
                        kept &= e2 <= e[far]
                    fk = far[kept]
                    o[fk], e[fk], r[fk], sig[fk] = o2[kept], e2[kept], r2[kept], s2[kept]
            off[sel], se[sel], snr[sel] = o, e, r
            if k == 1:
                good = np.isfinite(o) & (r > 10) & (e < 0.3)
                blur = float(np.median(sig[good])) if good.sum() >= 5 else None
                if (ramp and blur_init is not None
                        and (blur is None or blur > _LIT_BLUR_RUNAWAY * blur_init)):
                    # the lit model's free blur ran away (see _LIT_BLUR_RUNAWAY): the
                    # wide-window estimate it started from is kept
                    blur = blur_init
                if probe:
                    return _Profiles(line_a, c_arr, n_arr, off, se, snr, blur, widen=True)
        return _Profiles(line_a, c_arr, n_arr, off, se, snr, blur)
    return _Profiles(np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2)), off, se, snr)


@dataclass
class _Curve:
    origin: F64
    d: F64
    nrm: F64
    coef: F64          # y = c0 + c1 x (+ c2 x^2) in the line's own frame
    cov: F64
    n: int

    def __post_init__(self) -> None:
        # Python floats for at(): it runs a few times per corner on 2-3 coefficients
        self._c: list[float] = self.coef.tolist()
        self._cov: list[list[float]] = self.cov.tolist()
        self._frame: tuple[float, ...] = (*self.origin.tolist(), *self.d.tolist(),
                                          *self.nrm.tolist())

    def at(self, x: float) -> tuple[F64, F64, float]:
        """Point, tangent and 1-sigma normal offset at running coordinate ``x``."""
        qx, qy, tx, ty, sig = self.at_floats(x)
        return np.array([qx, qy]), np.array([tx, ty]), sig

    def at_floats(self, x: float) -> tuple[float, float, float, float, float]:
        """:meth:`at` as Python floats ``(qx, qy, tx, ty, sigma)`` (no arrays: the corner
        intersection calls it a few times per corner)."""
        c, cov = self._c, self._cov
        pw = [x ** k for k in range(len(c))]
        y = dy = var = 0.0
        for k, ck in enumerate(c):
            y += ck * pw[k]
            if k:
                dy += ck * (k * pw[k - 1])
            var += pw[k] * sum(cov[k][j] * pw[j] for j in range(len(c)))
        ox, oy, dx_, dy_, nx, ny = self._frame
        tx, ty = dx_ + dy * nx, dy_ + dy * ny
        tn = math.hypot(tx, ty)
        return (ox + x * dx_ + y * nx, oy + x * dy_ + y * ny, tx / tn, ty / tn,
                math.sqrt(max(var, 0.0)))


def _fit_curve(pts: F64, se: F64, d: F64, *, degree: int) -> _Curve | None:
    """Robust weighted least-squares polynomial ``y(x)`` (degree ``degree``, lowered when
    the points are few) through edge points, ``x`` along ``d``."""
    if pts.shape[0] < 3:
        return None
    origin = pts.mean(axis=0)
    nrm = np.array([-d[1], d[0]])
    x = (pts - origin) @ d
    y = (pts - origin) @ nrm
    wt = 1.0 / (se * se + 0.03 ** 2)
    deg = int(min(degree, max(1, (pts.shape[0] - 4) // 4)))
    scale = max(float(np.abs(x).max()), 1.0)
    xs = x / scale
    design = np.stack([xs ** k for k in range(deg + 1)], axis=1)
    sqw = np.sqrt(wt)
    dw = design * sqw[:, None]
    yw = y * sqw
    keep = np.ones(x.size, bool)
    n_keep = x.size
    coef = np.zeros(deg + 1)
    for _ in range(5):
        if n_keep < deg + 2:
            return None
        # the weighted least squares by its normal equations (the scaled design is well
        # conditioned; ``lstsq``'s SVD cost more than the whole fit otherwise)
        a = dw[keep]
        try:
            coef = np.linalg.solve(a.T @ a, a.T @ yw[keep])
        except np.linalg.LinAlgError:
            coef = np.linalg.lstsq(a, yw[keep], rcond=None)[0]
        res = (y - design @ coef) * sqw
        mad = 1.4826 * _median(np.abs(res[keep])) + 1e-6
        new = np.abs(res) <= 3.5 * max(mad, 1.0)
        if np.array_equal(new, keep):
            break
        keep = new
        n_keep = int(np.count_nonzero(keep))
    res = ((y - design @ coef) * sqw)[keep]
    dof = max(n_keep - deg - 1, 1)
    s2 = max(float(res @ res) / dof, 1.0)
    xw = design[keep] * wt[keep][:, None]
    try:
        cov = s2 * np.linalg.inv(xw.T @ design[keep])
    except np.linalg.LinAlgError:
        cov = s2 * np.linalg.pinv(xw.T @ design[keep])
    # back to unscaled x: coefficient k multiplies x**k / scale**k
    sc = scale ** -np.arange(deg + 1, dtype=np.float64)
    return _Curve(origin, d, nrm, coef * sc, cov * np.outer(sc, sc), n_keep)


def _undistort(p: F64, centre: F64, radius: float, lam: float) -> F64:
    """One-parameter division model: ``c + (p - c) / (1 + lam |(p - c) / radius|^2)``."""
    q = (p - centre) / radius
    return centre + radius * q / (1.0 + lam * np.sum(q * q, axis=-1, keepdims=True))


def _redistort(p: F64, centre: F64, radius: float, lam: float) -> F64:
    """Inverse of :func:`_undistort`."""
    q = (p - centre) / radius
    ru = float(np.linalg.norm(q))
    if abs(lam) < 1e-12 or ru < 1e-12:
        return p
    rd = (1.0 - math.sqrt(max(1.0 - 4.0 * lam * ru * ru, 0.0))) / (2.0 * lam * ru)
    return centre + radius * q * (rd / ru)


def _straightest(pts: F64, w: F64, line: NDArray[np.int64], dirs: F64, centre: F64,
                 radius: float) -> float:
    """Division-model parameter that makes the grid lines straightest (robust weighted
    sum of squared residuals of per-line straight fits, bounded 1-D search)."""
    from scipy.optimize import minimize_scalar

    n_l = int(line.max()) + 1 if line.size else 0
    d = dirs[line]
    nrm = np.stack([-d[:, 1], d[:, 0]], axis=1)
    sw = np.bincount(line, w, n_l)
    sw[sw <= 0] = 1.0  # a line without weight (a side beyond the image): no 0 / 0

    def cost(lam: float) -> float:
        q = _undistort(pts, centre, radius, lam)
        o = (np.bincount(line, w * q[:, 0], n_l) / sw)[line], (
            np.bincount(line, w * q[:, 1], n_l) / sw)[line]
        rel = q - np.stack(o, axis=1)
        x = np.einsum("ij,ij->i", rel, d)
        y = np.einsum("ij,ij->i", rel, nrm)
        sxx = np.bincount(line, w * x * x, n_l)
        sxy = np.bincount(line, w * x * y, n_l)
        b = (sxy / np.maximum(sxx, 1e-12))[line]
        r2 = w * (y - b * x) ** 2
        return float(np.sum(np.minimum(r2, 9.0)))

    res = minimize_scalar(cost, bounds=(-0.3, 0.3), method="bounded",
                          options={"xatol": 1e-5})
    return float(res.x)


def _grid_corners(model: TargetModel, img: F32, hom: F64, *, cap: float, margin: float,
                  min_snr: float, quadratic: bool, min_support: int = 2,
                  centre: F64 | None = None, radius: float = 1.0,
                  blur_init: float | None = None, probe: bool = False, tied: bool = False,
                  probe_from: float | None = None) -> tuple[dict[str, _Fit], float | None]:
    """Every corner as the intersection of its two whole grid lines (see the module notes),
    and the image's edge blur (px; None when too few single edges showed it).

    With ``centre`` (the image centre in crop coordinates), the edge points are first
    undistorted with the one-parameter division model that makes the grid lines
    straightest, the lines are fitted and intersected there and the corners mapped back.
    """
    lines = _grid_runs(model)
    prof = _grid_profiles(model, img, hom, lines, cap=cap, margin=margin, blur_init=blur_init,
                          probe=probe, probe_from=probe_from)
    if prof.widen:
        return {}, prof.blur
    ok = np.isfinite(prof.offset) & (prof.snr >= min_snr) & (prof.se < 1.0)
    pts = prof.centre + np.nan_to_num(prof.offset)[:, None] * prof.normal
    curves: dict[tuple[int, int], _Curve] = {}
    support: dict[tuple[int, int], tuple[F64, NDArray[np.int64]]] = {}
    dirs = np.zeros((len(lines), 2))
    for li, (axis, idx, _runs) in enumerate(lines):
        brk = model.breaks_u if axis == 0 else model.breaks_v_top_down
        a, b = _apply_h(hom, _line_plane(model, axis, idx, np.array([brk[0], brk[-1]])))
        dirs[li] = (b - a) / max(float(np.linalg.norm(b - a)), 1e-12)
    lam = 0.0
    if centre is not None and ok.sum() >= 20:
        lam = _straightest(pts[ok], 1.0 / (prof.se[ok] ** 2 + 0.03 ** 2), prof.line[ok], dirs,
                           centre, radius)
    fit_pts = pts if centre is None else _undistort(pts, centre, radius, lam)
    for li, (axis, idx, _runs) in enumerate(lines):
        sel = ok & (prof.line == li)
        if sel.sum() < 3:
            continue
        d = dirs[li]
        cv_ = _fit_curve(fit_pts[sel], prof.se[sel], d, degree=2 if quadratic else 1)
        if cv_ is None:
            continue
        curves[(axis, idx)] = cv_
        support[(axis, idx)] = (pts[sel], np.flatnonzero(sel))
    plate_px = _plate_px(model, hom)
    out: dict[str, _Fit] = {}
    cn = [(cid, i, j) for cid, i, j in model.corner_nodes()
          if (0, i) in curves and (1, j) in curves]
    if not cn:
        return out, prof.blur
    # every such node's predicted pixel (and undistorted) position at once
    pred = _apply_h(hom, np.array([model.node_uv(i, j) for _c, i, j in cn]))
    start = pred if centre is None else _undistort(pred, centre, radius, lam)
    # local evidence: confirmed edge samples near the node on both lines (beyond the
    # gap the profiles keep from it, the first two samples: they are at most a sixth
    # of a plate apart)
    near2 = (0.25 * plate_px + margin + 2.0) ** 2
    for k, (cid, i, j) in enumerate(cn):
        ch, cvv = curves[(0, i)], curves[(1, j)]
        p = pred[k]
        e1 = support[(0, i)][0] - p
        e2 = support[(1, j)][0] - p
        if min(int(np.count_nonzero(e1[:, 0] * e1[:, 0] + e1[:, 1] * e1[:, 1] < near2)),
               int(np.count_nonzero(e2[:, 0] * e2[:, 0] + e2[:, 1] * e2[:, 1] < near2))
               ) < min_support:
            continue
        # the intersection in Python floats (a few 2-vectors per step)
        px, py = float(start[k, 0]), float(start[k, 1])
        o1x, o1y, d1x, d1y = ch._frame[:4]
        o2x, o2y, d2x, d2y = cvv._frame[:4]
        s1 = s2 = 0.0
        sin_t = 1.0
        for _ in range(4):
            q1x, q1y, t1x, t1y, s1 = ch.at_floats((px - o1x) * d1x + (py - o1y) * d1y)
            q2x, q2y, t2x, t2y, s2 = cvv.at_floats((px - o2x) * d2x + (py - o2y) * d2y)
            # q1 + a t1 = q2 + b t2 (Cramer's rule on the 2 x 2 system [t1, -t2])
            det = t2x * t1y - t1x * t2y
            if abs(det) < 0.2:
                break
            sin_t = abs(det)
            dqx, dqy = q2x - q1x, q2y - q1y
            a_ = (t2x * dqy - dqx * t2y) / det
            px, py = q1x + a_ * t1x, q1y + a_ * t1y
        else:
            sig = (math.sqrt((s1 * s1 + s2 * s2) / 2) / sin_t + 0.02) * _SIGMA_SCALE
            pt = np.array([px, py])
            if centre is not None:
                pt = _redistort(pt, centre, radius, lam)
            out[cid] = _Fit(pt, sig, ch.n + cvv.n, 0.0)
    if tied and out:
        _tie_corners(model, lines, prof, ok, fit_pts, out, cn, centre, radius, lam)
    return out, prof.blur


def _tie_corners(model: TargetModel, lines: list[tuple[int, int, list[tuple[int, int]]]],
                 prof: _Profiles, ok: NDArray[np.bool_], fit_pts: F64, out: dict[str, _Fit],
                 cn: list[tuple[str, int, int]], centre: F64 | None, radius: float,
                 lam: float) -> None:
    """Replace the locally found corners ``out`` (in place) by the same nodes of ONE
    homography fitted to every grid line's (undistorted) edge points
    (:func:`sonoptic.calibration.optical_tied.fit_tied_lines`), where the local lines
    agree with it within ``_TIED_AGREE`` combined sigmas and the tied node is the better
    determined (see ``_TIED_FROM``); a corner not replaced keeps its distance from the
    tied node (``tied_off``, see ``_TIED_DROP_PX``). Only corners the local evidence
    found are replaced: the tied model adds accuracy, never a corner."""
    bu, bv = model.breaks_u, model.breaks_v_top_down
    plane_lines = np.array([(0.0, 1.0, -float(bv[idx])) if axis == 0
                            else (1.0, 0.0, -float(bu[idx])) for axis, idx, _r in lines])
    tl = fit_tied_lines(plane_lines, prof.line[ok], fit_pts[ok], prof.se[ok])
    if tl is None:
        return
    todo = [(cid, i, j) for cid, i, j in cn if cid in out]
    xs, covs = tl.corners(np.array([model.node_uv(i, j) for _c, i, j in todo]))
    for (cid, _i, _j), x, cov in zip(todo, xs, covs, strict=True):
        f = out[cid]
        sig = math.sqrt(max(0.5 * float(np.trace(cov)), 0.0)) * _SIGMA_SCALE
        pt = x if centre is None else _redistort(x, centre, radius, lam)
        # the local lines must agree with the tied ones (a line the homography cannot
        # follow -- a misfit, an occlusion -- keeps the local corner), and the tied
        # corner must be the better determined (a coarse pass, sampled off the lines,
        # scatters about every line: its tied fit is no better)
        dist = float(np.linalg.norm(pt - f.uv))
        if sig < f.sigma and dist <= _TIED_AGREE * math.hypot(f.sigma, sig):
            out[cid] = _Fit(pt, sig + _TIED_FLOOR * _SIGMA_SCALE, f.n, 0.0, tied=True)
        else:
            # kept local, with its distance for _TIED_DROP_PX: counted whatever the tied
            # node's sigma (counted only beyond the two sigmas, the toe-in set reported
            # 6 corners 3-13 px off from views whose lines locked on the wrong edges)
            out[cid] = _Fit(f.uv, f.sigma, f.n, f.rms, tied_off=dist)


def _plate_px(model: TargetModel, hom: F64) -> float:
    ps = model.phantom.plate_size_m
    q = _apply_h(hom, np.array([[0.0, 0.0], [ps, 0.0], [0.0, ps]]))
    return float(min(np.linalg.norm(q[1] - q[0]), np.linalg.norm(q[2] - q[0])))


# --------------------------------------------------------------------------- public
def detect_optical_corners(
    image: ArrayLike,
    phantom: Phantom | None = None,
    *,
    linearize: float = 2.2,
    max_line_rms_px: float = 1.5,
    max_sigma_px: float = 0.6,
    max_offset_px: float = 3.0,
    min_snr: float = 3.0,
    quadratic: bool = True,
    undistort: bool = True,
    low_contrast: bool = False,
) -> OpticalCorners:
    """Find the phantom and its labelled corners in one camera frame.

    Parameters
    ----------
    image : ndarray (H, W, 3)
        RGB, uint8 or float in [0, 1]; raw or enhanced.
    phantom : Phantom, optional
        The target description (default: the article's phantom).
    linearize : float
        Exponent undoing the image's gamma before edges are located (2.2 for a camera's
        8-bit output; 1.0 for linear images).
    max_line_rms_px : float
        Largest RMS scatter of the edge samples about a line in the coarse stage.
    max_sigma_px : float
        Largest one-sigma uncertainty of an accepted corner.
    max_offset_px : float
        Largest distance between a refined corner and the homography through all found
        corners (beyond it the corner is dropped as not found; lens distortion keeps
        true corners up to ~1 px off a homography).
    min_snr : float
        Smallest edge contrast, in units of the profile fit's noise, of an edge profile
        that counts as evidence. Default 3 (was 6): on the 28 article poses x 2 cameras
        at 1080p it finds 99.5 % of the visible corners instead of 98.5 % (another noise
        seed: 99.6 % instead of 98.6 %) at the same RMS (0.220 px) and ``sigma_px``
        coverage (95.8 % within 2 sigma), none wrong or reported where not visible, and
        in turbid water still nothing; on enhanced frames 96.4 % instead of 92.2 %.
        The weakest edges (acrylic against a dim plate near the mosaic border, noisier
        after an enhancement) had kept border corners from their two confirmed samples;
        2 gives 99.7 %.
    quadratic : bool
        Fit each grid line as a parabola (default) instead of a straight line, after the
        undistortion if any: it takes up the distortion the one-parameter model leaves
        (k2, tangential terms, its per-frame noise).
    undistort : bool
        Estimate one radial distortion parameter (division model about the image centre)
        from the straightness of the grid lines and fit the lines in undistorted
        coordinates (default). Lens distortion curves the grid lines; straight lines
        fitted in the distorted image (``undistort=False, quadratic=False``) pull the
        corners towards the image centre (about -0.6 px per 1000 px of radius, a scale
        error of -0.06 %, with the simulator's k1 = 0.1 at 1080p), which biased the
        principal point of a calibration by 7-9 px. Straight lines after the
        undistortion alone (``quadratic=False``) give the lowest corner RMS but, through
        the per-frame error of the one parameter, principal points 2-3 sigma off.
    low_contrast : bool
        When the edge profiles find fewer than a quarter of the corners inside the image
        (turbid water: contrast of a few grey levels against as much noise), fall back to
        :func:`sonoptic.calibration.optical_lowcontrast.detect_lowcontrast_corners`, a
        photometric fit of the whole layout, and keep its result when it finds more.
        Off by default: it costs seconds per 1080p frame, also on a frame without the
        phantom, and finds a sixth of the visible corners in turbid water so far
        (``docs/calibration.md``).

    Returns
    -------
    OpticalCorners
        Found corners by id, their uncertainty, what was missing or outside.

    Raises
    ------
    CalibrationError
        The image is not an RGB image.
    """
    res = _detect(image, phantom, linearize=linearize, max_line_rms_px=max_line_rms_px,
                  max_sigma_px=max_sigma_px, max_offset_px=max_offset_px, min_snr=min_snr,
                  quadratic=quadratic, undistort=undistort)
    if low_contrast and len(res.ids) < _LOW_CONTRAST_BELOW * max(
            1, len(res.ids) + len(res.missing)):
        # too little found (turbid water): the whole-layout photometric fit
        from sonoptic.calibration.optical_lowcontrast import detect_lowcontrast_corners

        alt = detect_lowcontrast_corners(image, phantom, linearize=linearize)
        if len(alt.ids) > len(res.ids):
            return alt  # type: ignore[no-any-return]
    return res


#: The low-contrast fallback runs when fewer than this fraction of the in-image corners
#: were found by the edge profiles.
_LOW_CONTRAST_BELOW = 0.25


def _detect(image: ArrayLike, phantom: Phantom | None, *, linearize: float,
            max_line_rms_px: float, max_sigma_px: float, max_offset_px: float,
            min_snr: float, quadratic: bool, undistort: bool) -> OpticalCorners:
    model = TargetModel(phantom or Phantom())
    raw = np.asarray(image)
    if raw.ndim not in (2, 3):
        raise CalibrationError(f"image: expected an RGB image (H, W, 3), got shape {raw.shape}")
    h, w = raw.shape[:2]
    scale = min(1.0, 480 / max(h, w))
    small_raw = raw if scale == 1.0 else cv2.resize(
        raw, (max(8, round(w * scale)), max(8, round(h * scale))), interpolation=cv2.INTER_AREA)
    quads = _candidates(_as_float_rgb(small_raw, linearize), max_side=480)
    quads = [(q + 0.5) / scale - 0.5 for q in quads]
    if quads:
        allq = np.concatenate(quads)
        pad = 0.25 * float(np.ptp(allq, axis=0).max()) + 16
        x0 = int(max(0, np.floor(allq[:, 0].min() - pad)))
        y0 = int(max(0, np.floor(allq[:, 1].min() - pad)))
        x1 = int(min(w, np.ceil(allq[:, 0].max() + pad)))
        y1 = int(min(h, np.ceil(allq[:, 1].max() + pad)))
    else:
        x0, y0, x1, y1 = 0, 0, w, h
    img = _as_float_rgb(raw[y0:y1, x0:x1], linearize)
    off_xy = np.array([x0, y0], dtype=np.float64)
    quads = [q - off_xy for q in quads]
    nodes = model.corner_nodes()
    all_ids = [c for c, _, _ in nodes]
    empty = OpticalCorners([], np.zeros((0, 2)), np.zeros(0), [], [], None, False)
    # labelling (turbid2): plain albedo fit, else the lit model on completed outlines
    hom_l, score, lit = _choose_outline(model, img, quads, box=(-x0, -y0, w - x0, h - y0))
    if hom_l is None:
        empty.missing = all_ids
        empty.score = math.nan if not quads else score
        return empty
    hom = hom_l
    ni, nj = model.node_shape
    interior = [(c, i, j) for c, i, j in nodes if 2 <= i <= ni - 3 and 2 <= j <= nj - 3]
    fits = {c: f for c, f in _refine(model, img, hom, interior or nodes, half_cap=25.0).items()
            if f.rms <= max_line_rms_px}
    good: dict[str, _Fit] = {}
    blur: float | None = None
    ramp = False  # the last grid pass fitted the lit profile model
    centre = np.array([(w - 1) / 2 - x0, (h - 1) / 2 - y0]) if undistort else None
    uv_nodes = np.array([model.node_uv(i, j) for _c, i, j in nodes])
    cap = 4.0
    checked = False  # the probe's blur was checked against a pass's own (_PROBE_CHECK)
    for it in range(_PASSES):
        if len(fits) >= 4:
            src_p = np.array([model.node_uv(i, j) for c, i, j in nodes if c in fits])
            dst_p = np.array([fits[c].uv for c, _, _ in nodes if c in fits])
            h_raw, _ = cv2.findHomography(src_p, dst_p, cv2.RANSAC if len(fits) > 6 else 0, 2.0)
            h1: F64 | None = (np.asarray(h_raw, dtype=np.float64) if h_raw is not None
                              else None)
            # a few wrong corners can give a degenerate fit: it must keep the target's
            # size (within a factor 2) and orientation
            if h1 is not None and not (
                    np.all(np.isfinite(_apply_h(h1, uv_nodes)))
                    and 0.5 < _plate_px(model, h1) / max(_plate_px(model, hom), 1e-9) < 2.0
                    and np.linalg.det(h1[:2, :2]) * np.linalg.det(hom[:2, :2]) > 0):
                h1 = None
            if h1 is not None:
                # the grid corners moved the homography less than the windows tolerate:
                # the grid lines were sampled where they are
                if it and float(np.abs(_apply_h(h1, uv_nodes) - _apply_h(hom, uv_nodes)
                                       ).max()) < _REPASS_CAPS * cap:
                    break
                hom = h1
        elif it:
            break
        plate_px = _plate_px(model, hom)
        cap0 = float(np.clip(0.12 * plate_px, 4.0, 12.0))
        margin0 = float(np.clip(0.08 * plate_px, 3.0, 9.0))

        def grid(cap: float, margin: float, blur: float | None = None, hom: F64 = hom,
                 probe: bool = False, probe_from: float | None = None
                 ) -> tuple[dict[str, _Fit], float | None]:
            # in turbid blur the parabola's third term costs more than the distortion
            # it takes up (see _STRAIGHT_ABOVE)
            quad = quadratic and not (blur is not None and blur >= _STRAIGHT_ABOVE)
            return _grid_corners(model, img, hom, cap=cap, margin=margin, min_snr=min_snr,
                                 quadratic=quad, centre=centre,
                                 radius=0.5 * math.hypot(w, h), blur_init=blur, probe=probe,
                                 tied=blur is not None and blur >= _TIED_FROM,
                                 probe_from=probe_from)

        probed = blur is None
        if probed:
            # the image's edge blur, from single edges in windows as wide as the plates
            # allow: hazy water blurs them more than windows sized for a plate hold
            # (forward scattering grows with distance; a blur measured in too narrow a
            # window comes out too small)
            _, blur = grid(_PROBE_CAP_PLATES * plate_px, 0.3 * plate_px, probe=True)
        cap_w, margin_w = _pass_windows(blur, cap0, margin0, plate_px)
        fits, b = grid(cap_w, margin_w, blur)
        if (probed and not checked and blur is not None and b is not None
                and b >= _PROBE_CHECK_FROM and b > _PROBE_CHECK * blur):
            # the pass's own edges say the probe stopped short (see _PROBE_CHECK): the
            # probe is continued from their blur and the pass redone at its result
            checked = True
            start = min(b, _PROBE_FROM_PLATES * plate_px)
            _, b2 = grid(_PROBE_CAP_PLATES * plate_px, 0.3 * plate_px, probe=True,
                         probe_from=start)
            # a continued probe that ran on (the constant-level model's free blur in a
            # lighting gradient) is not used either (see _LIT_BLUR_RUNAWAY)
            if b2 is not None and b2 <= _PROBE_RUNON * start:
                blur = b2
                cap_w, margin_w = _pass_windows(blur, cap0, margin0, plate_px)
                fits, b = grid(cap_w, margin_w, blur)
        cap = cap_w
        ramp = blur is not None and blur >= _RAMP_ABOVE  # the switch that pass used
        blur = b or blur
        good = {c: f for c, f in fits.items() if f.sigma <= max_sigma_px}
        fits = good
    # the fits propagate the noise, not what a blur comparable to the plates adds
    haze = _blur_sigma_scale(blur, _plate_px(model, hom))
    lit_bias = _lit_bias_px(blur, _plate_px(model, hom), ramp=ramp)
    if len(good) >= 4:
        src_p = np.array([model.node_uv(i, j) for c, i, j in nodes if c in good])
        dst_p = np.array([good[c].uv for c, _, _ in nodes if c in good])
        h2, _ = cv2.findHomography(src_p, dst_p, cv2.LMEDS if len(good) > 8 else 0)
        if h2 is not None:
            hom = np.asarray(h2, dtype=np.float64)
    shift = np.array([[1.0, 0.0, x0], [0.0, 1.0, y0], [0.0, 0.0, 1.0]])
    hom = shift @ hom
    good = {c: _Fit(f.uv + off_xy, f.sigma, f.n, f.rms, f.tied, f.tied_off)
            for c, f in good.items()}
    pred = {c: _apply_h(hom, model.node_uv(i, j)[None])[0] for c, i, j in nodes}
    ids, uv, sig, missing, outside = [], [], [], [], []
    for c, _i, _j in nodes:
        p = pred[c]
        if not (-0.5 <= p[0] <= w - 0.5 and -0.5 <= p[1] <= h - 0.5):
            outside.append(c)
            continue
        f = good.get(c)
        # (a corner far off the last pass's tied lines: its lines are not where the rest
        # of the grid puts them -- an edge taken for another; see _TIED_DROP_PX)
        if (f is None or float(np.linalg.norm(f.uv - p)) > max_offset_px
                or f.tied_off > _TIED_DROP_PX):
            missing.append(c)
            continue
        ids.append(c)
        uv.append(f.uv)
        # a tied corner's sigma is its fit's, the lines' own error included (tau)
        sig.append(f.sigma * _TIED_SIGMA if f.tied and _TIED_SIGMA
                   else math.hypot(f.sigma * haze, lit_bias))
    res = OpticalCorners(ids, np.asarray(uv, dtype=np.float64).reshape(-1, 2),
                         np.asarray(sig, dtype=np.float64), missing, outside, hom, True,
                         float(score))
    return _oriented(model, img, res, off_xy, (h, w)) if lit else res


def corner_summary(result: OpticalCorners) -> dict[str, Any]:
    """JSON-friendly summary (counts and lists)."""
    return {"found": len(result.ids), "missing": list(result.missing),
            "outside": list(result.outside)}
