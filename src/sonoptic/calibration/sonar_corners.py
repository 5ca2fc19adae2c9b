"""Automatic sonar corners of the phantom in a polar sonar frame, by a footprint fit.

Raw sonar frames are too speckled (contrast-to-noise about 0.3) for local edge picking, so
the phantom's whole echo is fitted: a vertical plate of the known layout (the
:class:`~sonoptic.calibration.phantom.TargetModel`), placed by its centre and its rotation
about the vertical, predicts for every (range bin, beam) -- through the frame's *true*
bearing and range tables, so mirrored, uneven or offset tables do not matter -- where the
arc of all elevations at that bearing and range meets the plate and which material is
there (aluminium echoes strongly, acrylic weakly). The pose is fitted by least squares to
the despeckled frame; the corners' bearings and ranges are then read off the fitted plate
(outer corners ``f0..f3`` and the inner material corners ``n<r><c>``), each with a
one-sigma uncertainty propagated from the fit. See :func:`detect_sonar_corners`.

References
----------
.. [1] "Underwater Optical-Sonar Image Fusion Systems", Sensors 22, 2022, section 2.3.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from sonoptic.calibration.model import CalibrationError
from sonoptic.calibration.phantom import TargetModel
from sonoptic.sim.scene import Phantom
from sonoptic.sonar.frame import SonarFrame

__all__ = ["SonarCorners", "detect_sonar_corners"]

F64 = NDArray[np.float64]


@dataclass
class SonarCorners:
    """Corners found in one sonar frame: ids, bearings, ranges and their sigmas."""

    ids: list[str]
    bearing_rad: F64
    range_m: F64
    sigma_bearing_rad: F64
    sigma_range_m: F64
    missing: list[str] = field(default_factory=list)
    found: bool = True


def _rot_x(a: float) -> F64:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _soft_intervals(x: F64, breaks: F64, width: float) -> F64:
    """Soft membership (n_intervals, ...) of ``x`` in the intervals between sorted
    ``breaks`` (logistic edges of scale ``width``)."""
    e = 0.5 * (1.0 + np.tanh((x[None, ...] - breaks.reshape(-1, *([1] * x.ndim)))
                              / (2.0 * width)))
    return e[:-1] - e[1:]


@dataclass
class _Footprint:
    """Predicted strong/weak echo maps of the plate on a (bin, beam) sample grid."""

    model: TargetModel
    theta: F64  # (n_b,) bearings of the sampled beams
    rng: F64  # (n_r,) ranges of the sampled bins
    half_ap: float
    r_ls: F64  # level-from-sonar rotation
    blur: tuple[float, float]  # Gaussian sigmas (range, beam) in samples
    soft_m: float

    def __post_init__(self) -> None:
        m = self.model
        self.bu = np.asarray(m.breaks_u, dtype=np.float64)
        self.bv = np.asarray(m.breaks_v_top_down[::-1], dtype=np.float64)  # bottom to top
        cls = m._classes(sonar=True)
        codes = m.cells[1:-1, 1:-1][::-1]  # rows bottom to top, frame + plates
        self.strong = (np.vectorize(lambda ch: cls[ch] == "M")(codes)).astype(np.float64)
        self.weak = (np.vectorize(lambda ch: cls[ch] == "A")(codes)).astype(np.float64)
        th, rr = np.meshgrid(self.theta, self.rng)
        self.th, self.rr = th, rr

    def axes(self, p: F64) -> tuple[F64, F64, F64, F64]:
        """Plate centre and axes u, v, n in the sonar frame for parameters
        ``(x, y, z, yaw)`` (centre in the level frame, yaw about the vertical)."""
        c_l = p[:3]
        ps = float(p[3])
        a_l = np.array([math.cos(ps), math.sin(ps), 0.0])
        b_l = np.array([0.0, 0.0, 1.0])
        n_l = np.cross(a_l, b_l)
        rt = self.r_ls.T
        return rt @ c_l, rt @ a_l, rt @ b_l, rt @ n_l

    def maps(self, p: F64) -> tuple[F64, F64]:
        c, a, b, n = self.axes(p)
        aa = n[0] * np.sin(self.th) + n[1] * np.cos(self.th)
        rho = np.hypot(aa, n[2]) + 1e-12
        alpha = np.arctan2(n[2], aa)
        k = float(n @ c) / self.rr
        ck = k / rho
        ok = np.abs(ck) < 1.0
        acs = np.arccos(np.clip(ck, -1.0, 1.0))
        s_map = np.zeros_like(self.rr)
        w_map = np.zeros_like(self.rr)
        for sgn in (1.0, -1.0):
            phi = alpha + sgn * acs
            phi = np.angle(np.exp(1j * phi))
            inside = ok & (np.abs(phi) <= self.half_ap)
            cp = np.cos(phi)
            d = np.stack([cp * np.sin(self.th), cp * np.cos(self.th), np.sin(phi)], axis=-1)
            pts = d * self.rr[..., None] - c
            u = pts @ a
            v = pts @ b
            cu = _soft_intervals(u, self.bu, self.soft_m)
            cv = _soft_intervals(v, self.bv, self.soft_m)
            # energy per range bin: vertical pattern times |dphi/dr| (footprint density)
            dpdr = np.abs(float(n @ c) / (self.rr ** 2 * rho * np.maximum(
                np.abs(np.sin(phi - alpha)), 0.05)))
            vw = np.exp2(-((phi / self.half_ap) ** 2))
            inc = np.abs(d @ n) ** 2
            g = np.where(inside, vw * dpdr * inc, 0.0)
            s_map += g * np.einsum("i...,ij,j...->...", cv, self.strong, cu)
            w_map += g * np.einsum("i...,ij,j...->...", cv, self.weak, cu)
        sr, sb = self.blur
        s_out = np.asarray(cv2.GaussianBlur(s_map, (0, 0), sigmaX=sb, sigmaY=sr), np.float64)
        w_out = np.asarray(cv2.GaussianBlur(w_map, (0, 0), sigmaX=sb, sigmaY=sr), np.float64)
        return s_out, w_out

    def corners(self, p: F64, ids: list[str]) -> tuple[F64, F64, F64]:
        c, a, b, _n = self.axes(p)
        uv = self.model.corner_uv(ids)
        pts = np.array([c + uv[i][0] * a + uv[i][1] * b for i in ids])
        r = np.linalg.norm(pts, axis=1)
        return (np.arctan2(pts[:, 0], pts[:, 1]), r,
                np.arcsin(np.clip(pts[:, 2] / r, -1.0, 1.0)))


def _rough_centres(frame: SonarFrame, size_m: float, *, n_peaks: int = 2
                   ) -> list[tuple[float, float]]:
    """Bearings and ranges of the strongest plate-sized echoes (at least a target size
    apart): the row-normalised frame
    (robust z-score per range row, so the floor and the rising noise do not count)
    smoothed with a kernel of about half the target's size."""
    inten = np.nan_to_num(np.asarray(frame.intensity, dtype=np.float32))
    b = np.asarray(frame.bearings_rad, dtype=np.float64)
    r = np.asarray(frame.ranges_m, dtype=np.float64)
    n_r, n_b = inten.shape
    if n_r < 16 or n_b < 16:
        return []
    edge = max(2, n_b // 30)
    core = inten[:, edge:n_b - edge]
    med = np.median(core, axis=1, keepdims=True)
    mad = np.median(np.abs(core - med), axis=1, keepdims=True) * 1.4826 + 1e-6
    z = np.clip((inten - med) / mad, -2.0, 6.0).astype(np.float32)
    dr = float(np.median(np.abs(np.diff(r))))
    db = float(np.median(np.abs(np.diff(b))))
    r_mid = float(np.median(r))
    sm = cv2.GaussianBlur(z, (0, 0), sigmaX=max(1.0, 0.25 * size_m / r_mid / db),
                          sigmaY=max(1.0, 0.25 * size_m / dr))
    bad = (r < max(float(r.min()) + size_m / 2, 1.0))
    sm[bad, :] = -np.inf
    sm[:, :edge + 2] = -np.inf
    sm[:, n_b - edge - 2:] = -np.inf
    out: list[tuple[float, float]] = []
    for _ in range(n_peaks):
        pk = np.unravel_index(int(np.argmax(sm)), sm.shape)
        if not np.isfinite(sm[pk]) or sm[pk] <= 0.0:
            break
        out.append((float(b[pk[1]]), float(r[pk[0]])))
        hr = int(size_m / dr)
        hb = int(size_m / max(float(r[pk[0]]), 0.5) / db)
        sm[max(0, pk[0] - hr):pk[0] + hr + 1, max(0, pk[1] - hb):pk[1] + hb + 1] = -np.inf
    return out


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
    """Index range ``[i0, i1)`` of a monotonic table covering values in ``[lo, hi]``."""
    inside = np.nonzero((table >= lo) & (table <= hi))[0]
    if inside.size == 0:
        return 0, 0
    return int(inside.min()), int(inside.max()) + 1


def detect_sonar_corners(frame: SonarFrame, *, phantom: Phantom | TargetModel | None = None,
                         tilt_deg: float | None = None, cell_m: float | None = None,
                         smooth_m: float | None = None, min_area_m2: float = 0.05,
                         threshold_sigma: float = 3.5, max_nfev: int = 60,
                         sigma_scale: float = 1.0, n_candidates: int = 2) -> SonarCorners:
    """Find the phantom's sonar corners in a polar sonar frame by fitting its footprint.

    The rough echo blob of the phantom (outline, see the module notes) gives a first
    centre; then the plate's pose in the sonar frame -- centre ``(x, y, z)`` in the
    level frame and rotation about the vertical -- and the echo levels of aluminium
    (frame and metal plates), acrylic and the background (``b0 + b1 r**2``, the receiver
    noise rising with the time-varied gain) are fitted by least squares to the
    despeckled frame: for every sampled (range bin, beam) the model intersects the arc
    of all elevations at that bearing and range with the plate plane, reads the
    material there (the phantom description), weights it by the vertical beam pattern,
    the footprint density ``|dphi/dr|`` and ``cos^2`` incidence, and blurs with the beam
    width and range resolution. The corners' bearings and ranges are read off the fitted
    plate; only corners inside the vertical aperture and the fan are returned.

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
        Range sampling step of the fit (default: about 2 cm, a whole number of bins).
    smooth_m, min_area_m2, threshold_sigma : float
        Options of the earlier outline detector; accepted for compatibility, unused.
    max_nfev : int
        Function evaluations per least-squares fit.
    sigma_scale : float
        Factor on the reported sigmas.
    n_candidates : int
        Rough echo peaks (plate-sized, apart) fitted; the fit gaining most over the
        background-only model (in noise variances) wins.

    Returns
    -------
    SonarCorners
        ``ids`` outer ``f0..f3`` and inner material corners ``n<r><c>`` (the sonar
        corners of :meth:`TargetModel.corner_nodes`), bearings, ranges and 1-sigma
        uncertainties (the fit's covariance, inflated for the speckle correlation,
        with floors of a quarter beam width and one range bin); ``found=False`` when no
        plate-like echo is fitted.

    References
    ----------
    .. [1] "Underwater Optical-Sonar Image Fusion Systems", Sensors 22, 2022, section 2.3.
    .. [2] J. Nocedal, S. J. Wright, *Numerical Optimization*, 2nd ed., 2006, ch. 10
       (nonlinear least squares).
    """
    if not isinstance(frame, SonarFrame):
        raise CalibrationError(f"frame: expected a SonarFrame, got {type(frame).__name__}")
    model = _as_model(phantom)
    all_ids = [c for c, _i, _j in model.corner_nodes(sonar=True)]
    none = SonarCorners([], np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), all_ids, False)
    size_m = float(model.breaks_u[-1] - model.breaks_u[0])
    best: tuple[float, SonarCorners] | None = None
    for th0, r0 in _rough_centres(frame, size_m, n_peaks=n_candidates):
        got = _fit_at(frame, model, th0, r0, size_m, all_ids, none, tilt_deg=tilt_deg,
                      cell_m=cell_m, max_nfev=max_nfev, sigma_scale=sigma_scale)
        if got[1].found and (best is None or got[0] > best[0]):
            best = got
    return none if best is None else best[1]


