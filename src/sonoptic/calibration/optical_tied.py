"""The grid lines of one view tied by one plane -> image model (turbid blur).

In turbid water every edge profile of the phantom is a weak, wide (10-20 px of blur)
measurement, and a corner located from its own two lines alone scatters by tenths of a
pixel (the Cramer-Rao bound of such a local estimate, ``benchmarks/bound_optical_corners.py``:
55 % of the toe-in turbid corners within 0.3 px), while the same lines tied together by
the phantom's pose put every corner well under 0.15 px. The lines of a planar grid seen
by a camera whose distortion is the detector's one-parameter division model are the
images of the target's lines under ONE homography after the undistortion. This module
fits that homography to the undistorted edge points of every grid line at once
(:func:`fit_tied_lines`) and gives each node's position with its covariance
(:meth:`TiedLines.corners`). The detector uses it only where the view's edges are that
blurred and only at corners its own local edge evidence supports
(:mod:`sonoptic.calibration.optical_corners`).

Model: a target line ``l`` (homogeneous, plane coordinates) maps to the image line
``G l`` with ``G = H^-T``; an edge point ``p`` of that line has the signed distance
``p~ . G l / |(G l)_xy|``. Each edge point has the variance ``s^2 se^2 + n_l tau^2``: its
profile fit's standard error ``se``, scaled by ``s^2`` (>= 1: the points' robust scatter
about their own line's mean, in units of ``se``), and a per-line error ``tau`` shared by
the ``n_l`` points of a line (a constant model error of a line's profiles -- lighting,
colours, the window -- does not average out along the line; its size is estimated from
the scatter of the lines' mean residuals about the tied fit, and a line whose mean is
far off that scatter is dropped whole). Spreading ``tau`` over the points this way gives
a line's offset its right weight and its tilt a conservative one. Iteratively reweighted
homogeneous least squares with the image coordinates normalised (Hartley; the target's
lines are in metres already), each step the smallest eigenvector of the weighted
normal matrix, points more than 4 standard deviations off dropped; the covariance of
the 9 entries is the pseudo-inverse of the normal matrix in the tangent space of the
unit sphere, times the final chi^2 / dof when above 1. Too few lines to tell ``tau``
from the homography, or a rank-deficient design: no fit.

References
----------
.. [1] R. Hartley, A. Zisserman, *Multiple View Geometry*, 2nd ed., 2003, sections 4.4
   (normalisation), 5.2 (covariance of an estimated homography).
.. [2] A. W. Fitzgibbon, "Simultaneous linear estimation of multiple view geometry and
   lens distortion", CVPR 2001 (division model).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["TiedLines", "fit_tied_lines"]

F64 = NDArray[np.float64]

#: Edge points more than this many standard deviations off the tied lines are dropped.
_CLIP = 4.0
#: ... and whole lines whose mean residual is this many robust standard deviations off
#: (an edge taken for another moves a whole line, and the per-line error would absorb
#: it; toe-in turbid set: 6 rather than 4 keeps its corners' RMS at 0.255 px, 0.274 at 4).
_LINE_CLIP = 6.0
#: Fewest degrees of freedom (lines carrying points, less the homography's 8) for the
#: per-line error ``tau``: with fewer lines it cannot be told from the homography, and a
#: fit with ``tau = 0`` on lines that share a model error is overconfident (6 lines with
#: a 0.3 px bias each: 48 % of the nodes within 2 sigma). Fewer: no tied fit.
_MIN_TAU_DOF = 4
#: Smallest ratio of the second-smallest to the largest eigenvalue of the weighted normal
#: matrix (a homography needs 8 independent constraints; rounding puts the ratio of a
#: rank-deficient design at ~1e-16).
_RANK_TOL = 1e-12


@dataclass
class TiedLines:
    """A homography ``hom`` (plane -> undistorted image) fitted to the lines' edge points.

    ``cov`` (9, 9): covariance of the unit-norm normalised line map ``g``; ``norm`` (3, 3)
    the image normalisation ``T`` (``G = T^T g``); ``scale2`` the residual variance
    factor applied (>= 1); ``tau_px`` the per-line error; ``inliers`` the points used.
    """

    hom: F64
    g: F64
    cov: F64
    norm: F64
    scale2: float
    tau_px: float
    inliers: NDArray[np.bool_]

    def _points(self, g: F64, nodes: F64) -> F64:
        gm = self.norm.T @ g.reshape(3, 3)
        # H n = G^-T n, i.e. n^T G^-1 for row vectors
        x = np.column_stack([nodes, np.ones(nodes.shape[0])]) @ np.linalg.inv(gm)
        return np.asarray(x[:, :2] / x[:, 2:], dtype=np.float64)

    def corners(self, nodes: F64) -> tuple[F64, F64]:
        """Undistorted image positions (M, 2) of plane points ``nodes`` (M, 2) and their
        2 x 2 covariances (M, 2, 2)."""
        nodes = np.asarray(nodes, dtype=np.float64).reshape(-1, 2)
        x0 = self._points(self.g, nodes)
        jac = np.empty((nodes.shape[0], 2, 9))
        eps = 1e-7
        for k in range(9):
            d = np.zeros(9)
            d[k] = eps
            jac[:, :, k] = (self._points(self.g + d, nodes) - x0) / eps
        return x0, jac @ self.cov @ np.transpose(jac, (0, 2, 1))


def _lines_px(g: F64, norm: F64, lines: F64) -> F64:
    """Image lines (L, 3) of the target lines under ``G = T^T g``, scaled to unit normals."""
    lp = (norm.T @ g.reshape(3, 3) @ lines.T).T
    return lp / np.maximum(np.hypot(lp[:, 0], lp[:, 1]), 1e-300)[:, None]


def fit_tied_lines(lines: F64, line_of: NDArray[np.int64], pts: F64, se: F64, *,
                   iters: int = 6, min_points: int = 24, min_lines: int = 3
                   ) -> TiedLines | None:
    """Fit one homography to the edge points of many target lines.

    Parameters
    ----------
    lines : ndarray (L, 3)
        The target's lines in plane coordinates, homogeneous (``a u + b v + c = 0``).
    line_of : ndarray (N,) of int
        The line of every edge point.
    pts : ndarray (N, 2)
        Edge points in (undistorted) image coordinates, px.
    se : ndarray (N,)
        Their standard errors across the line, px.
    iters : int
        Reweighting steps.
    min_points, min_lines : int
        Fewest edge points, and fewest lines of each direction (lines whose normal is
        nearer the plane's u axis, or its v axis) that carry points; else None.

    Returns
    -------
    TiedLines or None
        None when the points do not determine the homography (too few, too few lines
        per direction or in all for the per-line error, a degenerate design).

    Raises
    ------
    ValueError
        Inputs of the wrong shape, non-finite values, ``line_of`` not indexing
        ``lines``, ``iters < 1``.
    """
    lines = np.asarray(lines, dtype=np.float64)
    pts = np.asarray(pts, dtype=np.float64)
    se = np.asarray(se, dtype=np.float64)
    line_of = np.asarray(line_of)
    if lines.ndim != 2 or lines.shape[1] != 3:
        raise ValueError(f"lines must have shape (L, 3), got {lines.shape}")
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"pts must have shape (N, 2), got {pts.shape}")
    n = pts.shape[0]
    if se.shape != (n,) or line_of.shape != (n,):
        raise ValueError(f"se and line_of must have shape ({n},) like pts, got {se.shape} "
                         f"and {line_of.shape}")
    if not np.issubdtype(line_of.dtype, np.integer):
        raise ValueError(f"line_of must be integer indices, got dtype {line_of.dtype}")
    if n and (int(line_of.min()) < 0 or int(line_of.max()) >= lines.shape[0]):
        raise ValueError(f"line_of must index the {lines.shape[0]} lines, got values "
                         f"{int(line_of.min())}..{int(line_of.max())}")
    for name, a in (("lines", lines), ("pts", pts), ("se", se)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} must be finite, got {int(np.sum(~np.isfinite(a)))} "
                             f"non-finite values")
    if iters < 1:
        raise ValueError(f"iters must be >= 1, got {iters}")
    line_of = line_of.astype(np.int64)
    if n < min_points:
        return None
    horiz = np.abs(lines[:, 1]) > np.abs(lines[:, 0])
    used = np.unique(line_of)
    if (int(horiz[used].sum()) < min_lines or int((~horiz[used]).sum()) < min_lines):
        return None
    c = pts.mean(axis=0)
    sc = float(np.sqrt(2.0) / max(np.sqrt(np.mean(np.sum((pts - c) ** 2, axis=1))), 1e-9))
    norm = np.array([[sc, 0.0, -sc * c[0]], [0.0, sc, -sc * c[1]], [0.0, 0.0, 1.0]])
    ph = np.column_stack([(pts - c) * sc, np.ones(n)])
    # a_i . vec(g) = ph_i^T g l_i (row-major vec)
    design = (ph[:, :, None] * lines[line_of][:, None, :]).reshape(n, 9)
    var = np.maximum(se, 1e-3) ** 2
    inl = np.ones(n, bool)
    scale2, tau2 = 1.0, 0.0
    g = np.linalg.svd(design, full_matrices=False)[2][-1]
    n_lines = lines.shape[0]
    counts = np.bincount(line_of, minlength=n_lines).astype(np.float64)
    line_ok = np.ones(n_lines, bool)  # lines not dropped whole
    wa = design
    for it in range(iters):
        lp_raw = (norm.T @ g.reshape(3, 3) @ lines.T).T
        nl = np.maximum(np.hypot(lp_raw[:, 0], lp_raw[:, 1]), 1e-300)
        # algebraic residual / |G l|_xy = distance (px); weighted by the point's sd
        v = var * scale2 + counts[line_of] * tau2
        wts = 1.0 / (nl[line_of] * np.sqrt(v))
        wa = design[inl] * wts[inl, None]
        # the smallest singular vector of wa, through its 9 x 9 normal matrix
        ev, vec = np.linalg.eigh(wa.T @ wa)
        if not ev[1] > _RANK_TOL * ev[-1]:
            return None
        g = vec[:, 0]
        lp = _lines_px(g, norm, lines)
        r = np.einsum("ij,ij->i", np.column_stack([pts, np.ones(n)]), lp[line_of])
        z2 = r * r / v
        dof = max(int(inl.sum()) - 8, 1)
        if it >= 1:
            inl = (z2 <= (_CLIP * _CLIP) * max(1.0, float(np.sum(z2[inl])) / dof)) & line_ok[
                line_of]
        if it == 1 or it == 3:
            # the lines' own error: scatter of their mean residuals about the tied fit
            w0 = np.where(inl, 1.0 / (var * scale2), 0.0)
            sw = np.bincount(line_of, w0, n_lines)
            has = np.flatnonzero(sw > 0)
            m_l = np.bincount(line_of, w0 * r, n_lines)[has] / sw[has]
            e2 = 1.0 / sw[has]
            # a whole line off (robust z of its mean, tau from the lines' MAD) is dropped
            t2_rob = max(0.0, (1.4826 * float(np.median(np.abs(m_l)))) ** 2
                         - float(np.median(e2)))
            bad = np.abs(m_l) > _LINE_CLIP * np.sqrt(e2 + t2_rob)
            if bad.any():
                line_ok[has[bad]] = False
                inl &= line_ok[line_of]
                m_l, e2 = m_l[~bad], e2[~bad]
            n_h = m_l.size
            if n_h - 8 < _MIN_TAU_DOF:
                return None
            tau2 = max(0.0, float(np.sum(m_l * m_l - e2)) / (n_h - 8))
        if it == 0:
            # the points' own scale, robustly and about their line's mean (the lines'
            # shared error is tau's)
            w1 = 1.0 / var
            sw1 = np.maximum(np.bincount(line_of, w1, n_lines), 1e-300)
            m1 = np.bincount(line_of, w1 * r, n_lines) / sw1
            zw = np.abs(r - m1[line_of]) * np.sqrt(w1)
            scale2 = max(1.0, (1.4826 * float(np.median(zw))) ** 2)
            inl = z2 / scale2 <= (_CLIP * _CLIP) * max(
                1.0, (1.4826 * float(np.median(np.sqrt(z2 / scale2)))) ** 2)
    if int(inl.sum()) < min_points:
        return None
    lp_raw = (norm.T @ g.reshape(3, 3) @ lines.T).T
    nl = np.maximum(np.hypot(lp_raw[:, 0], lp_raw[:, 1]), 1e-300)
    v = var * scale2 + counts[line_of] * tau2
    wa = design[inl] / (nl[line_of][inl] * np.sqrt(v[inl]))[:, None]
    lp = _lines_px(g, norm, lines)
    r = np.einsum("ij,ij->i", np.column_stack([pts, np.ones(n)]), lp[line_of])
    chi2 = float(np.sum((r * r / v)[inl])) / max(int(inl.sum()) - 8, 1)
    proj = np.eye(9) - np.outer(g, g)
    info = proj @ (wa.T @ wa) @ proj
    cov = np.linalg.pinv(info, rcond=1e-12, hermitian=True) * max(1.0, chi2)
    gm = norm.T @ g.reshape(3, 3)
    hom = np.linalg.inv(gm.T)
    hom = hom / hom[2, 2] if abs(hom[2, 2]) > 1e-300 else hom
    return TiedLines(hom, g, cov, norm, scale2 * max(1.0, chi2), float(np.sqrt(tau2)), inl)
