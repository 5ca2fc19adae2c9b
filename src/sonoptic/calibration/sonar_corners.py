"""Automatic sonar corners of the phantom in a polar sonar frame.

The phantom's echo is resampled from the polar frame onto a metric Cartesian grid of
the fan plane (``x = r sin(bearing)``, ``y = r cos(bearing)``) through the frame's
*true* bearing and range tables (so mirrored, uneven or offset tables do not matter),
smoothed against speckle, thresholded at half the phantom's robust peak echo and
filled. The outline of the largest blob is a quadrilateral whose sides are the images
of the frame's outer edges (aluminium echoes strongly); a line is fitted to the
outline points of each side and the four intersections are the outer corners
``f0..f3``. Elevation is lost, so which end is the top is decided by range: with the
phantom below the sonar's horizontal (the article's setup), its top edge is nearer.

Each corner carries a one-sigma uncertainty in bearing and range derived from the
beam width, the range resolution and the scatter of the side fits.

References
----------
.. [1] "Underwater Optical-Sonar Image Fusion Systems", Sensors 22, 2022, section 2.3.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from sonoptic.calibration.model import CalibrationError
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


def _frac_index(table: F64, values: F64) -> F64:
    """Fractional index of ``values`` in a strictly monotonic table (NaN outside)."""
    t = np.asarray(table, dtype=np.float64)
    idx = np.arange(t.size, dtype=np.float64)
    if t[0] > t[-1]:
        t, idx = t[::-1], idx[::-1]
    out = np.interp(values, t, idx)
    return np.where((values < t[0]) | (values > t[-1]), np.nan, out)


def _line_intersection(l1: F64, l2: F64) -> F64:
    """Intersection of two lines given as (vx, vy, x0, y0) (cv2.fitLine)."""
    d1, p1 = l1[:2], l1[2:]
    d2, p2 = l2[:2], l2[2:]
    a = np.array([d1, -d2]).T
    t = np.linalg.solve(a, p2 - p1)
    return p1 + t[0] * d1


def _quad(hull: NDArray[np.float32], peri: float) -> F64 | None:
    """Four vertices approximating a convex outline (Douglas-Peucker, then the vertex
    whose removal loses least area while more than four remain)."""
    ap = None
    for eps in (0.005, 0.01, 0.02, 0.03, 0.05, 0.08):
        cand = cv2.approxPolyDP(hull, eps * peri, True).reshape(-1, 2).astype(np.float64)
        if len(cand) < 4:
            break
        ap = cand
        if len(cand) == 4:
            return ap
    if ap is None:
        return None
    pts = [p for p in ap]
    while len(pts) > 4:
        areas = []
        for q in range(len(pts)):
            a, b, c = pts[q - 1], pts[q], pts[(q + 1) % len(pts)]
            areas.append(abs((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])))
        pts.pop(int(np.argmin(areas)))
    return np.asarray(pts)


def detect_sonar_corners(frame: SonarFrame, *, cell_m: float | None = None,
                         smooth_m: float | None = None, min_area_m2: float = 0.05,
                         threshold_sigma: float = 3.5) -> SonarCorners:
    """Find the phantom's outer corners ``f0..f3`` in a polar sonar frame.

    Parameters
    ----------
    frame : SonarFrame
        One ping; its true bearing and range tables are used.
    cell_m : float, optional
        Cartesian grid step (default: the range-bin spacing, at least 3 mm).
    smooth_m : float, optional
        Gaussian smoothing against speckle (default: 3 cells).
    min_area_m2 : float
        Smallest echo blob accepted as the phantom.
    threshold_sigma : float
        Echo threshold in standard deviations of the smoothed background.

    Returns
    -------
    SonarCorners
        ``found=False`` and every id in ``missing`` when no phantom-like echo is seen.
    """
    if not isinstance(frame, SonarFrame):
        raise CalibrationError(f"frame: expected a SonarFrame, got {type(frame).__name__}")
    ids = ["f0", "f1", "f2", "f3"]
    none = SonarCorners([], np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), ids, False)
    inten = np.nan_to_num(np.asarray(frame.intensity, dtype=np.float32))
    b = np.asarray(frame.bearings_rad, dtype=np.float64)
    r = np.asarray(frame.ranges_m, dtype=np.float64)
    n_r, n_b = inten.shape
    if n_r < 16 or n_b < 16:
        return none
    # per range row, relative to that row's background (TVG noise grows with range)
    edge = max(2, n_b // 30)
    core = inten[:, edge:n_b - edge]
    med = np.median(core, axis=1, keepdims=True)
    mad = np.median(np.abs(core - med), axis=1, keepdims=True) * 1.4826 + 1e-6
    z = np.clip((inten - med) / mad, -3.0, 10.0).astype(np.float32)
    dr = float(np.median(np.diff(r)))
    db = float(np.median(np.abs(np.diff(b))))
    sm_m = float(smooth_m) if smooth_m else 0.03
    sig_r = max(1.0, sm_m / dr)
    sig_b = max(1.0, math.radians(0.4) / db)
    sm = cv2.GaussianBlur(z, (0, 0), sigmaX=sig_b, sigmaY=sig_r)
    valid = np.zeros_like(sm, dtype=bool)
    valid[int(3 * sig_r) + 1:n_r - int(3 * sig_r) - 1, edge + int(3 * sig_b):
          n_b - edge - int(3 * sig_b)] = True
    noise = float(np.std(sm[valid])) + 1e-9
    masked = np.where(valid, sm, -np.inf)
    pk = np.unravel_index(int(np.argmax(masked)), sm.shape)
    peak = float(sm[pk])
    if peak < 5.0 * noise:
        return none
    bw = ((sm >= max(threshold_sigma * noise, 0.15 * peak)) & valid).astype(np.uint8)
    k = max(3, int(round(3 * sig_r)) | 1)
    bw = np.asarray(cv2.morphologyEx(bw, cv2.MORPH_CLOSE, np.ones((k, k), np.uint8)), np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(bw, connectivity=8)
    lbl = int(lab[pk])
    if lbl == 0:
        return none
    comp = (lab == lbl).astype(np.uint8)
    cnts, _ = cv2.findContours(comp, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cnt = max(cnts, key=cv2.contourArea).reshape(-1, 2).astype(np.float64)
    # contour (beam, bin) -> bearing, range through the true tables -> fan-plane metres
    cb = np.interp(cnt[:, 0], np.arange(n_b), b)
    cr = np.interp(cnt[:, 1], np.arange(n_r), r)
    xy = np.c_[cr * np.sin(cb), cr * np.cos(cb)]
    area = cv2.contourArea((xy * 1000).astype(np.float32))
    if area * 1e-6 < min_area_m2:
        return none
    mm = (xy * 1000.0).astype(np.float32)
    hull = cv2.convexHull(mm)
    peri = cv2.arcLength(hull, True)
    quad = _quad(hull, peri)
    if quad is None:
        return none
    quad = quad / 1000.0
    lines = []
    side_rms = []
    for s_ in range(4):
        a0, c0 = quad[s_], quad[(s_ + 1) % 4]
        d = c0 - a0
        length = float(np.linalg.norm(d))
        if length < 0.02:
            return none
        u = d / length
        nrm = np.array([-u[1], u[0]])
        t = (xy - a0) @ u
        dist = np.abs((xy - a0) @ nrm)
        sel = (t > 0.15 * length) & (t < 0.85 * length) & (dist < max(0.02, 0.1 * length))
        if sel.sum() < 4:
            lines.append(np.r_[u, a0])
            side_rms.append(0.02)
            continue
        ln = cv2.fitLine(xy[sel].astype(np.float32), cv2.DIST_HUBER, 0, 0.01, 0.01)
        ln = np.asarray(ln, dtype=np.float64).reshape(4)
        lines.append(ln)
        res = (xy[sel] - ln[2:]) @ np.array([-ln[1], ln[0]])
        side_rms.append(float(np.sqrt(np.mean(res ** 2))))
    corners = []
    for s_ in range(4):
        try:
            corners.append(_line_intersection(lines[s_ - 1], lines[s_]))
        except np.linalg.LinAlgError:
            return none
    cxy = np.asarray(corners)
    ranges = np.hypot(cxy[:, 0], cxy[:, 1])
    bears = np.arctan2(cxy[:, 0], cxy[:, 1])
    # the two short sides are the phantom's vertical edges (their ends differ only by
    # the height); left/right by bearing; on each, the nearer end is the top
    side_len = [float(np.linalg.norm(cxy[(q + 1) % 4] - cxy[q])) for q in range(4)]
    first = 0 if side_len[0] + side_len[2] < side_len[1] + side_len[3] else 1
    e1 = (first, (first + 1) % 4)
    e2 = ((first + 2) % 4, (first + 3) % 4)
    if np.mean(bears[list(e1)]) > np.mean(bears[list(e2)]):
        e1, e2 = e2, e1
    left = sorted(e1, key=lambda q: ranges[q])
    right = sorted(e2, key=lambda q: ranges[q])
    sel_c = [left[0], right[0], right[1], left[1]]  # f0 TL, f1 TR, f2 BR, f3 BL
    bw_rad = (float(np.median(frame.beam_widths_rad)) if frame.beam_widths_rad is not None
              else 2 * db)
    fit_m = float(np.mean(side_rms))
    sig_bear = np.array([math.hypot(0.25 * bw_rad, fit_m / ranges[i]) for i in sel_c])
    sig_rng = np.array([math.hypot(1.0 * dr, fit_m) for _ in sel_c])
    return SonarCorners(ids, bears[sel_c], ranges[sel_c], sig_bear, sig_rng, [], True)