def _fit_at(frame: SonarFrame, model: TargetModel, th0: float, r0: float, size_m: float,
            all_ids: list[str], none: SonarCorners, *, tilt_deg: float | None,
            cell_m: float | None, max_nfev: int, sigma_scale: float
            ) -> tuple[float, SonarCorners]:
    """Fit the footprint around a rough centre: ``(detection statistic, corners)``; the
    statistic is the fit's gain over the background-only model in noise variances."""
    from scipy.optimize import least_squares, nnls

    if tilt_deg is None:
        tilt_deg = float(frame.metadata.get("tilt_deg", 0.0) or 0.0) if frame.metadata else 0.0
    b = np.asarray(frame.bearings_rad, dtype=np.float64)
    r = np.asarray(frame.ranges_m, dtype=np.float64)
    half_ap = (float(frame.vertical_aperture_rad) / 2 if frame.vertical_aperture_rad
               else math.radians(10.0))
    db = float(np.median(np.abs(np.diff(b))))
    dr = float(np.median(np.abs(np.diff(r))))
    bw = (float(np.median(frame.beam_widths_rad)) if frame.beam_widths_rad is not None
          else 2 * db)
    extent = 0.6 * math.hypot(model.breaks_u[-1] - model.breaks_u[0],
                               model.breaks_v_top_down[0] - model.breaks_v_top_down[-1])
    order_b = np.argsort(b)
    bs = b[order_b]
    rs_sorted = np.sort(r)
    half_b = 1.2 * extent / max(r0, 0.5)
    j0, j1 = _window(bs, th0 - half_b, th0 + half_b)
    i0, i1 = _window(rs_sorted, r0 - extent, r0 + extent)
    if j1 - j0 < 8 or i1 - i0 < 8:
        return -math.inf, none
    inten = np.nan_to_num(np.asarray(frame.intensity, dtype=np.float32))
    full = inten[np.argsort(r)][:, order_b] ** 2
    win = full[i0:i1, j0:j1]
    # background per range (floor, walls, volume, receiver noise after the TVG): the
    # median power of each range row over the whole fan, where the phantom is a minority
    edge = max(2, full.shape[1] // 30)
    row_med = np.median(full[:, edge:full.shape[1] - edge], axis=1)
    row_bg: F64 = np.asarray(cv2.GaussianBlur(row_med.reshape(-1, 1).astype(np.float32), (1, 0),
                                         sigmaX=0, sigmaY=max(1.0, 0.05 / dr)),
                        np.float64).reshape(-1)[i0:i1]
    tilt_r = _rot_x(math.radians(tilt_deg))

    def prepare(cell: float, beam_frac: float) -> tuple[F64, _Footprint, F64]:
        step_r = max(1, int(round(cell / dr)))
        step_b = max(1, int(round(beam_frac * bw / db)))
        # despeckle: mean power over the sampling cell, then a light Gaussian
        pw = cv2.blur(win, (step_b, step_r))
        pw = cv2.GaussianBlur(pw, (0, 0), sigmaX=max(0.5, 0.5 * step_b),
                              sigmaY=max(0.5, 0.5 * step_r))
        data = np.sqrt(np.maximum(pw[::step_r, ::step_b], 0.0)).astype(np.float64)
        theta = bs[j0:j1][::step_b]
        rng_s = rs_sorted[i0:i1][::step_r]
        beam_sig = (bw / 2.355) / (step_b * db)
        fp = _Footprint(model, theta, rng_s, half_ap, tilt_r,
                        (max(0.3, 1.0 / step_r), max(0.3, beam_sig)),
                        soft_m=0.5 * step_r * dr)
        return data, fp, np.asarray(row_bg[::step_r] / max(float(np.mean(row_bg)), 1e-9),
                                    np.float64)

    def make_resid(data: F64, fp: _Footprint, rr2: F64) -> Any:
        """Residuals over the pose only: the echo levels (aluminium, acrylic, background
        ``b0 + b1 r**2``) are solved, non-negative, for each pose (variable projection;
        power-domain least squares weighted as the amplitude residuals)."""
        target = (data ** 2).reshape(-1)
        wgt = 1.0 / np.maximum(data.reshape(-1), 0.05 * float(np.median(data)) + 1e-9)
        ones = np.ones_like(target)
        r2 = np.broadcast_to(rr2[:, None], data.shape).reshape(-1)

        def levels(q: F64) -> tuple[F64, F64]:
            s_map, w_map = fp.maps(q)
            a = np.c_[s_map.reshape(-1), w_map.reshape(-1), ones, r2]
            coef, _ = nnls(a * wgt[:, None], target * wgt, maxiter=50)
            return coef, a @ coef

        def resid(q: F64) -> F64:
            _c, e = levels(q)
            return np.sqrt(np.maximum(e, 1e-12)) - data.reshape(-1)

        resid.levels = levels  # type: ignore[attr-defined]
        return resid

    # coarse stage: a grid of rotations about the vertical and elevations of the centre
    # (elevation is lost: the footprint alone decides it), the best few refined
    data_c, fp_c, rr2_c = prepare(2.5 * (cell_m or 0.02), 1.0)
    resid_c = make_resid(data_c, fp_c, rr2_c)
    seeds = []
    for el in np.linspace(-0.6, 0.6, 5) * half_ap:
        c_s = r0 * np.array([math.cos(el) * math.sin(th0), math.cos(el) * math.cos(th0),
                             math.sin(el)])
        for yaw in np.radians([-50.0, -30.0, -15.0, 0.0, 15.0, 30.0, 50.0]):
            # the brightest part may be an edge: shift the centre along the plate too
            for shift in (-0.25 * size_m, 0.0, 0.25 * size_m):
                c_l = tilt_r @ c_s + shift * np.array([math.cos(yaw), math.sin(yaw), 0.0])
                q0 = np.r_[c_l, yaw]
                seeds.append((float(np.sum(resid_c(q0) ** 2)), q0))
    seeds.sort(key=lambda t: t[0])
    lo_b = np.r_[np.full(3, -np.inf), -math.pi / 2]
    hi_b = np.r_[np.full(3, np.inf), math.pi / 2]
    best = None
    for _c0, q0 in seeds[:4]:
        try:
            res = least_squares(resid_c, q0, method="trf", x_scale="jac",
                                max_nfev=max_nfev // 3, bounds=(lo_b, hi_b))
        except (ValueError, np.linalg.LinAlgError):
            continue
        if best is None or res.cost < best.cost:
            best = res
    if best is None:
        return -math.inf, none
    data, fp, rr2 = prepare(cell_m or 0.02, 0.5)
    resid = make_resid(data, fp, rr2)
    step_r = max(1, int(round((cell_m or 0.02) / dr)))
    step_b = max(1, int(round(0.5 * bw / db)))
    res = least_squares(resid, best.x, method="trf", x_scale="jac", max_nfev=max_nfev,
                        bounds=(lo_b, hi_b))
    q = np.r_[res.x, resid.levels(res.x)[0]]
    if not (np.all(np.isfinite(q)) and q[4] > 0):
        return -math.inf, none
    th_c, r_c, el_c = fp.corners(q[:4], all_ids)
    vis = ((np.abs(el_c) <= half_ap) & (th_c >= bs[0]) & (th_c <= bs[-1])
           & (r_c >= rs_sorted[0]) & (r_c <= rs_sorted[-1]))
    # goodness: the strong-echo model must explain the data better than a constant
    tot = float(np.sum((data - data.mean()) ** 2))
    lv, _e = resid.levels(res.x)
    e_bg = lv[2] + lv[3] * np.broadcast_to(rr2[:, None], data.shape)
    cost_bg = 0.5 * float(np.sum((np.sqrt(np.maximum(e_bg, 1e-12)) - data) ** 2))
    if tot <= 0 or 1.0 - 2 * res.cost / tot < 0.2 or not vis.any():
        return -math.inf, none
    # covariance of the pose, inflated by the speckle grains per sample
    jac = np.asarray(res.jac)
    dof = max(1, data.size - q.size)
    s2 = 2 * float(res.cost) / dof
    stat = (cost_bg - float(res.cost)) / max(s2, 1e-12)
    grain = max(1.0, (bw / (step_b * db)) * (2.0 / step_r))
    try:
        cov = np.linalg.pinv(jac.T @ jac)[:4, :4] * s2 * grain
    except np.linalg.LinAlgError:
        return -math.inf, none
    ids = [c for c, ok in zip(all_ids, vis, strict=True) if ok]
    jc = np.zeros((2 * len(ids), 4))
    for k in range(4):
        h = 1e-4 if k < 3 else 1e-5
        qp, qm = q[:4].copy(), q[:4].copy()
        qp[k] += h
        qm[k] -= h
        tp, rp, _ = fp.corners(qp, ids)
        tm, rm, _ = fp.corners(qm, ids)
        jc[:len(ids), k] = (tp - tm) / (2 * h)
        jc[len(ids):, k] = (rp - rm) / (2 * h)
    cc = jc @ cov @ jc.T
    sd = np.sqrt(np.clip(np.diag(cc), 0.0, None))
    n = len(ids)
    sig_b = sigma_scale * np.hypot(sd[:n], 0.25 * bw)
    # measured on the 28 article poses: range errors ~2x the fit's propagated sigma
    # (the footprint model's residual structure), hence the factor and floor
    sig_r = sigma_scale * np.hypot(2.0 * sd[n:], 2.0 * dr)
    return stat, SonarCorners(ids, th_c[vis], r_c[vis], sig_b, sig_r,
                        [c for c, ok in zip(all_ids, vis, strict=True) if not ok], True)
