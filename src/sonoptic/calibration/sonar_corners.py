"""Automatic sonar corners of the phantom in a polar sonar frame, by a footprint fit.

Raw sonar frames are too speckled (contrast-to-noise about 0.3) for local edge picking, so
the phantom's whole echo is fitted: a vertical plate of the known layout (the
:class:`~sonoptic.calibration.phantom.TargetModel`), placed by its centre and its rotation
about the vertical, predicts for every (range cell, beam) -- through the frame's *true*
bearing and range tables, so mirrored, uneven or offset tables do not matter -- where the
arc of all elevations at that bearing and range meets the plate and which material is
there (aluminium echoes strongly, acrylic weakly). The pose is fitted by least squares to
the frame averaged over cells of a few bins and beams; the corners' bearings and ranges
are then read off the fitted plate (outer corners ``f0..f3`` and the inner material
corners ``n<r><c>``), each with a one-sigma uncertainty and their joint covariance
propagated from the fit. See :func:`detect_sonar_corners`.

The model, per range cell ``[r_k, r_k+1]`` (its true bin edges) and beam bearing
``theta``: the plane ``n . p = D`` meets the elevation arc of range ``r`` at
``phi = alpha +- arccos(D / (r rho))`` (``rho``, ``alpha`` from ``n`` and ``theta``), so the
echo energy of the cell is the vertical pattern integrated *exactly* between the two
cell edges' elevations (the footprint density ``|dphi/dr|`` and the grazing singularity
at the plate's nearest range come out right at any cell size), times the incidence term
``cos^2 = (D / r)^2``, times the material read from a pre-rendered, anti-aliased plate
texture along the arc; then blurred by the horizontal beam width and the range
resolution. Echo levels are solved per pose (variable projection, non-negative).

References
----------
.. [1] "Underwater Optical-Sonar Image Fusion Systems", Sensors 22, 2022, section 2.3.
.. [2] G. Golub, V. Pereyra, "Separable nonlinear least squares: the variable projection
   method and its applications", Inverse Problems 19, 2003.
.. [3] W. K. Newey, K. D. West, "A simple, positive semi-definite, heteroskedasticity and
   autocorrelation consistent covariance matrix", Econometrica 55, 1987.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from sonoptic.calibration._kernels import bilinear_add
from sonoptic.calibration._threads import one_blas_thread
from sonoptic.calibration.model import CalibrationError
from sonoptic.calibration.phantom import TargetModel
from sonoptic.sim.scene import Phantom
from sonoptic.sonar.frame import SonarFrame

__all__ = ["SonarCorners", "detect_sonar_corners"]

F64 = NDArray[np.float64]
F32 = NDArray[np.float32]


@dataclass
class SonarCorners:
    """Corners found in one sonar frame: ids, bearings, ranges and their uncertainties.

    ``covariance`` (``2n x 2n`` for ``n = len(ids)``) orders the variables
    ``[bearing_0 .. bearing_{n-1}, range_0 .. range_{n-1}]`` in radians and metres; it
    holds the correlation the corners of one ping share through the one fitted plate
    pose, plus independent per-corner floors on the diagonal, and its diagonal equals
    ``sigma_bearing_rad ** 2`` and ``sigma_range_m ** 2``. ``None`` when not known.
    """

    ids: list[str]
    bearing_rad: F64
    range_m: F64
    sigma_bearing_rad: F64
    sigma_range_m: F64
    missing: list[str] = field(default_factory=list)
    found: bool = True
    covariance: F64 | None = None


def _rot_x(a: float) -> F64:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _soft_intervals(x: F64, breaks: F64, width: float) -> F64:
    """Soft membership (n_intervals, len(x)) of ``x`` in the intervals between sorted
    ``breaks`` (logistic edges of scale ``width``)."""
    e = 0.5 * (1.0 + np.tanh((x[None, :] - breaks[:, None]) / (2.0 * width)))
    return np.asarray(e[:-1] - e[1:], np.float64)


@dataclass(frozen=True)
class _Texture:
    """The plate's echo materials on a fine (u, v) grid: channel 0 the strong echo
    (aluminium: frame and metal plates, at their relative backscatter), channel 1 the
    weak one (acrylic), each anti-aliased by logistic edges."""

    image: F32  # (n_v, n_u, 2), row 0 at v = v0
    u0: float
    v0: float
    res: float


_TEXTURES: dict[tuple[Any, ...], _Texture] = {}


def _texture(model: TargetModel, soft_m: float, res_m: float = 0.004) -> _Texture:
    key = (model.phantom, round(soft_m, 6), round(res_m, 6))
    tex = _TEXTURES.get(key)
    if tex is not None:
        return tex
    bu = np.asarray(model.breaks_u, dtype=np.float64)
    bv = np.asarray(model.breaks_v_top_down[::-1], dtype=np.float64)  # bottom to top
    ph = model.phantom
    codes = model.cells[1:-1, 1:-1][::-1]  # rows bottom to top: frame + plates
    strong = np.zeros(codes.shape)
    weak = np.zeros(codes.shape)
    cls = model._classes(sonar=True)
    for (i, j), ch in np.ndenumerate(codes):
        if cls[ch] == "A":
            weak[i, j] = 1.0
        elif ch == "F":
            strong[i, j] = ph.frame_backscatter
        else:
            strong[i, j] = ph.material(ch).backscatter
    strong /= max(float(strong.max()), 1e-9)
    margin = 6 * soft_m + 2 * res_m
    uu = np.arange(bu[0] - margin, bu[-1] + margin + res_m, res_m)
    vv = np.arange(bv[0] - margin, bv[-1] + margin + res_m, res_m)
    cu = _soft_intervals(uu, bu, soft_m)  # (n_cols, n_u)
    cv = _soft_intervals(vv, bv, soft_m)  # (n_rows, n_v)
    img = np.stack([cv.T @ strong @ cu, cv.T @ weak @ cu], axis=-1).astype(np.float32)
    tex = _Texture(np.ascontiguousarray(img), float(uu[0]), float(vv[0]), res_m)
    if len(_TEXTURES) > 16:
        _TEXTURES.clear()
    _TEXTURES[key] = tex
    return tex


class _Stage:
    """One sampling of the frame (cells of ``step_r`` bins x ``step_b`` beams over a
    window) with its data and the footprint model on it."""

    def __init__(self, pw: F32, bs: F64, edges: F64, bg: F64, win: tuple[int, int, int, int],
                 step_r: int, step_b: int, tex: _Texture, half_ap: float, r_ls: F64,
                 beam_sigma_rad: float, pulse_sigma_bins: float, n_sub: int) -> None:
        i0, i1, j0, j1 = win
        nr = (i1 - i0) // step_r
        nb = (j1 - j0) // step_b
        self.nr, self.nb = nr, nb
        self.data: F64 = np.sqrt(np.maximum(_block_mean(
            pw[i0:i0 + nr * step_r, j0:j0 + nb * step_b], step_r, step_b), 0.0))
        self.theta: F64 = bs[j0:j0 + nb * step_b].reshape(nb, step_b).mean(axis=1)
        self.edges: F64 = edges[i0:i0 + nr * step_r + 1:step_r]
        self.r_mid: F64 = 0.5 * (self.edges[:-1] + self.edges[1:])
        bgc = bg[i0:i0 + nr * step_r].reshape(nr, step_r).mean(axis=1)
        self.bg: F64 = np.broadcast_to((bgc / max(float(bgc.mean()), 1e-12))[:, None],
                                       (nr, nb)).reshape(-1)
        self.st, self.ct = np.sin(self.theta), np.cos(self.theta)
        self.tex, self.half_ap, self.r_ls, self.n_sub = tex, half_ap, r_ls, n_sub
        db = float(np.median(np.abs(np.diff(bs)))) if bs.size > 1 else 1.0
        box_var = (step_b ** 2 - 1) / 12.0 * db ** 2
        self.sig_b = math.sqrt(beam_sigma_rad ** 2 + box_var) / (step_b * db)
        self.sig_r = pulse_sigma_bins / step_r
        self.kappa = math.sqrt(math.log(2.0)) / half_ap
        d = self.data.reshape(-1)
        self.target = d ** 2
        self.wgt = 1.0 / np.maximum(d, 0.05 * float(np.median(d)) + 1e-9)
        # the constant and background columns of the level solve, weighted, and their
        # parts of the normal equations (the same for every pose)
        self._cw = np.stack([self.wgt, self.bg * self.wgt], axis=1)
        self._gcc = self._cw.T @ self._cw
        self._tw = self.target * self.wgt
        self._hc = self._cw.T @ self._tw
        self.win = win
        self.step = (step_r, step_b)

    def axes(self, p: F64) -> tuple[F64, F64, F64, F64]:
        """Plate centre and axes u, v, n in the sonar frame for ``(x, y, z, yaw)``
        (centre in the level frame, yaw about the vertical)."""
        c, a, b, n = self._axes_batch(np.asarray(p, np.float64).reshape(1, 4))
        return c[0], a[0], b[0], n[0]

    def _axes_batch(self, p: F64) -> tuple[F64, F64, F64, F64]:
        ps = p[:, 3]
        cs, sn = np.cos(ps), np.sin(ps)
        zero = np.zeros_like(ps)
        a_l = np.stack([cs, sn, zero], axis=1)
        n_l = np.stack([sn, -cs, zero], axis=1)  # a x b with b vertical
        b_l = np.stack([zero, zero, np.ones_like(ps)], axis=1)
        rl = self.r_ls  # rows @ r_ls == (r_ls.T @ column)
        return p[:, :3] @ rl, a_l @ rl, b_l @ rl, n_l @ rl

    def maps_batch(self, p: F64) -> tuple[F64, F64]:
        """Strong and weak echo maps ``(k, nr, nb)`` of the plate at poses ``p (k, 4)``."""
        from scipy.special import erf

        p = np.asarray(p, np.float64).reshape(-1, 4)
        k = p.shape[0]
        c, a, b, n = self._axes_batch(p)
        dist = np.einsum("ki,ki->k", n, c)
        sgn_n = np.where(dist < 0, -1.0, 1.0)
        n = n * sgn_n[:, None]
        dist = np.abs(dist)
        aa = n[:, :1] * self.st + n[:, 1:2] * self.ct  # (k, nb)
        rho = np.hypot(aa, n[:, 2:3]) + 1e-12
        alpha = np.arctan2(np.broadcast_to(n[:, 2:3], aa.shape), aa)
        # the bulky per-sample arithmetic in float32 (sub-micrometre at 10 m)
        ck = ((dist[:, None] / rho)[:, None, :] / self.edges[None, :, None]).astype(np.float32)
        acs = np.arccos(np.minimum(ck, np.float32(1.0)))  # 0 before the nearest range
        inc = ((dist[:, None] / self.r_mid[None, :]) ** 2).astype(np.float32)  # (k, nr)
        f32 = np.float32
        au = (a[:, :1] * self.st + a[:, 1:2] * self.ct)[:, None, :].astype(f32)
        bu = (b[:, :1] * self.st + b[:, 1:2] * self.ct)[:, None, :].astype(f32)
        a2 = a[:, 2, None, None].astype(f32)
        b2 = b[:, 2, None, None].astype(f32)
        tex = self.tex
        inv = f32(1.0 / tex.res)
        # texture coordinates directly: (u - u0) / res = r (...) / res - (c.a + u0) / res
        cau = ((np.einsum("ki,ki->k", c, a) + tex.u0) / tex.res)[:, None, None].astype(f32)
        cbv = ((np.einsum("ki,ki->k", c, b) + tex.v0) / tex.res)[:, None, None].astype(f32)
        r = (self.r_mid[None, :, None] * inv).astype(f32)
        alpha = alpha.astype(f32)
        h32, kap = f32(self.half_ap), f32(self.kappa)
        nr, nb = self.nr, self.nb
        s_map = np.zeros((k, nr, nb))
        w_map = np.zeros((k, nr, nb))
        for sgn in (1.0, -1.0):
            ph = alpha[:, None, :] + f32(sgn) * acs
            lo = np.clip(np.minimum(ph[:, :-1], ph[:, 1:]), -h32, h32)
            hi = np.clip(np.maximum(ph[:, :-1], ph[:, 1:]), -h32, h32)
            energy = (erf(kap * hi) - erf(kap * lo)) * inc[:, :, None]
            if not np.any(energy > 0):
                continue
            mat = np.zeros((k * nr, nb, 2), np.float32)
            for m in range(self.n_sub):
                phk = lo + f32((m + 0.5) / self.n_sub) * (hi - lo)
                cp, sp = np.cos(phk), np.sin(phk)
                mx = (r * (cp * au + sp * a2) - cau).reshape(k * nr, nb)
                my = (r * (cp * bu + sp * b2) - cbv).reshape(k * nr, nb)
                # exact bilinear look-up: cv2.remap rounds the positions to 1/32 of a
                # texel (0.125 mm), which made the model piecewise constant in the pose
                # and its forward-difference Jacobians (steps of 0.1 mm) noise
                bilinear_add(tex.image, mx, my, mat)
            mat4 = mat.reshape(k, nr, nb, 2)
            s_map += energy * mat4[..., 0]
            w_map += energy * mat4[..., 1]
        return self._blur(s_map), self._blur(w_map)

    def _blur(self, m: F64) -> F64:
        """Gaussian blur of each map of ``m (k, nr, nb)`` (zero outside the window)."""
        k, nr, nb = m.shape
        sb, sr = max(0.3, self.sig_b), max(0.3, self.sig_r)
        hb, hr = int(math.ceil(3 * sb)), int(math.ceil(3 * sr))
        kx = np.exp(-0.5 * (np.arange(-hb, hb + 1) / sb) ** 2)
        ky = np.exp(-0.5 * (np.arange(-hr, hr + 1) / sr) ** 2)
        pad = np.zeros((k, nr + 2 * hr, nb))
        pad[:, hr:hr + nr] = m
        out = cv2.sepFilter2D(pad.reshape(k * (nr + 2 * hr), nb), -1, kx / kx.sum(),
                              ky / ky.sum(), borderType=cv2.BORDER_CONSTANT)
        return np.asarray(out, np.float64).reshape(k, nr + 2 * hr, nb)[:, hr:hr + nr]

    def maps(self, p: F64) -> tuple[F64, F64]:
        """Strong and weak echo maps ``(nr, nb)`` of the plate at pose ``p``."""
        s, w = self.maps_batch(np.asarray(p, np.float64).reshape(1, 4))
        return s[0], w[0]

    def levels_batch(self, p: F64) -> tuple[F64, F64]:
        """Non-negative echo levels ``(k, 4)`` (strong, weak, constant, background
        profile) for poses ``p (k, 4)`` and the predicted power ``(k, N)`` (weighted
        power-domain least squares)."""
        from scipy.optimize import nnls

        s_map, w_map = self.maps_batch(p)
        k = s_map.shape[0]
        nn = self.nr * self.nb
        sw = np.stack([s_map.reshape(k, nn), w_map.reshape(k, nn)], axis=1)  # (k, 2, N)
        sww = sw * self.wgt
        cw = self._cw  # (N, 2) weighted constant and background columns
        g = np.empty((k, 4, 4))
        g[:, :2, :2] = sww @ sww.transpose(0, 2, 1)
        g[:, :2, 2:] = sww @ cw
        g[:, 2:, :2] = g[:, :2, 2:].transpose(0, 2, 1)
        g[:, 2:, 2:] = self._gcc
        hv = np.empty((k, 4))
        hv[:, :2] = sww @ self._tw
        hv[:, 2:] = self._hc
        g[:, np.arange(4), np.arange(4)] += 1e-12 * (np.trace(g, axis1=1, axis2=2)[:, None]
                                                    + 1e-30)
        try:
            coef = np.linalg.solve(g, hv[..., None])[..., 0]
        except np.linalg.LinAlgError:
            coef = np.full((k, 4), -1.0)
        for i in np.nonzero(np.any(coef < 0, axis=1) | ~np.all(np.isfinite(coef), axis=1))[0]:
            try:
                lc = np.linalg.cholesky(g[i])
                coef[i], _ = nnls(lc.T, np.linalg.solve(lc, hv[i]))
            except np.linalg.LinAlgError:
                coef[i] = 0.0
        e = (coef[:, 0, None] * sw[:, 0] + coef[:, 1, None] * sw[:, 1] + coef[:, 2, None]
             + coef[:, 3, None] * self.bg[None, :])
        return np.asarray(coef, np.float64), np.asarray(e, np.float64)

    def levels(self, q: F64) -> tuple[F64, F64]:
        coef, e = self.levels_batch(np.asarray(q, np.float64).reshape(1, 4))
        return coef[0], e[0]

    def resid_batch(self, p: F64) -> F64:
        _c, e = self.levels_batch(p)
        return np.sqrt(np.maximum(e, 1e-12)) - self.data.reshape(1, -1)

    def resid(self, q: F64) -> F64:
        f = self.resid_batch(np.asarray(q, np.float64).reshape(1, 4))[0]
        self._last = (np.array(q, np.float64), f)
        return f

    def jac(self, q: F64) -> F64:
        """Forward-difference Jacobian of :meth:`resid`, the four steps in one batch."""
        q = np.asarray(q, np.float64)
        last = getattr(self, "_last", None)
        f0 = last[1] if last is not None and np.array_equal(last[0], q) else self.resid(q)
        steps = np.array([1e-4, 1e-4, 1e-4, 2e-5])
        fp = self.resid_batch(q[None, :] + np.diag(steps))
        return np.asarray(((fp - f0[None, :]) / steps[:, None]).T, np.float64)

    def footprint_box(self, q: F64, frac: float = 0.02) -> tuple[int, int, int, int] | None:
        """Sample-index box ``(k0, k1, l0, l1)`` where the plate echoes at pose ``q``."""
        s_map, w_map = self.maps(q)
        m = s_map + w_map
        on = m > frac * float(m.max()) if m.max() > 0 else m > 0
        if not on.any():
            return None
        rows = np.nonzero(on.any(axis=1))[0]
        cols = np.nonzero(on.any(axis=0))[0]
        return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1

    def corners(self, p: F64, ids: list[str], uv: dict[str, F64]) -> tuple[F64, F64, F64]:
        c, a, b, _n = self.axes(p)
        pts = np.array([c + uv[i][0] * a + uv[i][1] * b for i in ids]).reshape(-1, 3)
        r = np.linalg.norm(pts, axis=1)
        return (np.arctan2(pts[:, 0], pts[:, 1]), r,
                np.arcsin(np.clip(pts[:, 2] / r, -1.0, 1.0)))


def _block_mean(a: F32, fy: int, fx: int) -> F64:
    """Means over whole ``fy x fx`` blocks of ``a`` (its shape a multiple of them)."""
    ny, nx = a.shape[0] // fy, a.shape[1] // fx
    if fy == 1 and fx == 1:
        return np.asarray(a, np.float64)
    out = cv2.resize(np.ascontiguousarray(a, dtype=np.float32), (nx, ny),
                     interpolation=cv2.INTER_AREA)
    return np.asarray(out, np.float64).reshape(ny, nx)


def _as_model(phantom: Phantom | TargetModel | None) -> TargetModel:
    if phantom is None:
        return TargetModel(Phantom())
    if isinstance(phantom, TargetModel):
        return phantom
    if isinstance(phantom, Phantom):
        return TargetModel(phantom)
    raise CalibrationError(f"phantom: expected a Phantom or TargetModel, got "
                           f"{type(phantom).__name__}")


def _window(table: F64, lo: float, hi: float) -> tuple[int, int]:
    """Index range ``[i0, i1)`` of an increasing table covering values in ``[lo, hi]``."""
    i0 = int(np.searchsorted(table, lo, side="left"))
    i1 = int(np.searchsorted(table, hi, side="right"))
    return max(0, i0), min(table.size, i1)


@dataclass
class _Ping:
    """A frame sorted to increasing range and bearing, in power, with its tables."""

    pw: F32
    bs: F64
    rs: F64
    edges: F64
    bw: float
    db: float
    dr: float
    half_ap: float
    r_ls: F64


def _prepare(frame: SonarFrame, tilt_deg: float | None) -> _Ping:
    b = np.asarray(frame.bearings_rad, dtype=np.float64)
    r = np.asarray(frame.ranges_m, dtype=np.float64)
    raw = np.asarray(frame.intensity)
    inten = raw.astype(np.float32)
    if raw.dtype.kind == "f":
        inten = np.nan_to_num(inten, nan=0.0, posinf=0.0, neginf=0.0)
    if b.size > 1 and b[0] > b[-1]:
        b = b[::-1]
        inten = inten[:, ::-1]
    pw = np.ascontiguousarray(inten)
    np.multiply(pw, pw, out=pw)
    edges = np.empty(r.size + 1)
    if r.size > 1:
        edges[1:-1] = 0.5 * (r[:-1] + r[1:])
        edges[0] = r[0] - (edges[1] - r[0])
        edges[-1] = r[-1] + (r[-1] - edges[-2])
    else:
        edges[:] = [r[0] - 0.005, r[0] + 0.005]
    edges = np.maximum(edges, 1e-3)
    db = float(np.median(np.abs(np.diff(b)))) if b.size > 1 else 0.01
    dr = float(np.median(np.diff(r))) if r.size > 1 else 0.01
    bw = (float(np.median(frame.beam_widths_rad)) if frame.beam_widths_rad is not None
          else 2 * db)
    half_ap = (float(frame.vertical_aperture_rad) / 2 if frame.vertical_aperture_rad
               else math.radians(10.0))
    if tilt_deg is None:
        tilt_deg = float((frame.metadata or {}).get("tilt_deg", 0.0) or 0.0)
    return _Ping(pw, b, r, edges, bw, db, dr, half_ap, _rot_x(math.radians(tilt_deg)))


def _rough_blobs(ping: _Ping, size_m: float, n_peaks: int) -> tuple[list[dict[str, float]],
                                                                     F64]:
    """The strongest plate-sized echoes (at least a target size apart) of the frame in
    cells of about 4 cm x half a beam width, row-normalised (robust z-score per range
    row) and smoothed at a quarter of the target's size: for each its peak and echo
    centroid (bearing, range), bearing spread and the slope ``d range / d bearing``
    along it. Also returns the background power per range bin (median of the fan)."""
    pw = ping.pw
    n_r, n_b = pw.shape
    fr = max(1, int(round(0.04 / ping.dr)))
    fb = max(1, int(round(0.5 * ping.bw / ping.db)))
    nr, nb = n_r // fr, n_b // fb
    blk = _block_mean(pw[:nr * fr, :nb * fb], fr, fb)
    edge = max(1, nb // 30)
    core = blk[:, edge:nb - edge]
    med = np.median(core, axis=1)
    bg = np.interp(np.arange(n_r), (np.arange(nr) + 0.5) * fr - 0.5, med)
    amp = np.sqrt(blk)
    amed = np.median(amp[:, edge:nb - edge], axis=1, keepdims=True)
    mad = np.median(np.abs(amp[:, edge:nb - edge] - amed), axis=1, keepdims=True) * 1.4826
    z = np.clip((amp - amed) / (mad + 1e-6), -2.0, 6.0).astype(np.float32)
    if nr < 8 or nb < 8:
        return [], bg
    r_c = ping.rs[:nr * fr].reshape(nr, fr).mean(axis=1)
    b_c = ping.bs[:nb * fb].reshape(nb, fb).mean(axis=1)
    r_mid = float(np.median(r_c))
    sx = max(1.0, 0.25 * size_m / r_mid / (ping.db * fb))
    sy = max(1.0, 0.25 * size_m / (ping.dr * fr))
    sm = cv2.GaussianBlur(z, (0, 0), sigmaX=sx, sigmaY=sy)
    sm[r_c < max(float(ping.rs[0]) + size_m / 2, 1.0), :] = -np.inf
    sm[:, :edge + 1] = -np.inf
    sm[:, nb - edge - 1:] = -np.inf
    out: list[dict[str, float]] = []
    for _ in range(n_peaks):
        k = int(np.argmax(sm))
        pr, pb = divmod(k, nb)
        peak = float(sm[pr, pb])
        if not math.isfinite(peak) or peak <= 0.0:
            break
        hr = max(1, int(size_m / (ping.dr * fr)))
        hb = max(1, int(size_m / max(float(r_c[pr]), 0.5) / (ping.db * fb)))
        sl = (slice(max(0, pr - hr), pr + hr + 1), slice(max(0, pb - hb), pb + hb + 1))
        loc = sm[sl]
        on = (loc >= 0.5 * peak) & np.isfinite(loc)
        wz = np.where(on, np.maximum(z[sl], 0.0), 0.0).astype(np.float64)
        rr = r_c[sl[0]][:, None]
        bb = b_c[sl[1]][None, :]
        wsum = float(wz.sum())
        blob = {"peak_b": float(b_c[pb]), "peak_r": float(r_c[pr]), "score": peak}
        if wsum > 0:
            mb = float((wz * bb).sum() / wsum)
            mr = float((wz * rr).sum() / wsum)
            vb = float((wz * (bb - mb) ** 2).sum() / wsum)
            cbr = float((wz * (bb - mb) * (rr - mr)).sum() / wsum)
            pb_w = wz.sum(axis=0)
            pr_w = wz.sum(axis=1)
            cb = np.cumsum(pb_w) / wsum
            cr = np.cumsum(pr_w) / wsum
            bcol = b_c[sl[1]]
            rrow = r_c[sl[0]]
            b_lo = float(bcol[min(bcol.size - 1, int(np.searchsorted(cb, 0.05)))])
            b_hi = float(bcol[min(bcol.size - 1, int(np.searchsorted(cb, 0.95)))])
            r_near = float(rrow[min(rrow.size - 1, int(np.searchsorted(cr, 0.15)))])
            blob.update(b=mb, r=mr, spread_b=math.sqrt(max(vb, 0.0)),
                        slope=cbr / vb if vb > 0 else 0.0, b_mid=0.5 * (b_lo + b_hi),
                        r_near=r_near)
        else:
            blob.update(b=blob["peak_b"], r=blob["peak_r"], spread_b=0.0, slope=0.0,
                        b_mid=blob["peak_b"], r_near=blob["peak_r"])
        out.append(blob)
        sm[max(0, pr - hr):pr + hr + 1, max(0, pb - hb):pb + hb + 1] = -np.inf
    return out, bg


def detect_sonar_corners(frame: SonarFrame, *, phantom: Phantom | TargetModel | None = None,
                         tilt_deg: float | None = None, cell_m: float | None = None,
                         smooth_m: float | None = None, min_area_m2: float = 0.05,
                         threshold_sigma: float = 3.5, max_nfev: int = 30,
                         sigma_scale: float = 1.0, n_candidates: int = 2,
                         plate_pose: tuple[Any, Any] | None = None) -> SonarCorners:
    """Find the phantom's sonar corners in a polar sonar frame by fitting its footprint.

    The strongest plate-sized echoes of the frame give rough centres, bearing extents
    and the slope of range along bearing (the plate's rotation); seeds around each
    (distances, centre elevations, rotations, slides along the plate) are scored on a
    coarse sampling in one vectorised call, strongest echo first until one is clearly
    plate-like; the candidate whose best seed gains most over the background-only model
    is refined by least squares (with scans of the centre's height); its pose --
    centre ``(x, y, z)`` in the level frame and rotation about the vertical -- is then
    refined on cells of about 2 cm x half a beam width over the
    plate's footprint. The echo levels of aluminium (frame and metal plates, at the
    phantom's relative backscatter), acrylic, a constant and the fan's median echo per
    range are solved, non-negative, for each pose. For every (range cell, beam) the
    model intersects the arc of all elevations between the cell's range edges with the
    plate plane, integrates the vertical beam pattern over it exactly, reads the
    material along it, weights by ``cos^2`` incidence and blurs with the beam width and
    range resolution (module notes). The corners' bearings and ranges are read off the
    fitted plate; only corners inside the vertical aperture and the fan are returned.

    Parameters
    ----------
    frame : SonarFrame
        One ping; its true bearing and range tables are used (mirrored or uneven tables
        do not matter).
    phantom : Phantom or TargetModel, optional
        The target (default: the simulator's default phantom).
    tilt_deg : float, optional
        Sonar tilt (negative: looking down) that defines the vertical the plate stands
        on; default ``frame.metadata["tilt_deg"]``, else 0.
    cell_m : float, optional
        Range size of the fine fit's cells (default: about 2 cm, a whole number of bins).
    smooth_m, min_area_m2, threshold_sigma : float
        Options of the earlier outline detector; accepted for compatibility, unused.
    max_nfev : int
        Function evaluations (besides the Jacobian's) per least-squares fit.
    sigma_scale : float
        Factor on the reported sigmas (the covariance scales by its square).
    n_candidates : int
        Rough echo peaks (plate-sized, apart) at most tried; the one whose best seed
        gains most over the background-only model (in noise variances) is refined.
    plate_pose : (rotation (3, 3), translation (3,)), optional
        A camera-informed re-detection: the plate's pose in the sonar frame (target ->
        sonar, its plane ``z = 0`` centred at the origin, as the cameras and a camera ->
        sonar transform give it). The echo search and the seed scans are skipped (only
        the background echo per range is estimated as for a blind detection): the
        fine fit starts at this pose (centre, and rotation about the vertical from the
        plate's horizontal axis) and is refined locally, without the height and
        rotation scans, so it settles in the basin the cameras point at; the same
        validity tests as a blind detection apply, and the fitted centre must stay
        within 0.3 m of the given one (``found=False`` otherwise, e.g. where the ping
        shows no plate).

    Returns
    -------
    SonarCorners
        ``ids`` outer ``f0..f3`` and inner material corners ``n<r><c>`` (the sonar
        corners of :meth:`TargetModel.corner_nodes`), bearings, ranges, 1-sigma
        uncertainties and their joint covariance (the fit's pose covariance, estimated
        with the residuals' measured speckle correlation, propagated to the corners,
        plus floors of a quarter beam width and two range bins); ``found=False`` when
        no plate-like echo is fitted.

    References
    ----------
    .. [1] "Underwater Optical-Sonar Image Fusion Systems", Sensors 22, 2022, section 2.3.
    .. [2] J. Nocedal, S. J. Wright, *Numerical Optimization*, 2nd ed., 2006, ch. 10
       (nonlinear least squares).
    .. [3] W. K. Newey, K. D. West, Econometrica 55, 1987 (autocorrelation-consistent
       covariance).
    """
    if not isinstance(frame, SonarFrame):
        raise CalibrationError(f"frame: expected a SonarFrame, got {type(frame).__name__}")
    # the fit's matrix products are small (~100 x 200): BLAS threads only spin on them
    # (110 -> 93 ms median per ping on 2 cores, benchmarks/bench_calibration.py --sonar-only)
    with one_blas_thread():
        if plate_pose is not None:
            return _detect_at(frame, phantom, plate_pose, tilt_deg=tilt_deg, cell_m=cell_m,
                              max_nfev=max_nfev, sigma_scale=sigma_scale)
        return _detect(frame, phantom, tilt_deg=tilt_deg, cell_m=cell_m, max_nfev=max_nfev,
                       sigma_scale=sigma_scale, n_candidates=n_candidates)


def _setup(frame: SonarFrame, phantom: Phantom | TargetModel | None,
           tilt_deg: float | None) -> tuple[TargetModel, list[str], SonarCorners, float,
                                            _Ping | None]:
    """What both detections start from: the target model, its sonar corner ids, the
    "nothing found" result, the target's size (m) and the prepared ping (None when the
    ping is too small to search)."""
    model = _as_model(phantom)
    all_ids = [c for c, _i, _j in model.corner_nodes(sonar=True)]
    none = SonarCorners([], np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), all_ids, False,
                        None)
    size_m = float(model.breaks_u[-1] - model.breaks_u[0])
    ping = _prepare(frame, tilt_deg)
    small = ping.pw.shape[0] < 16 or ping.pw.shape[1] < 16
    return model, all_ids, none, size_m, (None if small else ping)


def _detect_at(frame: SonarFrame, phantom: Phantom | TargetModel | None,
               plate_pose: tuple[Any, Any], *, tilt_deg: float | None, cell_m: float | None,
               max_nfev: int, sigma_scale: float) -> SonarCorners:
    """:func:`detect_sonar_corners` seeded at a given plate pose (``plate_pose``)."""
    rot = np.asarray(plate_pose[0], np.float64)
    t = np.asarray(plate_pose[1], np.float64).reshape(-1)
    if rot.shape != (3, 3) or t.shape != (3,) or not (np.all(np.isfinite(rot))
                                                      and np.all(np.isfinite(t))):
        raise CalibrationError(f"plate_pose: expected a finite (3, 3) rotation and a (3,) "
                               f"translation, got shapes {rot.shape}, {t.shape}")
    model, all_ids, none, size_m, ping = _setup(frame, phantom, tilt_deg)
    if ping is None:
        return none
    _blobs, bg = _rough_blobs(ping, size_m, 1)
    coarse = _coarse_stage(ping, model, bg, math.atan2(float(t[0]), float(t[1])),
                           float(np.linalg.norm(t)))
    if coarse is None:
        return none
    # the detector's pose: centre in the level frame, the plate's horizontal axis (its u
    # axis) at angle psi in the level x-y plane
    u_l = ping.r_ls @ rot[:, 0]
    psi = math.atan2(float(u_l[1]), float(u_l[0]))
    if abs(psi) > _HI[3]:
        return none  # a plate the other way round: not the detector's parametrisation
    q0 = np.r_[ping.r_ls @ t, psi]
    return _fine_fit(ping, model, q0, coarse, bg, all_ids, none, size_m, cell_m=cell_m,
                     max_nfev=max_nfev, sigma_scale=sigma_scale, scan=False,
                     seed_radius_m=_SEED_RADIUS_M)


def _detect(frame: SonarFrame, phantom: Phantom | TargetModel | None, *,
            tilt_deg: float | None, cell_m: float | None, max_nfev: int,
            sigma_scale: float, n_candidates: int) -> SonarCorners:
    model, all_ids, none, size_m, ping = _setup(frame, phantom, tilt_deg)
    if ping is None:
        return none
    blobs, bg = _rough_blobs(ping, size_m, max(1, n_candidates))
    # each rough echo (strongest first) seeded and scored cheaply, until one is clearly
    # plate-like; only the most plate-like one is fitted
    seeded = []
    for blob in blobs:
        sd = _seeds(ping, model, blob, bg, size_m)
        if sd is not None:
            seeded.append(sd)
            if sd[0] >= _CLEAR_GAIN:
                break
    if not seeded:
        return none
    gain, st0, starts = max(seeded, key=lambda t: t[0])
    best = _coarse_fit(st0, starts, size_m, max_nfev)
    if best is None:
        return none
    return _fine_fit(ping, model, best[1], best[2], bg, all_ids, none, size_m, cell_m=cell_m,
                     max_nfev=max_nfev, sigma_scale=sigma_scale)


#: Factor on the fitted pose's standard deviations (the speckle-correlated sandwich
#: estimate). Measured on the 28 article poses (seed 0): the pose errors are ~2x that
#: estimate -- the footprint model's mismatch, its small local minima and the
#: multi-modal cost, which no residual correlation of one ping shows (a longer
#: correlation window changed nothing). With it, the pose-level errors lie within 2
#: sigma in 96 % (seed 0) and 100 % (seed 1, independent) of the poses.
_POSE_INFLATION = 2.0
#: Seed gain (over the background-only model, in noise variances) beyond which the
#: weaker rough echoes are not tried: measured on 84 simulated pings the phantom's best
#: seed gains 46..1360 and the other echoes' 1..76 (one 355, beside 1198).
_CLEAR_GAIN = 150.0

#: A second height is refined in the fine fit when its scanned cost is within this many
#: noise variances of the best (the elevation of far plates is ambiguous).
_HEIGHT_MARGIN = 60.0

#: A seeded re-detection (``plate_pose``) is reported only when the fitted plate centre
#: ends within this distance of the given one: it is meant to refine the basin the
#: cameras point at, not to find another echo. Measured on the wide harbour's pings
#: seeded at the first solve's plate poses: the fits move 0.02-0.21 m (the weak echoes
#: most, ping 24: 0.21 m); seeded in open water 0.5-1.5 m beside the plate (a 12-ray
#: test ping) they wander 0.51-0.59 m, with gains of 50-60 noise variances (above the
#: blind detector's 40: the gain alone does not tell them apart).
_SEED_RADIUS_M = 0.3

_LO = np.r_[np.full(3, -np.inf), -math.pi / 2]
_HI = np.r_[np.full(3, np.inf), math.pi / 2]


def _stage(ping: _Ping, model: TargetModel, bg: F64, win: tuple[int, int, int, int],
           step_r: int, step_b: int, soft_m: float, n_sub: int) -> _Stage:
    return _Stage(ping.pw, ping.bs, ping.edges, bg, win, step_r, step_b,
                  _texture(model, soft_m), ping.half_ap, ping.r_ls, ping.bw / 2.355, 1.0,
                  n_sub)


def _stat(st: _Stage, q: F64, cost: float) -> float:
    """Gain of the fit over the background-only model, in noise variances."""
    lv, _e = st.levels(q)
    e_bg = lv[2] + lv[3] * st.bg
    cost_bg = 0.5 * float(np.sum((np.sqrt(np.maximum(e_bg, 1e-12)) - st.data.reshape(-1)) ** 2))
    s2 = 2 * cost / max(1, st.data.size - 8)
    return (cost_bg - cost) / max(s2, 1e-12)


def _coarse_stage(ping: _Ping, model: TargetModel, bg: F64, th0: float, r0: float
                  ) -> _Stage | None:
    """The coarse stage (cells of ~5 cm x one beam width) over the window a plate centred
    at bearing ``th0``, range ``r0`` can echo in (its half diagonal in range, 1.2 times
    that across), or None when the window holds fewer than 8 x 8 cells."""
    extent = 0.5 * math.hypot(model.breaks_u[-1] - model.breaks_u[0],
                              model.breaks_v_top_down[0] - model.breaks_v_top_down[-1])
    half_b = 1.2 * extent / max(r0, 0.5)
    j0, j1 = _window(ping.bs, th0 - half_b, th0 + half_b)
    i0, i1 = _window(ping.rs, r0 - extent, r0 + extent)
    step_r = max(1, int(round(0.05 / ping.dr)))
    step_b = max(1, int(round(ping.bw / ping.db)))
    if (j1 - j0) < 8 * step_b or (i1 - i0) < 8 * step_r:
        return None
    return _stage(ping, model, bg, (i0, i1, j0, j1), step_r, step_b, 0.03, 1)


def _seeds(ping: _Ping, model: TargetModel, blob: dict[str, float], bg: F64, size_m: float,
           n_starts: int = 2) -> tuple[float, _Stage, list[F64]] | None:
    """Seeds around a rough echo scored on cells of ~5 cm x 1 beam width: ``(gain of the
    best over the background-only model, stage, the best few distinct starts)``."""
    r0 = blob["r"]
    st = _coarse_stage(ping, model, bg, blob["b"], r0)
    if st is None:
        return None
    # rotation relative to the line of sight from the slope of range along bearing
    psi = math.atan(blob["slope"] / max(r0, 0.5)) if math.isfinite(blob["slope"]) else 0.0
    psi = float(np.clip(psi, -math.radians(60), math.radians(60)))
    half_ap = ping.half_ap
    # centre: the middle of the echo's bearing extent, at (or a little beyond) the
    # range of its leading edge, at a few elevations (which only the footprint tells)
    seeds = []
    th_m = blob["b_mid"]
    for dist in (blob["r_near"], blob["r_near"] + 0.1 * size_m, r0):
        for el in np.linspace(-0.6, 0.6, 5) * half_ap:
            c_s = dist * np.array([math.cos(el) * math.sin(th_m),
                                   math.cos(el) * math.cos(th_m), math.sin(el)])
            c_l = ping.r_ls @ c_s
            for dpsi in np.radians([-20.0, -10.0, 0.0, 10.0, 20.0]):
                seeds.append(np.r_[c_l, float(np.clip(-th_m + psi + dpsi, -1.5, 1.5))])
    sq = np.asarray(seeds)
    costs = np.sum(st.resid_batch(sq) ** 2, axis=1)
    # the brightest part of the echo may be one end of the plate: slide the best few
    # seeds along their plates, keep the best distinct ones
    top = sq[np.argsort(costs)[:4]]
    sa = np.linspace(-0.4, 0.4, 13) * size_m
    along = np.stack([np.cos(top[:, 3]), np.sin(top[:, 3]), np.zeros(len(top))], axis=1)
    slid = np.concatenate([np.c_[t[None, :3] + sa[:, None] * al[None, :],
                                 np.full(sa.size, t[3])] for t, al in zip(top, along, strict=True)])
    costs = np.sum(st.resid_batch(slid) ** 2, axis=1)
    order = np.argsort(costs)
    starts = [slid[order[0]]]
    for i in order[1:]:
        if all(np.linalg.norm(slid[i, :3] - q[:3]) > 0.05 * size_m
               or abs(slid[i, 3] - q[3]) > 0.1 for q in starts):
            starts.append(slid[i])
            if len(starts) >= n_starts:
                break
    return _stat(st, starts[0], 0.5 * float(costs[order[0]])), st, starts


def _coarse_fit(st: _Stage, starts: list[F64], size_m: float, max_nfev: int
                ) -> tuple[float, F64, _Stage] | None:
    """Refine the starts on the coarse stage: ``(statistic, pose, stage)`` of the best."""
    from scipy.optimize import least_squares

    best = None
    for q0 in starts:
        try:
            res = least_squares(st.resid, q0, st.jac, method="trf", x_scale="jac",
                                max_nfev=max(5, max_nfev // 3), bounds=(_LO, _HI),
                                ftol=1e-5, xtol=1e-4)
        except (ValueError, np.linalg.LinAlgError):
            continue
        if best is None or res.cost < best.cost:
            best = res
    if best is None or not np.all(np.isfinite(best.x)):
        return None
    # the material pattern repeats along the plate: minima a fraction of a plate apart.
    # Scan the centre along the plate's horizontal axis, refine from the best
    q = np.asarray(best.x, np.float64)
    along = np.array([math.cos(q[3]), math.sin(q[3]), 0.0])
    # (and the centre's height, which only the footprint's shape tells)
    ga, gz = np.meshgrid(np.linspace(-0.2, 0.2, 5) * size_m, np.linspace(-0.4, 0.4, 9)
                         * size_m)
    sa, sz = ga.reshape(-1), gz.reshape(-1)
    qs = np.c_[q[None, :3] + sa[:, None] * along[None, :] + sz[:, None] * np.array([0, 0, 1.0]),
               np.full(sa.size, q[3])]
    i_best = int(np.argmin(np.sum(st.resid_batch(qs) ** 2, axis=1)))
    if sa[i_best] != 0.0 or sz[i_best] != 0.0:
        q1 = qs[i_best]
        try:
            res = least_squares(st.resid, q1, st.jac, method="trf", x_scale="jac",
                                max_nfev=max(5, max_nfev // 3), bounds=(_LO, _HI),
                                ftol=1e-5, xtol=1e-4)
            if res.cost < best.cost and np.all(np.isfinite(res.x)):
                best = res
        except (ValueError, np.linalg.LinAlgError):
            pass
    return _stat(st, best.x, float(best.cost)), np.asarray(best.x, np.float64), st


def _hac(jac: F64, e: F64, shape: tuple[int, int], lags: tuple[int, int]) -> F64:
    """``sum_ij J_i^T e_i e_j J_j w(i - j)`` with a Bartlett window over sample lags
    (range, bearing): the residuals' autocorrelation-consistent middle of the sandwich."""
    ly, lx = lags
    wy = 1.0 - np.abs(np.arange(-ly, ly + 1)) / (ly + 1.0)
    wx = 1.0 - np.abs(np.arange(-lx, lx + 1)) / (lx + 1.0)
    ker = np.outer(wy, wx)
    k = jac.shape[1]
    g = (jac * e[:, None]).T.reshape(k, *shape)
    fg = np.stack([cv2.filter2D(gi, -1, ker, borderType=cv2.BORDER_CONSTANT) for gi in g])
    return np.asarray(g.reshape(k, -1) @ fg.reshape(k, -1).T, np.float64)


def _fine_window(ping: _Ping, coarse: _Stage, box: tuple[int, int, int, int] | None,
                 cell_m: float | None = None
                 ) -> tuple[tuple[int, int, int, int], int, int] | None:
    """The fine stage's window (bins, beams) and cell steps around the footprint ``box``
    of a pose on the ``coarse`` stage (its sample indices): the box with margins of
    12 cm and 2.5 beam widths, cells of ``cell_m`` (2 cm) x half a beam width; None when
    there is no footprint or the window holds fewer than 8 x 8 cells."""
    if box is None:
        return None
    sr_c, sb_c = coarse.step
    ci0, _ci1, cj0, _cj1 = coarse.win
    margin_r = max(1, int(round(0.12 / ping.dr)))
    margin_b = max(1, int(round(2.5 * ping.bw / ping.db)))
    i0 = max(0, ci0 + box[0] * sr_c - margin_r)
    i1 = min(ping.pw.shape[0], ci0 + box[1] * sr_c + margin_r)
    j0 = max(0, cj0 + box[2] * sb_c - margin_b)
    j1 = min(ping.pw.shape[1], cj0 + box[3] * sb_c + margin_b)
    step_r = max(1, int(round((cell_m or 0.02) / ping.dr)))
    step_b = max(1, int(round(0.5 * ping.bw / ping.db)))
    if (i1 - i0) < 8 * step_r or (j1 - j0) < 8 * step_b:
        return None
    return (i0, i1, j0, j1), step_r, step_b


def _fine_fit(ping: _Ping, model: TargetModel, q0: F64, coarse: _Stage, bg: F64,
              all_ids: list[str], none: SonarCorners, size_m: float, *, cell_m: float | None,
              max_nfev: int, sigma_scale: float, min_gain: float = 40.0,
              scan: bool = True, seed_radius_m: float | None = None) -> SonarCorners:
    from scipy.optimize import least_squares

    fine = _fine_window(ping, coarse, coarse.footprint_box(q0), cell_m)
    if fine is None:
        return none
    (i0, i1, j0, j1), step_r, step_b = fine
    st = _stage(ping, model, bg, (i0, i1, j0, j1), step_r, step_b, 0.01, 2)
    try:
        res = least_squares(st.resid, q0, st.jac, method="trf", x_scale="jac",
                            max_nfev=max_nfev, bounds=(_LO, _HI), ftol=1e-6, xtol=1e-5)
    except (ValueError, np.linalg.LinAlgError):
        return none
    # the height of the centre and the rotation are the least determined (at long
    # range above all): try a few others
    # (not for a seeded re-detection, ``scan=False``: its start is the basin to refine)
    tries: list[int] = []
    if scan:
        dz, dyaw = np.meshgrid(np.linspace(-0.45, 0.45, 7) * size_m,
                               np.radians([-10.0, 0.0, 10.0]))
        keep = (dz != 0) | (dyaw != 0)
        qs = np.repeat(res.x[None, :], int(keep.sum()), axis=0)
        qs[:, 2] += dz[keep]
        qs[:, 3] = np.clip(qs[:, 3] + dyaw[keep], -1.5, 1.5)
        cs = 0.5 * np.sum(st.resid_batch(qs) ** 2, axis=1)
        # refine from the best scanned pose and from the best one at another height
        order = np.argsort(cs)
        if float(cs[order[0]]) < res.cost:
            tries.append(int(order[0]))
        other = [i for i in order[1:] if abs(qs[i, 2] - qs[order[0], 2]) > 0.2 * size_m]
        s2 = 2.0 * float(res.cost) / max(1, st.data.size - 8)
        # ... when that height is nearly as good (an elevation ambiguity, at long range)
        if other and cs[other[0]] - min(float(cs[order[0]]), res.cost) < _HEIGHT_MARGIN * s2:
            tries.append(int(other[0]))
    for i in tries:
        try:
            r2 = least_squares(st.resid, qs[i], st.jac, method="trf",
                               x_scale="jac", max_nfev=max_nfev, bounds=(_LO, _HI),
                               ftol=1e-6, xtol=1e-5)
            if r2.cost < res.cost and np.all(np.isfinite(r2.x)):
                res = r2
        except (ValueError, np.linalg.LinAlgError):
            pass
    lv, _e = st.levels(res.x)
    if not (np.all(np.isfinite(res.x)) and lv[0] > 0):
        return none
    if seed_radius_m is not None and float(np.linalg.norm(res.x[:3] - q0[:3])) > seed_radius_m:
        return none  # a seeded fit that left the seed's basin
    uv = model.corner_uv(all_ids)
    th_c, r_c, el_c = st.corners(res.x, all_ids, uv)
    data = st.data
    tot = float(np.sum((data - data.mean()) ** 2))
    # a plate-like echo: the fit explains the data clearly better than the background
    # alone (gain in noise variances) and a part of its variance
    if (tot <= 0 or 1.0 - 2 * res.cost / tot < 0.05
            or _stat(st, res.x, float(res.cost)) < min_gain):
        return none
    # pose covariance: sandwich with the residuals' measured (speckle) correlation
    jac = np.asarray(res.jac, np.float64)
    e = np.asarray(res.fun, np.float64)
    try:
        hi = np.linalg.pinv(jac.T @ jac)
    except np.linalg.LinAlgError:
        return none
    cov = hi @ _hac(jac, e, (st.nr, st.nb), (2, 3)) @ hi * _POSE_INFLATION ** 2
    # corners as functions of the pose: bearing and range Jacobians
    m = len(all_ids)
    jc = np.zeros((2 * m, 4))
    for k in range(4):
        hk = 1e-4 if k < 3 else 1e-5
        qp, qm = res.x.copy(), res.x.copy()
        qp[k] += hk
        qm[k] -= hk
        jc[:, k] = (np.concatenate(st.corners(qp, all_ids, uv)[:2])
                    - np.concatenate(st.corners(qm, all_ids, uv)[:2])) / (2 * hk)
    # inside the vertical aperture (by the fitted elevation: corners near its edge are
    # what holds the elevation, so they are kept) and the fan
    vis = ((np.abs(el_c) <= ping.half_ap)
           & (th_c >= ping.bs[0]) & (th_c <= ping.bs[-1])
           & (r_c >= ping.rs[0]) & (r_c <= ping.rs[-1]))
    if not vis.any():
        return none
    ids = [c for c, ok in zip(all_ids, vis, strict=True) if ok]
    n = len(ids)
    jbr = np.concatenate([jc[:m][vis], jc[m:][vis]])
    cc = jbr @ cov @ jbr.T
    floor = np.r_[np.full(n, (0.25 * ping.bw) ** 2), np.full(n, (2.0 * ping.dr) ** 2)]
    cc[np.diag_indices(2 * n)] += floor
    cc = 0.5 * (cc + cc.T) * sigma_scale ** 2
    sd = np.sqrt(np.clip(np.diag(cc), 0.0, None))
    return SonarCorners(ids, th_c[vis], r_c[vis], sd[:n], sd[n:],
                        [c for c, ok in zip(all_ids, vis, strict=True) if not ok], True, cc)
