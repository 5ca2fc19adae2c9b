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


def detect_sonar_corners(frame: SonarFrame, *, cell_m: float | None = None,
                         smooth_m: float | None = None, min_area_m2: float = 0.05
                         ) -> SonarCorners:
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

    Returns
    -------
    SonarCorners
        ``found=False`` and every id in ``missing`` when no phantom-like echo is seen.
    """
    if not isinstance(frame, SonarFrame):
        raise CalibrationError(f"frame: expected a SonarFrame, got {type(frame).__name__}")
    ids = ["f0", "f1", "f2", "f3"]
    none = SonarCorners([], np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), ids, False)
    inten = np.asarray(frame.intensity, dtype=np.float32)
    if not np.all(np.isfinite(inten)):
        inten = np.nan_to_num(inten)
    # per range row, relative to the row's background (TVG noise grows with range)
    med = np.median(inten, axis=1, keepdims=True)
    mad = np.median(np.abs(inten - med), axis=1, keepdims=True) * 1.4826 + 1e-6
    inten = np.clip((inten - med) / mad, 0.0, None).astype(np.float32)
    b = np.asarray(frame.bearings_rad, dtype=np.float64)
    r = np.asarray(frame.ranges_m, dtype=np.float64)
    dr = float(np.median(np.diff(r)))
    cell = float(cell_m) if cell_m else max(dr, 0.003)
    # robust echo level: find where the strong echo is, then map only that window
    sm = cv2.GaussianBlur(inten, (0, 0), 4.0)
    peak = float(sm.max())
    bg = float(np.median(sm)) + 3 * float(np.std(sm))
    if peak <= bg:
        return none
    n0, lab0, st0, _ = cv2.connectedComponentsWithStats((sm >= 0.5 * peak).astype(np.uint8))
    if n0 < 2:
        return none
    big0 = 1 + int(np.argmax(st0[1:, cv2.CC_STAT_AREA]))
    rows, cols = np.nonzero(lab0 == big0)
    if rows.size < 10:
        return none
    r_lo = r[max(0, rows.min() - 20)]
    r_hi = r[min(r.size - 1, rows.max() + 20)]
    b_lo = min(b[max(0, cols.min() - 10)], b[min(b.size - 1, cols.max() + 10)])
    b_hi = max(b[max(0, cols.min() - 10)], b[min(b.size - 1, cols.max() + 10)])
    xs = np.array([r_lo * math.sin(b_lo), r_hi * math.sin(b_lo), r_lo * math.sin(b_hi),
                   r_hi * math.sin(b_hi)])
    x0, x1 = float(xs.min()) - 0.05, float(xs.max()) + 0.05
    y0 = r_lo * min(math.cos(b_lo), math.cos(b_hi)) - 0.05
    y1 = r_hi + 0.05
    nx = int(math.ceil((x1 - x0) / cell)) + 1
    ny = int(math.ceil((y1 - y0) / cell)) + 1
    if nx * ny > 4_000_000:
        return none
    gx, gy = np.meshgrid(x0 + cell * np.arange(nx), y0 + cell * np.arange(ny))
    rr = np.hypot(gx, gy)
    bb = np.arctan2(gx, gy)
    fb = _frac_index(b, bb)
    fr = _frac_index(r, rr)
    valid = np.isfinite(fb) & np.isfinite(fr)
    cart = cv2.remap(inten, np.nan_to_num(fb, nan=-1).astype(np.float32),
                     np.nan_to_num(fr, nan=-1).astype(np.float32), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    cart = np.where(valid, cart, 0.0).astype(np.float32)
    sig = (float(smooth_m) if smooth_m else 0.03) / cell
    cart = cv2.GaussianBlur(cart, (0, 0), sig)
    level = 0.5 * float(np.percentile(cart[cart > 0], 99.5)) if np.any(cart > 0) else 0.0
    if level <= 0:
        return none
    bw = (cart >= level).astype(np.uint8)
    k = max(3, int(round(0.06 / cell)) | 1)
    bw = np.asarray(cv2.morphologyEx(bw, cv2.MORPH_CLOSE, np.ones((k, k), np.uint8)), np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(bw, connectivity=8)
    if n < 2:
        return none
    big = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    if stats[big, cv2.CC_STAT_AREA] * cell * cell < min_area_m2:
        return none
    comp = (lab == big).astype(np.uint8)
    cnts, _ = cv2.findContours(comp, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cnt = max(cnts, key=cv2.contourArea)
    hull = cv2.convexHull(cnt)
    peri = cv2.arcLength(hull, True)
    quad = None
    for eps in (0.02, 0.04, 0.06, 0.08, 0.12):
        ap = cv2.approxPolyDP(hull, eps * peri, True)
        if len(ap) == 4:
            quad = ap.reshape(4, 2).astype(np.float64)
            break
        if len(ap) < 4:
            break
    if quad is None:
        return none
    pts = cnt.reshape(-1, 2).astype(np.float64)
    # assign outline points to the nearest quad side, fit a line per side
    lines = []
    side_rms = []
    for s in range(4):
        a, c = quad[s], quad[(s + 1) % 4]
        d = c - a
        length = float(np.linalg.norm(d))
        if length < 3:
            return none
        u = d / length
        nrm = np.array([-u[1], u[0]])
        t = (pts - a) @ u
        dist = np.abs((pts - a) @ nrm)
        sel = (t > 0.15 * length) & (t < 0.85 * length) & (dist < max(4.0, 0.08 * length))
        if sel.sum() < 5:
            return none
        ln = cv2.fitLine(pts[sel].astype(np.float32), cv2.DIST_HUBER, 0, 0.01, 0.01)
        ln = np.asarray(ln, dtype=np.float64).reshape(4)
        lines.append(ln)
        res = (pts[sel] - ln[2:]) @ np.array([-ln[1], ln[0]])
        side_rms.append(float(np.sqrt(np.mean(res ** 2))) / math.sqrt(max(1, sel.sum() / 4)))
    corners = []
    for s in range(4):
        try:
            p = _line_intersection(lines[s - 1], lines[s])
        except np.linalg.LinAlgError:
            return none
        corners.append(p)
    cxy = np.array([[x0 + cell * p[0], y0 + cell * p[1]] for p in corners])
    ranges = np.hypot(cxy[:, 0], cxy[:, 1])
    bears = np.arctan2(cxy[:, 0], cxy[:, 1])
    order = np.argsort(ranges)
    near, far = order[:2], order[2:]
    near = near[np.argsort(bears[near])]
    far = far[np.argsort(bears[far])]
    sel = [near[0], near[1], far[1], far[0]]  # f0 TL, f1 TR, f2 BR, f3 BL
    bw_rad = (float(np.median(frame.beam_widths_rad)) if frame.beam_widths_rad is not None
              else float(np.median(np.abs(np.diff(b)))) * 2)
    fit_m = cell * float(np.mean(side_rms))
    sig_b = np.array([math.hypot(0.15 * bw_rad, fit_m / ranges[i]) for i in sel])
    sig_r = np.array([math.hypot(0.75 * dr, fit_m) for _ in sel])
    return SonarCorners(ids, bears[sel], ranges[sel], sig_b, sig_r, [], True)
