"""Optical phantom corners at low contrast (turbid water): a photometric fit of the layout.

In turbid water the plates differ from each other by a few grey levels against a pixel
noise of about as much, and forward scattering blurs every edge over 10-20 px at 1080p,
so no single edge profile is measurable (the edge-profile refinement of
:mod:`sonoptic.calibration.optical_corners` confirms nothing). The information is still
there, spread over every pixel of the phantom; this module uses all of it at once.

Method
------
1. *Working scales*: the image is linearised (gamma) and reduced by area averaging: to
   120 px for the search, and for the final fit to the scale at which the fitted
   forward-scatter blur is about 2 px (at most 480 px; a 1080p turbid frame ends near
   200 px) -- the blur keeps it well sampled, the averaging lowers the noise.
2. *Coarse outline*: the squared band-passed image (differences of Gaussians at about
   the plates' scale, in noise units) is smoothed and thresholded; the largest blob's
   convex-hull quadrilateral, its bounding box and that box completed to the target's
   aspect ratio (a faint phantom's blob often covers only its better-lit part; anchored
   at the top, middle and bottom, for three foreshortenings) are the start outlines. The
   four with the lowest initial residual are fitted (step 3, without distortion) on one
   region holding them all. The grid is periodic, so a fit can settle a plate off: the
   outlines one plate shifted, larger or smaller along either axis (through the fitted
   mapping) are tried too, the two most promising refitted, while that lowers the
   residual (at most three rounds); the best is refined at the fine scale.
3. *Photometric fit*: the image over the phantom's neighbourhood is modelled as
   ``I(x) = sum_k c_k (G_s * m_k)(x) + P(x)``: ``m_k`` the coverage of layout cell ``k``
   (every plate and the four frame sides) rendered through the plane -> pixel mapping
   (a homography given by the four outer frame corners, then a one-parameter division
   model of lens distortion about the image centre), ``G_s`` a Gaussian blur of width
   ``s`` (forward scattering), ``c_k`` one colour per cell and ``P`` a quadratic veil per
   channel. The colours and the veil are solved linearly for every mapping (variable
   projection); the 8 corner coordinates, the blur and the distortion by
   ``scipy.optimize.least_squares`` over all pixels, in noise units, coarse to fine.
   The backscatter in front of a plate is not blurred by forward scattering and the
   lights make each plate brighter on one side, so each cell also has an unblurred
   colour and a linear illumination gradient (``G * (m x) = x (G * m) + s^2 d(G * m)/dx``
   makes that exact without another blur); the Jacobian is analytic.
4. *Labelling*: the grid alone is four-fold symmetric, so the fitted cell colours are
   matched to the phantom description's albedos for the four orientations (as in the
   edge path); the best must explain the colours and beat the runner-up clearly.
5. *Corners* are the fitted mapping of the layout's nodes; their covariance is the fit's
   (``s^2 (J^T J)^-1`` of the reduced problem, ``s^2`` the residual variance, never less
   than 1), so low contrast gives a larger ``sigma_px``, times a factor 2 measured
   against ground truth for the model's correlated misfit. A fit whose residual variance
   exceeds 1.4 noise variances (a wrong outline leaves structure) reports nothing. A
   corner is reported only when both of its grid lines are visible in the fitted image
   near it (the Rose criterion of :func:`corner_visibility`) and the residuals around it
   are those of the whole fit (nothing locally hides it); a view whose fit is not
   confident (colours that do not match the layout in one orientation clearly better
   than in the others, a fit that left the search's outline) reports nothing.

References
----------
.. [1] G. H. Golub, V. Pereyra, "Separable nonlinear least squares: the variable
   projection method and its applications", Inverse Problems 19, 2003.
.. [2] A. Rose, "The sensitivity performance of the human eye on an absolute scale",
   J. Opt. Soc. Am. 38, 1948 (the detectability criterion SNR >= 5).
.. [3] A. W. Fitzgibbon, "Simultaneous linear estimation of multiple view geometry and
   lens distortion", CVPR 2001 (division model).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from sonoptic.calibration.model import CalibrationError
from sonoptic.calibration.optical_corners import _hull_quad
from sonoptic.calibration.phantom import TargetModel
from sonoptic.sim.scene import Phantom

__all__ = ["ROSE_K", "corner_visibility", "detect_lowcontrast_corners", "image_noise"]

F64 = NDArray[np.float64]
F32 = NDArray[np.float32]

#: The fit's propagated corner sigma times this factor is reported: the residuals left by
#: the model's simplifications (one division-model distortion parameter, linear
#: illumination per plate) are correlated over many pixels, which ``s^2 (J^T J)^-1``
#: does not see. Measured against the simulator's truth (41 corners of 3 turbid 1080p
#: views at 3.5 m): 73 % of the coordinates within 2 of the unscaled sigmas.
_SIGMA_SCALE = 2.0

#: Rose's detectability threshold: an observer sees a patch whose contrast-to-noise
#: ratio, integrated over its area, reaches about 5.
ROSE_K = 5.0


# --------------------------------------------------------------------------- visibility
def image_noise(image: ArrayLike) -> F64:
    """Per-channel pixel noise (standard deviation, image units) of an image.

    Robust estimate from horizontal neighbour differences (``1.4826 MAD / sqrt(2)``):
    smooth (blurred) content cancels in the differences, white noise does not.
    """
    img = np.asarray(image, dtype=np.float64)
    if img.ndim == 2:
        img = img[..., None]
    d = np.diff(img, axis=1).reshape(-1, img.shape[2])
    med = np.median(d, axis=0)
    return np.asarray(1.4826 * np.median(np.abs(d - med), axis=0) / math.sqrt(2.0) + 1e-9,
                      dtype=np.float64)


def _line_arms(model: TargetModel, i: int, j: int) -> dict[int, list[tuple[int, int]]]:
    """The arms of node ``(i, j)`` grouped by line: 0 horizontal, 1 vertical."""
    out: dict[int, list[tuple[int, int]]] = {0: [], 1: []}
    for di, dj, _ie, _je in model.arms(i, j):
        out[0 if di == 0 else 1].append((di, dj))
    return out


def _arm_patches(model: TargetModel, i: int, j: int, di: int, dj: int, reach_m: float
                 ) -> tuple[tuple[F64, F64], tuple[F64, F64]]:
    """Plane rectangles ``(lo, hi)`` of the two cells flanking an arm, within ``reach_m``
    of the node along the arm and across it (never beyond the next grid line)."""
    bu, bv = model.breaks_u, model.breaks_v_top_down
    u0, v0 = float(bu[j]), float(bv[i])
    if di == 0:  # horizontal arm along u
        u_end = float(bu[j + dj])
        along = (u0, u0 + dj * min(reach_m, abs(u_end - u0)))
        up = min(reach_m, abs(float(bv[i - 1]) - v0)) if i > 0 else reach_m
        dn = min(reach_m, abs(float(bv[i + 1]) - v0)) if i + 1 < bv.size else reach_m
        ua = (min(along), max(along))
        return ((np.array([ua[0], v0]), np.array([ua[1], v0 + up])),
                (np.array([ua[0], v0 - dn]), np.array([ua[1], v0])))
    v_end = float(bv[i + di])
    along = (v0, v0 - di * min(reach_m, abs(v_end - v0)))
    lf = min(reach_m, abs(float(bu[j - 1]) - u0)) if j > 0 else reach_m
    rt = min(reach_m, abs(float(bu[j + 1]) - u0)) if j + 1 < bu.size else reach_m
    va = (min(along), max(along))
    return ((np.array([u0 - lf, va[0]]), np.array([u0, va[1]])),
            (np.array([u0, va[0]]), np.array([u0 + rt, va[1]])))


def _edge_cnr(mean_a: F64, n_a: float, mean_b: F64, n_b: float, sigma: F64) -> float:
    if n_a < 4 or n_b < 4:
        return 0.0
    z = (mean_a - mean_b) / sigma
    return float(np.sqrt(np.sum(z * z)) * math.sqrt(n_a * n_b / (n_a + n_b)))


def corner_visibility(image: ArrayLike, corners_uv: dict[str, ArrayLike],
                      phantom: Phantom | None = None, *, reach: float = 0.5
                      ) -> dict[str, float]:
    """How visible each phantom corner is in an image, given where the corners are.

    A corner is where two grid lines of the target meet; an operator can see (and pick)
    it when both lines are visible near it. For each arm (edge leaving the corner), the
    two cells flanking it are compared within ``reach`` plates of the corner (along the
    arm and across it): their mean colours ``a, b`` (``n_a, n_b`` pixels) give the
    edge's integrated contrast-to-noise ratio
    ``CNR = |(a - b) / sigma|_2 sqrt(n_a n_b / (n_a + n_b))`` (``sigma`` the per-channel
    pixel noise, :func:`image_noise`) -- the SNR with which the two sides can be told
    apart, Rose's criterion for seeing a patch [2]_ applied to the edge. The corner's
    visibility is the smaller of its two lines' best arm CNR: visible when it is at
    least :data:`ROSE_K` (5). Blur lowers it (the flanking means approach each other),
    absorption of a channel lowers it (plates whose difference was in that channel),
    and noise lowers it; the size of the corner's neighbourhood raises it.

    Parameters
    ----------
    image : ndarray (H, W, 3)
        The camera frame (as the operator sees it: the stored 8-bit image).
    corners_uv : dict
        Pixel position of every corner of the layout (``n<r><c>``, ``f0..f3``; e.g. the
        simulator's ground truth, or hand-picked points): at least four, they define
        the plane -> pixel homography that places the cells.
    phantom : Phantom, optional
        The target description (default: the article's phantom).
    reach : float
        Neighbourhood size, in plates.

    Returns
    -------
    dict
        ``{corner id: visibility CNR}`` for the corners of ``corners_uv`` that the
        layout defines (0 for a corner whose cells are outside the image).

    References
    ----------
    .. [2] A. Rose, J. Opt. Soc. Am. 38, 1948.
    """
    model = TargetModel(phantom or Phantom())
    img = np.asarray(image, dtype=np.float64)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if img.ndim != 3:
        raise CalibrationError(f"image: expected an RGB image (H, W, 3), got shape {img.shape}")
    img = img[..., :3]
    nodes = {c: (i, j) for c, i, j in model.all_nodes()}
    src, dst = [], []
    for cid, uv in corners_uv.items():
        if cid in nodes:
            src.append(model.node_uv(*nodes[cid]))
            dst.append(np.asarray(uv, dtype=np.float64))
    if len(src) < 4:
        raise CalibrationError(f"corners_uv: need at least 4 known corner ids, got "
                               f"{sorted(corners_uv)[:8]}")
    hom_raw, _ = cv2.findHomography(np.asarray(src), np.asarray(dst), 0)
    if hom_raw is None:
        raise CalibrationError("corners_uv: the corners do not define a homography")
    hom = np.asarray(hom_raw, dtype=np.float64)
    hinv = np.linalg.inv(hom)
    h, w = img.shape[:2]
    # pixels around the phantom, in plane coordinates
    outer = np.array([model.node_uv(0, 0), model.node_uv(0, model.node_shape[1] - 1),
                      model.node_uv(model.node_shape[0] - 1, model.node_shape[1] - 1),
                      model.node_uv(model.node_shape[0] - 1, 0)]) * 1.3
    q = _apply(hom, outer)
    x0, y0 = (int(max(0, np.floor(q[:, k].min()))) for k in (0, 1))
    x1, y1 = int(min(w, np.ceil(q[:, 0].max()) + 1)), int(min(h, np.ceil(q[:, 1].max()) + 1))
    if x1 <= x0 + 2 or y1 <= y0 + 2:
        return {c: 0.0 for c in corners_uv if c in nodes}
    sigma = image_noise(img[y0:y1, x0:x1])
    yy, xx = np.mgrid[y0:y1, x0:x1]
    pl = _apply(hinv, np.c_[xx.ravel(), yy.ravel()].astype(np.float64))
    pix = img[y0:y1, x0:x1].reshape(-1, 3)
    px_m = math.sqrt(abs(np.linalg.det(hinv[:2, :2] / hinv[2, 2]))) if hinv[2, 2] else 0.0
    ids = [c for c in corners_uv if c in nodes]
    return _visibility(model, pl, pix, sigma, ids, reach=reach, px_m=px_m)


def _visibility(model: TargetModel, pl: F64, pix: F64, sigma: F64, ids: list[str], *,
                reach: float, px_m: float) -> dict[str, float]:
    """Corner visibility (see :func:`corner_visibility`) from pixels ``pix`` (N, 3) at
    plane coordinates ``pl`` (N, 2); ``px_m`` the plane size of one pixel."""
    nodes = {c: (i, j) for c, i, j in model.all_nodes()}
    reach_m = reach * model.phantom.plate_size_m
    # a thin margin keeps the patches off the exact edge line (sub-pixel placement)
    margin = min(1.0 * px_m, 0.1 * reach_m)
    out: dict[str, float] = {}
    for cid in ids:
        i, j = nodes[cid]
        best = {0: 0.0, 1: 0.0}
        for line, arms in _line_arms(model, i, j).items():
            for di, dj in arms:
                stats = []
                for lo, hi in _arm_patches(model, i, j, di, dj, reach_m):
                    sel = ((pl[:, 0] > lo[0] + margin) & (pl[:, 0] < hi[0] - margin)
                           & (pl[:, 1] > lo[1] + margin) & (pl[:, 1] < hi[1] - margin))
                    n = int(sel.sum())
                    stats.append((pix[sel].mean(axis=0) if n else np.zeros(3), float(n)))
                best[line] = max(best[line], _edge_cnr(stats[0][0], stats[0][1], stats[1][0],
                                                       stats[1][1], sigma))
        out[cid] = float(min(best[0], best[1]))
    return out


def _apply(h: ArrayLike, pts: ArrayLike) -> F64:
    hh = np.asarray(h, dtype=np.float64)
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    q = p @ hh[:, :2].T + hh[:, 2]
    return q[:, :2] / q[:, 2:3]


# --------------------------------------------------------------------------- the model
def _homography_4pt(src: F64, dst: F64) -> F64:
    """Exact homography through four point pairs (float64 DLT, ``h33 = 1``)."""
    a = np.zeros((8, 8))
    b = np.zeros(8)
    for k in range(4):
        x, y = src[k]
        u, v = dst[k]
        a[2 * k] = [x, y, 1, 0, 0, 0, -u * x, -u * y]
        a[2 * k + 1] = [0, 0, 0, x, y, 1, -v * x, -v * y]
        b[2 * k], b[2 * k + 1] = u, v
    h = np.linalg.solve(a, b)
    return np.append(h, 1.0).reshape(3, 3)


@dataclass
class _Layout:
    """The phantom's cells as coverage groups: every plate and the four frame sides."""

    model: TargetModel
    groups: list[list[tuple[int, int]]]  # cells (row, col) of model.cells per group
    codes: list[str]  # code per group (plates) or "F"

    @classmethod
    def of(cls, model: TargetModel) -> _Layout:
        cells = model.cells
        nr, nc = cells.shape
        groups: list[list[tuple[int, int]]] = []
        codes: list[str] = []
        for r in range(2, nr - 2):
            for c in range(2, nc - 2):
                groups.append([(r, c)])
                codes.append(str(cells[r, c]))
        top = [(1, c) for c in range(1, nc - 1)]
        bottom = [(nr - 2, c) for c in range(1, nc - 1)]
        left = [(r, 1) for r in range(2, nr - 2)]
        right = [(r, nc - 2) for r in range(2, nr - 2)]
        for g in (top, bottom, left, right):
            groups.append(g)
            codes.append("F")
        return cls(model, groups, codes)


def _ramps(t: F64, breaks: F64, delta: float, descending: bool) -> tuple[F64, F64]:
    """Soft coverage (one pixel wide ramps) of the ``len(breaks) + 1`` intervals at ``t``
    and its derivative along ``t``."""
    sgn = -1.0 if descending else 1.0
    x = sgn * (t[:, None] - breaks[None, :]) / delta + 0.5
    step = np.clip(x, 0.0, 1.0)  # (N, B): 1 past break k
    dstep = np.where((x > 0.0) & (x < 1.0), sgn / delta, 0.0)
    n = t.shape[0]
    out = np.empty((n, breaks.size + 1))
    dout = np.empty((n, breaks.size + 1))
    for arr, st in ((out, step), (dout, dstep)):
        arr[:, 0] = -st[:, 0]
        arr[:, 1:-1] = st[:, :-1] - st[:, 1:]
        arr[:, -1] = st[:, -1]
    out[:, 0] += 1.0
    return out, dout


@dataclass
class _Frame:
    """One working-scale image and the fit's region of it."""

    img: F64  # (H, W, 3) linear, working scale
    sigma: F64  # (3,) noise per channel, working scale
    centre: F64  # distortion centre (working px)
    radius: float  # distortion normalisation (working px)
    rect: tuple[int, int, int, int]  # data region x0, y0, x1, y1
    pad: int

    def data(self) -> F64:
        x0, y0, x1, y1 = self.rect
        return self.img[y0:y1, x0:x1].reshape(-1, 3)


def _undistort(p: F64, centre: F64, radius: float, lam: float) -> F64:
    d = (p - centre) / radius
    return centre + (p - centre) / (1.0 + lam * np.sum(d * d, axis=1, keepdims=True))


def _redistort(p: F64, centre: F64, radius: float, lam: float) -> F64:
    """Inverse of :func:`_undistort` (closed form of the division model)."""
    d = (p - centre) / radius
    ru = np.sqrt(np.sum(d * d, axis=1))
    if abs(lam) < 1e-12:
        return p.copy()
    with np.errstate(invalid="ignore", divide="ignore"):
        disc = np.maximum(1.0 - 4.0 * lam * ru * ru, 0.0)
        rd = np.where(ru > 1e-12, (1.0 - np.sqrt(disc)) / (2.0 * lam * np.maximum(ru, 1e-12)),
                      0.0)
        k = np.where(ru > 1e-12, rd / np.maximum(ru, 1e-12), 1.0)
    return centre + (p - centre) * k[:, None]


class _Fit:
    """Variable-projection photometric model of the phantom over one region.

    Parameters ``theta``: the four outer frame corners (undistorted working px, 8
    values), the log of the blur (working px) and, optionally, the division-model
    distortion ``lam``. The Jacobian is analytic (Kaufman's form of the projected one,
    which at the solution is also the exact marginal information of ``theta``).
    """

    def __init__(self, layout: _Layout, fr: _Frame, ksize: int) -> None:
        self.lay = layout
        self.fr = fr
        self.ksize = ksize
        m = layout.model
        self.outer = np.array([m.node_uv(0, 0), m.node_uv(0, m.node_shape[1] - 1),
                               m.node_uv(m.node_shape[0] - 1, m.node_shape[1] - 1),
                               m.node_uv(m.node_shape[0] - 1, 0)])
        x0, y0, x1, y1 = fr.rect
        p = fr.pad
        yy, xx = np.mgrid[y0 - p:y1 + p, x0 - p:x1 + p]
        self.shape = yy.shape
        self.xy = np.c_[xx.ravel(), yy.ravel()].astype(np.float64)
        self.inner = (slice(p, p + y1 - y0), slice(p, p + x1 - x0))
        self.y = fr.data()
        self.w = 1.0 / fr.sigma
        hh, ww = y1 - y0, x1 - x0
        gy, gx = np.mgrid[0:hh, 0:ww]
        gx = (gx.ravel() - ww / 2) / max(ww, 1)
        gy = (gy.ravel() - hh / 2) / max(hh, 1)
        self.poly = np.c_[np.ones_like(gx), gx, gy, gx * gx, gx * gy, gy * gy,
                          gx ** 3, gx * gx * gy, gx * gy * gy, gy ** 3]
        # illumination across a plate: linear in the normalised coordinates (data grid)
        self.gx, self.gy, self.span = gx, gy, (float(max(ww, 1)), float(max(hh, 1)))
        pyy, pxx = np.mgrid[0:self.shape[0], 0:self.shape[1]]
        self.pgx = ((pxx.ravel() - p) - ww / 2) / max(ww, 1)
        self.pgy = ((pyy.ravel() - p) - hh / 2) / max(hh, 1)
        self._cache: tuple[bytes, tuple[F64, F64, F64, F64]] | None = None
        nr, nc = m.cells.shape
        self.assign = np.zeros((nr * nc, len(layout.groups)))
        for g, cells in enumerate(layout.groups):
            for r, col in cells:
                self.assign[r * nc + col, g] = 1.0

    def hom(self, theta: F64) -> F64:
        return _homography_4pt(self.outer, theta[:8].reshape(4, 2))

    def plane(self, theta: F64, xy: F64) -> F64:
        lam = float(theta[9]) if theta.size > 9 else 0.0
        pu = _undistort(xy, self.fr.centre, self.fr.radius, lam)
        return _apply(np.linalg.inv(self.hom(theta)), pu)

    def to_pixels(self, theta: F64, uv: F64) -> F64:
        lam = float(theta[9]) if theta.size > 9 else 0.0
        return _redistort(_apply(self.hom(theta), uv), self.fr.centre, self.fr.radius, lam)

    def _blur(self, flat: F64, s: float) -> F64:
        im = flat.reshape(self.shape)
        out = cv2.GaussianBlur(im, (self.ksize, self.ksize), s, borderType=cv2.BORDER_REPLICATE)
        return np.asarray(out[self.inner], dtype=np.float64).ravel()

    def _blur_lin(self, flat: F64, s: float) -> tuple[F64, F64, F64]:
        """``G * m``, ``G * (m x)`` and ``G * (m y)`` on the data grid (normalised x, y):
        for a Gaussian, ``G * (m x) = x (G * m) + s^2 d(G * m)/dx`` exactly."""
        im = np.asarray(cv2.GaussianBlur(flat.reshape(self.shape), (self.ksize, self.ksize), s,
                                         borderType=cv2.BORDER_REPLICATE), dtype=np.float64)
        grads = np.gradient(im)
        dy: F64 = np.asarray(grads[0], dtype=np.float64)
        dx: F64 = np.asarray(grads[1], dtype=np.float64)
        b = im[self.inner].ravel()
        s2 = s * s
        return (b, self.gx * b + s2 / self.span[0] * dx[self.inner].ravel(),
                self.gy * b + s2 / self.span[1] * dy[self.inner].ravel())

    def _delta(self, theta: F64) -> float:
        hinv = np.linalg.inv(self.hom(theta))
        c0 = self.fr.centre[None]
        c = _apply(hinv, c0)[0]
        dx: F64 = _apply(hinv, c0 + np.array([[1.0, 0.0]]))[0] - c
        dy: F64 = _apply(hinv, c0 + np.array([[0.0, 1.0]]))[0] - c
        return math.sqrt(abs(float(dx[0] * dy[1] - dx[1] * dy[0]))) + 1e-12

    def _cover(self, theta: F64) -> tuple[F64, F64, F64, F64, F64]:
        m = self.lay.model
        pl = self.plane(theta, self.xy)
        delta = self._delta(theta)
        cu, dcu = _ramps(pl[:, 0], m.breaks_u, delta, False)
        cv, dcv = _ramps(pl[:, 1], m.breaks_v_top_down, delta, True)
        return pl, cu, dcu, cv, dcv

    def evaluate(self, theta: F64) -> tuple[F64, F64, F64, F64]:
        """Design matrix, linear coefficients (cells then veil), weighted residuals (N, 3)
        and the unblurred coverage of every group (pad grid)."""
        key = theta.tobytes()
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1]
        _pl, cu, _dcu, cv, _dcv = self._cover(theta)
        s = float(np.exp(theta[8]))
        ng = len(self.lay.groups)
        cov = (cv[:, :, None] * cu[:, None, :]).reshape(cu.shape[0], -1) @ self.assign
        blurred = np.empty((self.y.shape[0], 3 * ng))
        sharp = np.empty((self.y.shape[0], ng))
        for g in range(ng):
            b0, bx, by = self._blur_lin(np.ascontiguousarray(cov[:, g]), s)
            blurred[:, g], blurred[:, ng + g], blurred[:, 2 * ng + g] = b0, bx, by
            sharp[:, g] = cov[:, g].reshape(self.shape)[self.inner].ravel()
        a = np.c_[blurred, sharp, self.poly]
        ata = a.T @ a
        ata[np.diag_indices_from(ata)] += 1e-9 * (np.trace(ata) / ata.shape[0]) + 1e-12
        coef = np.linalg.solve(ata, a.T @ self.y)
        res = (self.y - a @ coef) * self.w
        out = (a, coef, res, cov)
        self._cache = (key, out)
        return out

    def residual(self, theta: F64) -> F64:
        return self.evaluate(theta)[2].ravel()

    def jacobian(self, theta: F64) -> F64:
        a, coef, _res, cov = self.evaluate(theta)
        ng = len(self.lay.groups)
        cg = coef[:ng]  # (G, 3) blurred part (direct signal), and its x, y gradients
        cgx, cgy = coef[ng:2 * ng], coef[2 * ng:3 * ng]
        cs = coef[3 * ng:4 * ng]  # unblurred part (the veil in front of the plates)
        pl, cu, dcu, cv, dcv = self._cover(theta)
        s = float(np.exp(theta[8]))
        n_geo = 8 + (1 if theta.size > 9 else 0)
        dpl = np.empty((n_geo, pl.shape[0], 2))
        for i in range(n_geo):
            h = 1e-4 if i < 8 else 1e-6
            t2 = theta.copy()
            t2[i if i < 8 else 9] += h
            dpl[i] = (self.plane(t2, self.xy) - pl) / h
        # the model image's derivative along plane u and v (cell colours by cell)
        ccell = (self.assign @ cg).reshape(cv.shape[1], cu.shape[1], 3)  # (rows, cols, 3)
        nr_, nc_ = ccell.shape[:2]

        def along(cc: F64) -> tuple[F64, F64]:
            m_u = (cv @ cc.reshape(nr_, nc_ * 3)).reshape(-1, nc_, 3)
            m_v = (cu @ cc.transpose(1, 0, 2).reshape(nc_, nr_ * 3)).reshape(-1, nr_, 3)
            return np.einsum("nc,nck->nk", dcu, m_u), np.einsum("nr,nrk->nk", dcv, m_v)

        t_u, t_v = along(ccell)
        for cc, gg in ((cgx, self.pgx), (cgy, self.pgy)):
            a_u, a_v = along((self.assign @ cc).reshape(nr_, nc_, 3))
            t_u += a_u * gg[:, None]
            t_v += a_v * gg[:, None]
        s_u, s_v = along((self.assign @ cs).reshape(nr_, nc_, 3))
        cols = []
        for i in range(n_geo):
            dimg = t_u * dpl[i, :, 0:1] + t_v * dpl[i, :, 1:2]
            dsh = s_u * dpl[i, :, 0:1] + s_v * dpl[i, :, 1:2]
            cols.append(np.stack([self._blur(np.ascontiguousarray(dimg[:, ch]), s)
                                  for ch in range(3)], axis=1)
                        + dsh.reshape(*self.shape, 3)[self.inner].reshape(-1, 3))
        # blur: d/d log s of G_s * image, by a central difference in s
        img = cov @ cg + (cov @ cgx) * self.pgx[:, None] + (cov @ cgy) * self.pgy[:, None]
        e = 1e-3
        up = np.stack([self._blur(np.ascontiguousarray(img[:, ch]), s * math.exp(e))
                       for ch in range(3)], axis=1)
        dn = np.stack([self._blur(np.ascontiguousarray(img[:, ch]), s * math.exp(-e))
                       for ch in range(3)], axis=1)
        cols.insert(8, (up - dn) / (2 * e))
        # project out the linear part, weight, residual = (y - model) * w
        ata = a.T @ a
        ata[np.diag_indices_from(ata)] += 1e-9 * (np.trace(ata) / ata.shape[0]) + 1e-12
        jac = np.empty((self.y.size, len(cols)))
        for k, dm in enumerate(cols):
            proj = dm - a @ np.linalg.solve(ata, a.T @ dm)
            jac[:, k] = (-proj * self.w).ravel()
        return jac

    def background_rss(self) -> float:
        a = self.poly
        coef = np.linalg.lstsq(a, self.y, rcond=None)[0]
        return float((((self.y - a @ coef) * self.w) ** 2).sum())


# --------------------------------------------------------------------------- the search
def _reduce(lin: F32, max_side: int) -> tuple[F64, F64]:
    """Area-averaged copy with at most ``max_side`` px and its (x, y) scale factors."""
    h, w = lin.shape[:2]
    f = min(1.0, max_side / max(h, w))
    if f >= 1.0:
        return lin.astype(np.float64), np.array([1.0, 1.0])
    ws, hs = max(8, round(w * f)), max(8, round(h * f))
    small = cv2.resize(lin, (ws, hs), interpolation=cv2.INTER_AREA)
    return np.asarray(small, dtype=np.float64), np.array([ws / w, hs / h])


def _to_work(p: F64, k: F64) -> F64:
    return (p + 0.5) * k - 0.5


def _from_work(p: F64, k: F64) -> F64:
    return (p + 0.5) / k - 0.5


def _robust_background(img: F64, sigma: F64) -> F64:
    """Smooth background per channel (veil, vignetting), with the phantom left out:
    a wide normalised Gaussian average, excluding pixels that stand out of it."""
    h, w = img.shape[:2]
    s = max(h, w) / 10.0
    wt = np.ones((h, w), np.float64)
    bg = img
    for _ in range(3):
        num = cv2.GaussianBlur(img * wt[..., None], (0, 0), s, borderType=cv2.BORDER_REFLECT)
        den = cv2.GaussianBlur(wt, (0, 0), s, borderType=cv2.BORDER_REFLECT)
        bg = num / np.maximum(den, 1e-6)[..., None]
        z = np.sum(((img - bg) / sigma) ** 2, axis=2)
        zs = cv2.GaussianBlur(z, (0, 0), 1.5)
        wt = (zs < 3.0 + 6.0 * float(np.median(np.abs(zs - np.median(zs)))) * 1.4826
              ).astype(np.float64)
        wt = np.asarray(cv2.erode(wt, np.ones((5, 5), np.uint8)), dtype=np.float64)
    return np.asarray(bg, dtype=np.float64)


def _start_quads(img: F64, sigma: F64) -> list[F64]:
    """First outlines (working px, clockwise from top-left) of phantom-like blobs."""
    h, w = img.shape[:2]
    # band-pass at the plates' scale: the veil and vignetting are smoother, noise finer
    s1 = max(h, w) / 100.0
    dog = (cv2.GaussianBlur(img, (0, 0), s1, borderType=cv2.BORDER_REFLECT)
           - cv2.GaussianBlur(img, (0, 0), 4 * s1, borderType=cv2.BORDER_REFLECT))
    z = np.sum((dog / sigma) ** 2, axis=2)
    zs = cv2.GaussianBlur(z.astype(np.float32), (0, 0), 2 * s1)
    # the band-pass responds to the image border (vignetting): not searched there
    edge = int(math.ceil(4 * s1))
    inner = np.zeros_like(zs, dtype=bool)
    inner[edge:h - edge, edge:w - edge] = True
    zs[~inner] = float(np.median(zs[inner]))
    med = float(np.median(zs))
    mad = 1.4826 * float(np.median(np.abs(zs - med))) + 1e-9
    out: list[F64] = []
    for k in (8.0, 4.0):
        bw = (zs > med + k * mad).astype(np.uint8)
        bw = np.asarray(cv2.morphologyEx(bw, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8)),
                        np.uint8)
        n, lab, stats, _ = cv2.connectedComponentsWithStats(bw, connectivity=8)
        if n < 2:
            continue
        mass = np.array([float(zs[lab == i].sum()) for i in range(1, n)])
        lbl = int(np.argmax(mass)) + 1
        if stats[lbl, cv2.CC_STAT_AREA] < 30:
            continue
        cnts, _ = cv2.findContours((lab == lbl).astype(np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_NONE)
        hull = cv2.convexHull(max(cnts, key=cv2.contourArea))
        quad = _hull_quad(hull)
        if quad is None:
            quad = np.asarray(cv2.boxPoints(cv2.minAreaRect(hull)), dtype=np.float64)
        quad = _clockwise(quad)
        out.append(quad)
        bx, by, bw0, bh0 = (float(v) for v in cv2.boundingRect(hull))
        out.append(np.array([[bx, by], [bx + bw0, by], [bx + bw0, by + bh0], [bx, by + bh0]]))
        # a blob cut by the image border: also start from a square outline beyond it
        x0, y0, bw_, bh_ = (int(v) for v in cv2.boundingRect(hull))
        side = max(bw_, bh_)
        if y0 + bh_ >= h - 1 - edge and bh_ < side:
            out.append(_clockwise(np.array([[x0, y0], [x0 + bw_, y0], [x0 + bw_, y0 + side],
                                            [x0, y0 + side]], dtype=np.float64)))
        if y0 <= edge and bh_ < side:
            out.append(_clockwise(np.array([[x0, y0 + bh_ - side], [x0 + bw_, y0 + bh_ - side],
                                            [x0 + bw_, y0 + bh_], [x0, y0 + bh_]],
                                           dtype=np.float64)))
        if (x0 <= edge or x0 + bw_ >= w - 1 - edge) and bw_ < side:
            xa = x0 + bw_ - side if x0 <= edge else x0
            out.append(_clockwise(np.array([[xa, y0], [xa + side, y0], [xa + side, y0 + bh_],
                                            [xa, y0 + bh_]], dtype=np.float64)))
        break
    return out


def _clockwise(quad: F64) -> F64:
    """Vertices clockwise in the image (y down), starting nearest the top-left."""
    c = quad.mean(axis=0)
    q = quad[np.argsort(np.arctan2(quad[:, 1] - c[1], quad[:, 0] - c[0]))]
    k = int(np.argmin(q[:, 0] + q[:, 1]))
    return np.roll(q, -k, axis=0)


def _frame_for(img: F64, sigma: F64, quad: F64, blur: float, max_blur: float
               ) -> tuple[_Frame, int]:
    h, w = img.shape[:2]
    side = float(np.max(np.linalg.norm(quad - np.roll(quad, 1, axis=0), axis=1)))
    m = 0.12 * side + 3.0 * blur + 2.0
    x0 = int(max(0, np.floor(quad[:, 0].min() - m)))
    y0 = int(max(0, np.floor(quad[:, 1].min() - m)))
    x1 = int(min(w, np.ceil(quad[:, 0].max() + m)))
    y1 = int(min(h, np.ceil(quad[:, 1].max() + m)))
    half = int(math.ceil(3.5 * max_blur)) + 1
    fr = _Frame(img, sigma, np.array([(w - 1) / 2, (h - 1) / 2]), 0.5 * math.hypot(w, h),
                (x0, y0, max(x1, x0 + 4), max(y1, y0 + 4)), half + 1)
    return fr, 2 * half + 1


def _run(fit: _Fit, theta: F64, *, free_lam: bool, max_blur: float, nfev: int
         ) -> tuple[F64, float, object]:
    from scipy.optimize import least_squares

    th = np.asarray(theta[:9] if not free_lam else theta, dtype=np.float64)
    if free_lam and th.size < 10:
        th = np.append(th, 0.0)
    lo = np.full(th.size, -np.inf)
    hi = np.full(th.size, np.inf)
    lo[8], hi[8] = math.log(0.3), math.log(max_blur)
    th[8] = float(np.clip(th[8], lo[8] + 1e-6, hi[8] - 1e-6))
    if free_lam:
        lo[9], hi[9] = -0.25, 0.25
    sol = least_squares(fit.residual, th, jac=fit.jacobian, bounds=(lo, hi), method="trf",
                        x_scale="jac", max_nfev=nfev, xtol=1e-6, ftol=1e-8)
    return np.asarray(sol.x, dtype=np.float64), float(2.0 * sol.cost), sol


def _blob_starts(img: F64, sigma: F64, aspect_m: float) -> list[F64]:
    """Start outlines from the band-passed energy blob: its convex-hull quadrilateral
    and its bounding box completed to the target's aspect (blobs often cover only the
    better lit part of a faint phantom), anchored at its top, middle or bottom."""
    out: list[F64] = []
    for q in _start_quads(img, sigma):
        out.append(q)
    if not out:
        return out
    allq = np.concatenate(out)
    x0, y0 = allq.min(axis=0)
    x1, y1 = allq.max(axis=0)
    bw, _bh = x1 - x0, y1 - y0
    for a in (1.0, 0.85, 0.7):
        hh = bw / (a * aspect_m)
        for ya in (y0, 0.5 * (y0 + y1) - 0.5 * hh, y1 - hh):
            out.append(np.array([[x0, ya], [x1, ya], [x1, ya + hh], [x0, ya + hh]]))
    return out


def _score_orientations(fit: _Fit, theta: F64, colour_fit: object) -> list[tuple[float, F64]]:
    """``(colour-fit score, theta)`` for each way the fitted outline can be the layout's
    (rolls of the four corners; only 0 and 180 deg for a non-square target)."""
    m = fit.lay.model
    square = (np.allclose(m.breaks_u, -m.breaks_u[::-1])
              and np.allclose(m.breaks_u, -m.breaks_v_top_down))
    ng = len(fit.lay.groups)
    pts, codes = m.plate_centres()
    out = []
    for k in ((0, 1, 2, 3) if square else (0, 2)):
        th = theta.copy()
        th[:8] = np.roll(theta[:8].reshape(4, 2), -k, axis=0).ravel()
        _a, coef, _r, _c = fit.evaluate(th)
        px = fit.to_pixels(th, pts)
        x0, y0, x1, y1 = fit.fr.rect
        gx = (px[:, 0] - x0 - (x1 - x0) / 2) / max(x1 - x0, 1)
        gy = (px[:, 1] - y0 - (y1 - y0) / 2) / max(y1 - y0, 1)
        col = coef[:ng] + coef[ng:2 * ng] * gx[:, None] + coef[2 * ng:3 * ng] * gy[:, None]
        # only cells whose centre is seen (a phantom cut by the image border)
        seen = (np.abs(gx) < 0.5) & (np.abs(gy) < 0.5)
        sel = [q for q in range(len(codes)) if seen[q]]
        if len(sel) < 6:
            continue
        score = colour_fit(m, col[sel].astype(np.float32),  # type: ignore[operator]
                           [codes[q] for q in sel])
        out.append((float(score), th))
    out.sort(key=lambda x: x[0])
    return out


def detect_lowcontrast_corners(
    image: ArrayLike,
    phantom: Phantom | None = None,
    *,
    linearize: float = 2.2,
    max_sigma_px: float = 1.5,
    min_visibility: float = ROSE_K,
    max_colour_score: float = 0.5,
    search_px: int = 120,
    n_starts: int = 4,
    max_residual_var: float = 1.4,
) -> Any:
    """Find the phantom's labelled corners in a low-contrast (turbid) frame by a
    photometric fit of the whole layout (see the module notes).

    Parameters
    ----------
    image : ndarray (H, W, 3)
        RGB, uint8 or float in [0, 1].
    phantom : Phantom, optional
        The target description (default: the article's phantom).
    linearize : float
        Exponent undoing the image's gamma (the model is linear in radiance).
    max_sigma_px : float
        Largest one-sigma uncertainty (pixels, per coordinate) of a reported corner.
    min_visibility : float
        Smallest visibility (:func:`corner_visibility`, computed on the fitted model) of
        a reported corner: both of its lines must be visible near it.
    max_colour_score : float
        Largest unexplained fraction of the plate colours under the layout's albedos
        for the best orientation (it must also beat the runner-up by a factor 1.5).
    search_px : int
        Size (longest side) of the reduced image the phantom is searched in.
    n_starts : int
        How many start outlines (the best by their initial residual) are fitted there.
    max_residual_var : float
        Largest residual variance of the fine fit in noise units (1 = the noise alone;
        correct fits measured 1.1-1.3, a fit a plate off 1.9): above it nothing is
        reported.

    Returns
    -------
    OpticalCorners
        As :func:`sonoptic.calibration.optical_corners.detect_optical_corners`;
        ``found`` is False (and every corner ``missing``) when the fit is not confident.

    Raises
    ------
    CalibrationError
        The image is not an RGB image.
    """
    from sonoptic.calibration.optical_corners import OpticalCorners, _as_float_rgb, _colour_fit

    model = TargetModel(phantom or Phantom())
    lay = _Layout.of(model)
    raw = np.asarray(image)
    if raw.ndim not in (2, 3):
        raise CalibrationError(f"image: expected an RGB image (H, W, 3), got shape {raw.shape}")
    lin = _as_float_rgb(raw, linearize)
    h, w = lin.shape[:2]
    nodes = model.corner_nodes()
    all_ids = [c for c, _, _ in nodes]
    empty = OpticalCorners([], np.zeros((0, 2)), np.zeros(0), list(all_ids), [], None, False)
    sig_full = image_noise(lin[::4])
    # 1. search on a small copy
    ws, ks = _reduce(lin, search_px)
    sig_s = sig_full * math.sqrt(ks[0] * ks[1])
    aspect_m = float((model.breaks_u[-1] - model.breaks_u[0])
                     / (model.breaks_v_top_down[0] - model.breaks_v_top_down[-1]))
    starts = _blob_starts(ws, sig_s, aspect_m)
    if not starts:
        return empty
    # every start is scored on one region (the union of the starts, with a margin)
    allq = np.concatenate(starts)
    lo, hi = allq.min(axis=0), allq.max(axis=0)
    mg = 0.15 * float((hi - lo).max())
    hs, wsz = ws.shape[:2]
    half = int(math.ceil(3.5 * 4.0)) + 1
    rect = (int(max(0, lo[0] - mg)), int(max(0, lo[1] - mg)), int(min(wsz, hi[0] + mg)),
            int(min(hs, hi[1] + mg)))
    if rect[2] - rect[0] < 8 or rect[3] - rect[1] < 8:
        return empty
    fr_s = _Frame(ws, sig_s, np.array([(wsz - 1) / 2, (hs - 1) / 2]),
                  0.5 * math.hypot(wsz, hs), rect, half + 1)
    fit_s = _Fit(lay, fr_s, 2 * half + 1)
    bg_s = fit_s.background_rss()
    lb0 = math.log(1.5)

    def rss_of(q: F64) -> float:
        return float((fit_s.residual(np.r_[q.ravel(), lb0]) ** 2).sum())

    cand = sorted(((rss_of(q), q) for q in starts), key=lambda x: x[0])[:n_starts]
    refined = []
    for _r0, q in cand:
        th, rss, _sol = _run(fit_s, np.r_[q.ravel(), lb0], free_lam=False, max_blur=4.0,
                             nfev=25)
        refined.append((rss, th))
    rss_s, th_s = min(refined, key=lambda x: x[0])
    # the grid is periodic: a fit can settle a plate off. Try the outlines one plate
    # shifted or one plate larger/smaller along each axis through the fitted mapping
    ps = model.phantom.plate_size_m
    outer = fit_s.outer
    for _round in range(3):
        h_s = fit_s.hom(th_s)
        alts = []
        for du, dv, su, sv in ((1, 0, 0, 0), (-1, 0, 0, 0), (0, 1, 0, 0), (0, -1, 0, 0),
                               (0, 0, 1, 0), (0, 0, -1, 0), (0, 0, 0, 1), (0, 0, 0, -1)):
            half_u = float(outer[:, 0].max()) + 0.5 * su * ps
            half_v = float(outer[:, 1].max()) + 0.5 * sv * ps
            o2 = np.sign(outer) * [half_u, half_v] + [du * ps, dv * ps]
            q = _apply(h_s, o2)
            alts.append((rss_of(q), q))
        alts.sort(key=lambda x: x[0])
        improved = False
        for _r0, q in alts[:2]:
            th, rss, _sol = _run(fit_s, np.r_[q.ravel(), lb0], free_lam=False, max_blur=4.0,
                                 nfev=25)
            if rss < rss_s - 1.0:
                rss_s, th_s, improved = rss, th, True
        if not improved:
            break
    if bg_s - rss_s < 100.0:
        return empty
    # 2. fine fit at a scale where the blur is about 2 px
    blur_full = float(np.exp(th_s[8])) / ks[0]
    fine_side = int(np.clip(max(h, w) * 2.0 / max(blur_full, 1e-3), search_px, 480))
    wf, kf = _reduce(lin, fine_side)
    sig_f = sig_full * math.sqrt(kf[0] * kf[1])
    q_f = _to_work(_from_work(th_s[:8].reshape(4, 2), ks), kf)
    b_f = max(0.5, blur_full * kf[0])
    max_blur = 2.5 * b_f + 1.0
    fr_f, kszf = _frame_for(wf, sig_f, q_f, b_f, max_blur)
    fit_f = _Fit(lay, fr_f, kszf)
    th_f, rss_f, _sol = _run(fit_f, np.r_[q_f.ravel(), math.log(b_f), 0.0], free_lam=True,
                             max_blur=max_blur, nfev=40)
    n_data = fit_f.y.size
    bg_f = fit_f.background_rss()
    moved = float(np.abs(th_f[:8] - q_f.ravel()).max()) / kf[0] * ks[0]
    if bg_f - rss_f < 100.0 or moved > 3.0:
        empty.score = math.nan
        return empty
    # 3. labelling
    orient = _score_orientations(fit_f, th_f, _colour_fit)
    if not orient:
        return empty
    score, th_f = orient[0]
    if score > max_colour_score or (len(orient) > 1 and orient[1][0] < 1.5 * score):
        empty.score = score
        return empty
    # 4. corners and their covariance
    a, coef, res, _cov = fit_f.evaluate(th_f)
    n_par = th_f.size + a.shape[1]
    s2 = max(1.0, float((res ** 2).sum()) / max(n_data - 3 * a.shape[1] - th_f.size, 1))
    if s2 > max_residual_var:
        # structure left in the residuals: a wrong outline (a plate off, a local minimum)
        empty.score = score
        return empty
    jac = fit_f.jacobian(th_f)
    try:
        cov_t = s2 * np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        return empty
    ids_all = [c for c, _, _ in nodes]
    uv_plane = np.array([model.node_uv(i, j) for _, i, j in nodes])
    p0 = _from_work(fit_f.to_pixels(th_f, uv_plane), kf)
    jp = np.empty((p0.size, th_f.size))
    for k in range(th_f.size):
        step = 1e-4 if k < 8 else 1e-6
        t2 = th_f.copy()
        t2[k] += step
        jp[:, k] = (_from_work(fit_f.to_pixels(t2, uv_plane), kf) - p0).ravel() / step
    cov_p = jp @ cov_t @ jp.T
    sig_c = _SIGMA_SCALE * np.sqrt(np.maximum(0.5 * (np.diag(cov_p)[0::2]
                                                    + np.diag(cov_p)[1::2]), 0.0))
    # visibility on the fitted (noise-free) model, local residuals
    model_img = fit_f.y - res / fit_f.w
    x0, y0, x1, y1 = fr_f.rect
    yy, xx = np.mgrid[y0:y1, x0:x1]
    xy = np.c_[xx.ravel(), yy.ravel()].astype(np.float64)
    pl = fit_f.plane(th_f, xy)
    vis = _visibility(model, pl, model_img, sig_f, ids_all, reach=0.5,
                      px_m=fit_f._delta(th_f))
    r2 = np.sum(res ** 2, axis=1) / 3.0
    loc = 0.4 * model.phantom.plate_size_m
    ids, uv, sig, missing, outside = [], [], [], [], []
    for k, (cid, _i, _j) in enumerate(nodes):
        p = p0[k]
        if not (-0.5 <= p[0] <= w - 0.5 and -0.5 <= p[1] <= h - 0.5):
            outside.append(cid)
            continue
        near = (np.abs(pl[:, 0] - uv_plane[k, 0]) < loc) & (np.abs(pl[:, 1] - uv_plane[k, 1]) < loc)
        nn = int(near.sum())
        local = float(r2[near].mean()) if nn else math.inf
        ok_local = nn >= 8 and local <= 1.5 * s2 + 3.0 * math.sqrt(2.0 / (3.0 * nn))
        if not (vis.get(cid, 0.0) >= min_visibility and ok_local and sig_c[k] <= max_sigma_px):
            missing.append(cid)
            continue
        ids.append(cid)
        uv.append(p)
        sig.append(float(sig_c[k]))
    hom = None
    if len(ids) >= 4:
        src = np.array([model.node_uv(i, j) for c, i, j in nodes if c in ids])
        hr, _ = cv2.findHomography(src, np.asarray(uv), 0)
        hom = None if hr is None else np.asarray(hr, dtype=np.float64)
    del n_par
    return OpticalCorners(ids, np.asarray(uv, dtype=np.float64).reshape(-1, 2),
                          np.asarray(sig, dtype=np.float64), missing, outside, hom, True,
                          float(score))
