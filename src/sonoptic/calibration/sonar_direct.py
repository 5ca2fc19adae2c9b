"""Camera-informed refinement of the camera -> sonar transform from the raw sonar pings.

The sonar corner detector (:mod:`~sonoptic.calibration.sonar_corners`) fits each ping
alone: the plate's centre and its rotation about the vertical are free, and its height
-- which the sonar, losing elevation, sees only through the footprint's shape -- comes
out with a per-ping error of 6-22 cm (far and rotated poses worst, heavy-tailed). After
a first solve, the cameras know every view's plate pose up to the camera -> sonar
transform. :func:`fit_footprint_correction` fits a small rigid correction ``(Q, tau)``
of that transform (``p' = Q p + tau`` in the sonar frame) to *all* pings' footprints at
once, each ping's plate taken with the full orientation and position the cameras and
the current transform give it, through the detector's own footprint model (echo levels
still solved per ping). The plate heights are then tied together by the rig: a pose's
footprint cannot take a height of its own, and a ping's wrong-height basin does not
matter. Cramer-Rao-type bound on the 28 simulated article poses (speckle-correlated
sandwich at the true poses): the translation's vertical sigma is 0.9 cm with all six
parameters free, against about 5 cm for the heights of single pings averaged
(``docs/calibration.md``, Methods).

References
----------
.. [1] W. K. Newey, K. D. West, "A simple, positive semi-definite, heteroskedasticity and
   autocorrelation consistent covariance matrix", Econometrica 55, 1987.
.. [2] J. Nocedal, S. J. Wright, *Numerical Optimization*, 2nd ed., 2006, ch. 10.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sonoptic.calibration import sonar_corners as _sc
from sonoptic.calibration._threads import one_blas_thread, one_cv2_thread
from sonoptic.calibration.model import CalibrationError
from sonoptic.calibration.phantom import TargetModel
from sonoptic.sim.scene import Phantom
from sonoptic.sonar.frame import SonarFrame

__all__ = ["FootprintCorrection", "fit_footprint_correction", "DEFAULT_FREE"]

F64 = NDArray[np.float64]

#: Parameters of the correction fitted by default: ``(rx, ry, rz, tx, ty, tz)`` (rotation
#: vector and translation in the sonar frame): the translation. The rotation is taken
#: from the first solve (its uncertainty is propagated, see ``lever``). Measured on
#: fresh renders of the 28 article poses with the true plate poses (5 noise seeds, the
#: simulator at 200 elevation samples): the translation alone has tz errors of
#: 0.0-0.8 cm and tx, ty <= 0.4 cm. The rotation about the sonar's z axis fitted with
#: the translation is not biased there (noise-free +0.006 deg at 200 elevation samples,
#: +0.02 deg at 24; with speckle and noise -0.06..+0.03 deg over 6 renders and -0.05..
#: +0.16 deg on the five article datasets' own pings, sigma 0.08-0.09 deg) but weak: it
#: trades with tx along the plates' 4.7-6.2 m ranges, and one fit is anchored to its
#: start (see ``recentre``). The one about x (pitch, which moves the far plates' heights
#: through a 5-6 m lever) gave 0.3 deg errors.
DEFAULT_FREE = (False, False, False, True, True, True)

#: Factor on the footprint fit's standard deviations: the detector's measured factor for
#: the footprint model's mismatch to the data (``sonar_corners._POSE_INFLATION``).
INFLATION = _sc._POSE_INFLATION

#: Central-difference steps of every Jacobian of the fit (the solve's, the speckle
#: weights', the sandwich's; rad, m: ~1 mm at the plates). The model computes its sample
#: positions in float32 (~0.3 um at 5 m), which puts a relative noise of ~1e-3 per cell
#: into a forward difference over 0.1 mm (the steps before): a ping's speckle ratio moved
#: by up to 4 % under a 1e-7 m change of its pose (0.2 % with these steps), and the
#: solve's steps were rejected from ~3 mm before the minimum on (its gradient 15x this
#: solve's at the end): with the smooth windows but those steps, one fit from starts
#: 1e-7 m apart ended 1.7 mm apart (0.1 mm with these).
_STEPS_C = np.array([2e-4, 2e-4, 2e-4, 1e-3, 1e-3, 1e-3])
#: Tolerances of the solve: tight, so that it ends at the cost's minimum, not at a
#: start-dependent point of the flat yaw -- tx valley.
_FTOL, _XTOL, _GTOL = 1e-12, 1e-10, 1e-10


#: The footprint window's taper (see :func:`_pose_stage`): full weight up to
#: ``_MARGIN_R_M`` in range and ``_MARGIN_B_BW`` beam widths in bearing beyond the
#: predicted footprint (the detector's fine-window margins), then a raised cosine down to
#: zero over ``_RAMP_R_M`` / ``_RAMP_B_BW``.
_MARGIN_R_M = 0.12
_MARGIN_B_BW = 2.5
_RAMP_R_M = 0.06
_RAMP_B_BW = 1.0
#: The predicted footprint: where the model's echo exceeds this fraction of its peak
#: (the detector's ``footprint_box``), its edges interpolated between cells.
_FOOTPRINT_FRAC = 0.02
#: Exponent of the residuals' variance in the predicted power (``relative=True``):
#: var ~ power ** 2. At the true plate poses of seed 0 the amplitude residual's variance
#: over the power grows 2-4x from the window's dimmest half to its brightest 5 % of
#: cells (speckle, plus the model's mismatch at the bright echoes). Chosen by the
#: speckle-correlated sandwich of tz at the true plates of seeds 0, 2, 4, 6: 0.94-1.03 cm
#: with constant weights, 0.89-0.95 at 1, 0.83-0.93 at 2, 0.82-0.95 at 3. A Gaussian
#: pseudo-likelihood of the variance function prefers ~1.25, which left seed 0's
#: estimate at 1.72 cm (1.43 at 2).
_VARIANCE_EXPONENT = 2.0
#: Floor of the relative weights' power, as a fraction of its taper-weighted mean: the
#: variance's floor (receiver noise, background) where the model predicts little echo.
#: On the article pings the background stands at ~0.5 of the mean, so the floor hardly
#: binds (seeds 0, 6: the estimates move by <= 0.5 mm); on noise-free renders (no floor
#: in the data) the weights of the empty cells grew without bound and the model's
#: mismatch there put tz +3.5 cm off at the true plate poses (+0.55 cm with a floor of
#: 0.25, +0.23 cm with 0.5, +0.01 with 1.0 -- which moved seed 0 by 0.25 cm; constant
#: weights: -0.03 cm).
_POWER_FLOOR = 0.5


class _PoseStage(_sc._Stage):
    """A footprint stage whose plate axes are given directly (sonar frame): ``rows``
    ``(k, 4, 3)`` = centre, u axis, v axis, normal of each of the ``k`` poses evaluated
    next (the pose argument of the stage's methods then only gives the row count).

    Its cells carry weights ``taper`` (:meth:`set_taper`): the level solve and the
    residuals are weighted by them, so that cells of weight 0 do not count at all."""

    rows: F64
    taper: F64 | None = None
    _sqrt_taper: F64 | None = None

    def _axes_batch(self, p: F64) -> tuple[F64, F64, F64, F64]:
        r = self.rows
        if r.shape[0] != p.shape[0]:
            raise CalibrationError(f"internal: {p.shape[0]} poses for {r.shape[0]} rows")
        return r[:, 0], r[:, 1], r[:, 2], r[:, 3]

    def set_taper(self, taper: F64) -> None:
        """Weight the cells by ``taper`` ``(nr, nb)`` in ``[0, 1]``: the level solve's
        rows by its square root, the residuals too. The floor of the level solve's
        amplitude weights becomes 5 % of the taper-weighted mean amplitude (the
        detector's is 5 % of the window's median, which jumps with the window)."""
        t = np.clip(np.asarray(taper, np.float64).reshape(-1), 0.0, 1.0)
        if t.size != self.nr * self.nb or not np.any(t > 0):
            raise CalibrationError(f"internal: taper of {t.size} cells for "
                                   f"{self.nr} x {self.nb}, or all zero")
        d = self.data.reshape(-1)
        floor = 0.05 * float(np.sum(t * d) / np.sum(t))
        st = np.sqrt(t)
        self.taper, self._sqrt_taper = t, st
        self.wgt = st / np.maximum(d, floor + 1e-9)
        self._cw = np.stack([self.wgt, self.bg * self.wgt], axis=1)
        self._gcc = self._cw.T @ self._cw
        self._tw = self.target * self.wgt
        self._hc = self._cw.T @ self._tw

    @property
    def n_eff(self) -> float:
        """The cells' summed weight (their number without a taper)."""
        return float(np.sum(self.taper)) if self.taper is not None else float(self.nr * self.nb)

    def set_relative(self, power: F64) -> None:
        """Weight the residuals by ``1 / power ** (e / 2)`` (``e`` =
        :data:`_VARIANCE_EXPONENT`; ``power`` normalised to mean 1 over the taper): the
        amplitude residual's variance grows with the echo's power (speckle, and the
        model's mismatch at the brightest echoes), ``power`` the model's predicted power
        per cell at the reference pose (fixed while the fit runs)."""
        pw = np.maximum(np.asarray(power, np.float64).reshape(-1), 1e-12)
        t = self.taper if self.taper is not None else np.ones(pw.size)
        pw = pw / float(np.sum(t * pw) / np.sum(t))
        v = np.maximum(pw, _POWER_FLOOR) ** _VARIANCE_EXPONENT
        self._rel = 1.0 / np.sqrt(v)

    _rel: F64 | None = None

    def resid_batch(self, p: F64) -> F64:
        r = super().resid_batch(p)
        if self._sqrt_taper is not None:
            r = r * self._sqrt_taper[None, :]
        if self._rel is not None:
            r = r * self._rel[None, :]
        return r

    def resid_rows(self, rows: F64) -> F64:
        self.rows = np.asarray(rows, np.float64).reshape(-1, 4, 3)
        return self.resid_batch(np.zeros((self.rows.shape[0], 4)))


@dataclass
class FootprintCorrection:
    """A rigid correction ``p' = Q p + tau`` of the sonar-frame plate poses (and so of
    every camera -> sonar transform) fitted to the pings' footprints.

    ``params`` ``(6,)``: rotation vector of ``Q`` (rad) and ``tau`` (m), sonar frame;
    ``free`` which of them were fitted (the others are 0). ``covariance``: the free
    parameters' sandwich covariance (speckle-correlated residuals, times
    :data:`INFLATION` squared), plus, after a re-centred fit, :attr:`stage_covariance`;
    ``lever`` ``(n_free, n_held)``: how the fitted parameters
    move per unit error of the held ones (``-H⁻¹ Jᵀ J_held``), to propagate the first
    solve's uncertainty of those. ``cost_start``, ``cost``: the noise-normalised cost
    before and after; ``n_pings`` used; ``n_eval`` footprint evaluations of all pings;
    ``converged``: the solve stopped on its tolerances, not on ``max_nfev``;
    ``hessian``, ``meat``: the sandwich's terms over all six parameters at the solution
    (:meth:`sandwich` gives any subset's sandwich covariance, without the stage share).
    """

    params: F64
    free: NDArray[np.bool_]
    covariance: F64
    lever: F64
    n_pings: int
    cost_start: float
    cost: float
    n_eval: int
    converged: bool = True
    hessian: F64 | None = None  # (6, 6) Gauss-Newton JᵀJ of all six parameters
    meat: F64 | None = None  # (6, 6) speckle-correlated middle of the sandwich
    #: (n_fits, 6) the composed correction after each fit of a re-centred solve
    trace: F64 | None = None

    @property
    def stage_covariance(self) -> F64:
        """Covariance of the fitted parameters over the re-centred fits (``trace``; zeros
        with fewer than 2 fits): each fit's stages -- windows, cells, weights -- are built
        at other poses, and how far the composed result moves between them is an
        uncertainty the one fit's sandwich does not hold (the cost along the yaw -- tx
        valley is flat). Sample covariance of the fits' results."""
        n = int(self.free.sum())
        if self.trace is None or self.trace.shape[0] < 2:
            return np.zeros((n, n))
        t = np.asarray(self.trace, np.float64)[:, np.asarray(self.free, bool)]
        return np.asarray(np.atleast_2d(np.cov(t, rowvar=False)), np.float64)

    def sandwich(self, free: Sequence[bool]) -> F64:
        """Covariance (times :data:`INFLATION` squared) the parameters ``free`` would
        have if fitted together at this solution (from ``hessian`` and ``meat``)."""
        if self.hessian is None or self.meat is None:
            raise CalibrationError("sandwich: this correction has no stored Jacobian terms")
        m = np.asarray(free, bool).reshape(-1)
        if m.size != 6 or not m.any():
            raise CalibrationError(f"free: expected 6 flags with at least one set, got {free!r}")
        hi = np.linalg.pinv(self.hessian[np.ix_(m, m)])
        c = hi @ self.meat[np.ix_(m, m)] @ hi * INFLATION ** 2
        return np.asarray(0.5 * (c + c.T), np.float64)

    def with_rotation_prior(self, prior_cov: F64, gain: F64 | None = None, *, axis: int = 2
                            ) -> tuple[F64, F64, F64, F64]:
        """Combine the fitted rotation component ``axis`` with the current transform's.

        The current transform is a second estimate of that component: correction 0 with
        the error covariance ``prior_cov`` ``(3, 3)`` of its rotation vector (sonar
        frame; the held components' block is the one :attr:`lever` propagates, and the
        cross terms count). The combination is the linear minimum-variance update of all
        fitted parameters by the difference of the two estimates (a Kalman update with
        correlated errors [2]_): ``theta' = theta - K theta[axis]``, ``K = cov(e, y) /
        var(y)`` with ``e`` the fitted parameters' errors ``n + lever e_held`` (``n``:
        :attr:`covariance`) and ``y = e[axis] - e_prior``. A precise prior keeps the
        component (and moves the translation to its conditional best), a weak one
        leaves the footprints' value.

        Parameters
        ----------
        prior_cov : ndarray (3, 3)
            Error covariance of the current transform's rotation vector.
        gain : ndarray (n_free,), optional
            Use this ``K`` (one common correction for several cameras: the gain of one,
            the covariance of each) instead of the optimal one for ``prior_cov``.
        axis : int
            The combined rotation component (2: about the sonar's z axis); it must be
            fitted.

        Returns
        -------
        params : ndarray (6,)
            The combined correction.
        cov_free : ndarray (n_free, n_free)
            Error covariance of the fitted parameters after the combination.
        cov_free_held : ndarray (n_free, n_held)
            Their cross covariance with the held rotation components' errors.
        gain : ndarray (n_free,)
            ``K``.

        References
        ----------
        .. [2] R. E. Kalman, "A new approach to linear filtering and prediction
           problems", J. Basic Eng. 82, 1960.
        """
        fr = np.asarray(self.free, bool)
        if not (0 <= axis < 3) or not fr[axis]:
            raise CalibrationError(f"axis: expected a fitted rotation component, got {axis!r} "
                                   f"(free {fr.tolist()})")
        c = np.asarray(prior_cov, np.float64)
        if c.shape != (3, 3) or not np.all(np.isfinite(c)):
            raise CalibrationError(f"prior_cov: expected a finite (3, 3) matrix, got shape "
                                   f"{c.shape}")
        held = np.nonzero(~fr[:3])[0]
        if np.any(~fr[3:]):
            raise CalibrationError("with_rotation_prior: the translation must be fitted")
        u = int(np.sum(fr[:axis]))  # index of the component among the fitted ones
        n = int(fr.sum())
        lev = np.asarray(self.lever, np.float64).reshape(n, held.size)
        idx = np.r_[held, axis]
        cw = c[np.ix_(idx, idx)]  # (held..., axis) errors of the current transform
        c_hh, c_hz = cw[:-1, :-1], cw[:-1, -1]
        s_tot = self.covariance + lev @ c_hh @ lev.T
        if gain is None:
            cey = s_tot[:, u] - lev @ c_hz
            var_y = float(s_tot[u, u] + cw[-1, -1] - 2.0 * (lev @ c_hz)[u])
            k = cey / var_y if var_y > 0 else np.zeros(n)
        else:
            k = np.asarray(gain, np.float64).reshape(n)
        a = np.eye(n)
        a[:, u] -= k
        b = np.concatenate([a @ lev, k[:, None]], axis=1)  # on (e_held, e_prior)
        cov = a @ self.covariance @ a.T + b @ cw @ b.T
        cross = b @ cw[:, :-1]
        theta = self.params[fr] - k * self.params[axis]
        params = np.zeros(6)
        params[fr] = theta
        return params, np.asarray(0.5 * (cov + cov.T), np.float64), np.asarray(cross), k

    @property
    def rotation(self) -> F64:
        from scipy.spatial.transform import Rotation

        return np.asarray(Rotation.from_rotvec(self.params[:3]).as_matrix(), np.float64)

    @property
    def translation_m(self) -> F64:
        return np.asarray(self.params[3:], np.float64)


def _rows(rot: F64, t: F64, deltas: F64) -> F64:
    """Centre and axes ``(m, 4, 3)`` of one plate pose ``(rot, t)`` under corrections
    ``deltas (m, 6)``."""
    from scipy.spatial.transform import Rotation

    out = np.empty((deltas.shape[0], 4, 3))
    # (scipy, not cv2.Rodrigues: that returns the identity below ~1e-5 rad)
    qs = Rotation.from_rotvec(np.asarray(deltas[:, :3], np.float64)).as_matrix()
    for i, d in enumerate(deltas):
        q = qs[i]
        rq = q @ rot
        out[i, 0] = q @ t + d[3:]
        out[i, 1:] = rq.T  # u, v, n: the columns of the rotated plate
    return out


def _crossings(x: F64, prof: F64, level: float) -> tuple[float, float] | None:
    """First and last crossing of ``level`` by the sampled profile ``prof(x)`` (``x``
    increasing), interpolated linearly between the samples; None when it never exceeds
    it. Continuous in the profile wherever the crossings are transversal."""
    on = np.nonzero(prof > level)[0]
    if on.size == 0:
        return None
    i, j = int(on[0]), int(on[-1])

    def cross(below: int, above: int) -> float:
        pa, pb = float(prof[below]), float(prof[above])
        return float(x[below] + (level - pa) / (pb - pa) * (x[above] - x[below]))

    lo = float(x[i]) if i == 0 else cross(i - 1, i)
    hi = float(x[j]) if j == prof.size - 1 else cross(j + 1, j)
    return lo, hi


def _taper(x: F64, lo: float, hi: float, margin: float, ramp: float) -> F64:
    """1 on ``[lo - margin, hi + margin]``, a raised cosine down to 0 over ``ramp``
    beyond it (continuously differentiable in ``x``, ``lo`` and ``hi``)."""
    d = np.maximum((lo - margin) - x, x - (hi + margin))
    out = 0.5 * (1.0 + np.cos(np.pi * np.clip(d, 0.0, ramp) / ramp))
    return np.asarray(np.where(d <= 0.0, 1.0, out), np.float64)


def _lattice_window(ping: _sc._Ping, r_lo: float, r_hi: float, b_lo: float, b_hi: float,
                    step_r: int, step_b: int) -> tuple[int, int, int, int]:
    """Sample window covering ranges ``[r_lo, r_hi]`` and bearings ``[b_lo, b_hi]``,
    widened to whole cells of the frame's fixed lattice (cells start at multiples of
    ``step_r`` bins and ``step_b`` beams), so that two windows share their common cells
    exactly."""
    i0, i1 = _sc._window(ping.rs, r_lo, r_hi)
    j0, j1 = _sc._window(ping.bs, b_lo, b_hi)
    i0, j0 = (i0 // step_r) * step_r, (j0 // step_b) * step_b
    i1 = min(-(-i1 // step_r) * step_r, (ping.pw.shape[0] // step_r) * step_r)
    j1 = min(-(-j1 // step_b) * step_b, (ping.pw.shape[1] // step_b) * step_b)
    return i0, i1, j0, j1


def _pose_stage(frame: SonarFrame, model: TargetModel, rot: F64, t: F64,
                tilt_deg: float | None, size_m: float, relative: bool = True
                ) -> _PoseStage | None:
    """The detector's fine stage (cells of ~2 cm x half a beam) around the footprint
    predicted for a plate at ``(rot, t)``, with smooth window edges, or None when the
    plate does not echo in the fan.

    The footprint is where the model's echo at ``(rot, t)`` exceeds
    :data:`_FOOTPRINT_FRAC` of its peak, its range and bearing edges interpolated
    between cells; the cells weigh 1 up to the detector's margins beyond it (12 cm, 2.5
    beam widths) and fall to 0 by a raised cosine (:data:`_RAMP_R_M`,
    :data:`_RAMP_B_BW`). The cells lie on the frame's fixed lattice and the window holds
    every cell of non-zero weight plus the model's blur reach, so the stage's cost is a
    continuous function of ``(rot, t)``: the detector's integer window (its edges where
    a coarse cell crosses 2 % of the peak) made the refinement jump under a change of
    the poses by 1e-7 (``docs/calibration.md``, Known limits). ``relative``: the
    residuals weighted by the model's predicted power there
    (:meth:`_PoseStage.set_relative`)."""
    ping = _sc._prepare(frame, tilt_deg)
    if ping.pw.shape[0] < 16 or ping.pw.shape[1] < 16:
        return None
    _blobs, bg = _sc._rough_blobs(ping, size_m, 1)
    step_r = max(1, int(round(0.02 / ping.dr)))
    step_b = max(1, int(round(0.5 * ping.bw / ping.db)))
    # the plate's polar extent (the footprint lies within it, blurred by the beam and
    # the pulse): its corners' bearings and ranges, its nearest point's range
    bu, bv = model.breaks_u, model.breaks_v_top_down
    us, vs = np.array([bu[0], bu[-1]]), np.array([bv[-1], bv[0]])
    pts = np.array([t + u * rot[:, 0] + v * rot[:, 1] for u in us for v in vs])
    brg = np.arctan2(pts[:, 0], pts[:, 1])
    rel = -t
    uc = float(np.clip(rel @ rot[:, 0], us[0], us[1]))
    vc = float(np.clip(rel @ rot[:, 1], vs[0], vs[1]))
    r_near = float(np.linalg.norm(t + uc * rot[:, 0] + vc * rot[:, 1]))
    r_far = float(np.max(np.linalg.norm(pts, axis=1)))
    pad_r = _MARGIN_R_M + _RAMP_R_M + 0.1
    pad_b = (_MARGIN_B_BW + _RAMP_B_BW + 3.0) * ping.bw
    win = _lattice_window(ping, r_near - pad_r, r_far + pad_r, float(brg.min()) - pad_b,
                          float(brg.max()) + pad_b, step_r, step_b)
    if (win[1] - win[0]) < 8 * step_r or (win[3] - win[2]) < 8 * step_b:
        return None
    big = _sc._stage(ping, model, bg, win, step_r, step_b, 0.01, 2)
    big.__class__ = _PoseStage
    assert isinstance(big, _PoseStage)
    big.rows = _rows(rot, t, np.zeros((1, 6)))
    s_map, w_map = big.maps_batch(np.zeros((1, 4)))
    m = s_map[0] + w_map[0]
    peak = float(m.max())
    if not peak > 0:
        return None
    m = m / peak
    er = _crossings(big.r_mid, m.max(axis=1), _FOOTPRINT_FRAC)
    eb = _crossings(big.theta, m.max(axis=0), _FOOTPRINT_FRAC)
    if er is None or eb is None:
        return None
    wr = _taper(big.r_mid, er[0], er[1], _MARGIN_R_M, _RAMP_R_M)
    wb = _taper(big.theta, eb[0], eb[1], _MARGIN_B_BW * ping.bw, _RAMP_B_BW * ping.bw)
    rows, cols = np.nonzero(wr > 0)[0], np.nonzero(wb > 0)[0]
    # the cells of non-zero weight and the blur's reach around them (the model's maps
    # are blurred with zeros outside the window)
    hr = int(math.ceil(3 * max(0.3, big.sig_r)))
    hb = int(math.ceil(3 * max(0.3, big.sig_b)))
    a, b = max(0, int(rows[0]) - hr), min(big.nr, int(rows[-1]) + 1 + hr)
    c, d = max(0, int(cols[0]) - hb), min(big.nb, int(cols[-1]) + 1 + hb)
    if b - a < 8 or d - c < 8:
        return None
    i0, j0 = win[0], win[2]
    fine = (i0 + a * step_r, i0 + b * step_r, j0 + c * step_b, j0 + d * step_b)
    st = _sc._stage(ping, model, bg, fine, step_r, step_b, 0.01, 2)
    st.__class__ = _PoseStage
    assert isinstance(st, _PoseStage)
    st.set_taper(np.outer(wr[a:b], wb[c:d]))
    if relative:
        st.rows = _rows(rot, t, np.zeros((1, 6)))
        _lv, pw = st.levels_batch(np.zeros((1, 4)))
        st.set_relative(pw[0])
    return st


def _central_deltas(base: F64, idx: NDArray[np.intp]) -> F64:
    """Corrections ``(1 + 2 n, 6)``: ``base``, then ``base`` stepped by ``+_STEPS_C`` and
    by ``-_STEPS_C`` in each component of ``idx``."""
    n = idx.size
    dd = np.repeat(np.asarray(base, np.float64)[None], 1 + 2 * n, axis=0)
    dd[1 + np.arange(n), idx] += _STEPS_C[idx]
    dd[1 + n + np.arange(n), idx] -= _STEPS_C[idx]
    return dd


def _central_jac(r: F64, idx: NDArray[np.intp]) -> F64:
    """``(N, n)`` central-difference Jacobian from residuals at :func:`_central_deltas`."""
    n = idx.size
    return np.asarray(((r[1:1 + n] - r[1 + n:1 + 2 * n]) / (2.0 * _STEPS_C[idx][:, None])).T,
                      np.float64)


def _sandwich_terms(stages: Sequence[_PoseStage], res: Sequence[F64]) -> tuple[F64, F64]:
    """``(Σ J_kᵀ J_k, Σ meat_k)`` over the pings: each ping's central-difference Jacobian
    from its residuals ``res[k]`` at :func:`_central_deltas` of all six components, the
    meat with its speckle correlation (:func:`~sonoptic.calibration.sonar_corners._hac`,
    lags 2 x 3 cells as the detector)."""
    hm = np.zeros((6, 6))
    mid = np.zeros((6, 6))
    six = np.arange(6)
    for st, r in zip(stages, res, strict=True):
        jk = _central_jac(r, six)
        hm += jk.T @ jk
        mid += _sc._hac(jk, r[0], (st.nr, st.nb), (2, 3))
    return hm, mid


def fit_footprint_correction(
    frames: Sequence[SonarFrame],
    poses: Sequence[tuple[F64, F64]],
    *,
    phantom: Phantom | TargetModel | None = None,
    tilt_deg: float | None = None,
    free: Sequence[bool] = DEFAULT_FREE,
    max_nfev: int = 100,
    scan_m: float = 0.08,
    speckle_weights: bool = True,
    yaw_sigma_rad: float | None = None,
    yaw_ratio: float = 5.0,
    recentre: int = 0,
    relative: bool = True,
) -> FootprintCorrection:
    """Fit a rigid correction of the sonar-frame plate poses to the pings' footprints.

    Parameters
    ----------
    frames : sequence of SonarFrame
        One raw ping per view.
    poses : sequence of (rotation (3, 3), translation (3,))
        Each view's plate pose in the sonar frame (target -> sonar, the target's plane
        ``z = 0`` with its centre at the origin), as the cameras and the current camera
        -> sonar transform give it.
    phantom : Phantom or TargetModel, optional
        The target (default: the simulator's default phantom).
    tilt_deg : float, optional
        Sonar tilt, as for :func:`~sonoptic.calibration.sonar_corners.detect_sonar_corners`
        (only the echo windows depend on it here: the plate's orientation is given).
    free : sequence of 6 bool
        Which of ``(rx, ry, rz, tx, ty, tz)`` to fit (default :data:`DEFAULT_FREE`).
    max_nfev : int
        Residual evaluations of each least-squares solve (a rejected trial step costs
        one; the 28 article pings' fits take 23-36 at the solve's tight tolerances).
    scan_m : float
        Half-width of the initial scan of ``tz`` (steps of 2 cm).
    speckle_weights : bool
        Weight each ping's residuals (already over its noise level) down by its speckle
        correlation's inflation of the translation's variance (mean over tx, ty, tz of
        the speckle-correlated over the independent-noise variance, at least 1), so that
        pings count by their effective information; otherwise by their noise level only.
    yaw_sigma_rad, yaw_ratio : float
        The current transform's standard deviation of the rotation about the sonar's z
        axis: when it exceeds ``yaw_ratio`` times the footprints' own (their sandwich
        at the start, times :data:`INFLATION`), that rotation is fitted too (``free``
        gains ``rz``). The footprints' yaw is about as uncertain as a good solve's
        (0.08-0.09 deg on the 28 article poses), so only a weak solve gains. None:
        ``free`` as given.
    recentre : int
        Up to this many refits with the footprint windows, cells and weights rebuilt
        at the corrected poses (stopping when a refit moves the plates by < 1 mm and
        the rotation by < 0.005 deg; with ``relative`` the first refit always runs);
        the result is the composed correction, its covariance the last fit's plus the
        scatter of all the fits' results (:attr:`FootprintCorrection.stage_covariance`;
        with ``relative`` it holds the change from the first fit's constant weights to
        the power weights too, a conservative share), its lever the last fit's. Each
        ping's stage (its smooth window around the predicted footprint, noise and
        speckle weights, with ``relative`` the power weights) is built at the fit's
        starting poses, which anchors one fit to its start; the re-centred fits end at
        the poses whose own stages they would refit to themselves (an iteratively
        reweighted fit). Every stage is a continuous function of its poses (smooth
        window edges on the frame's fixed cell lattice, central differences over
        ~1 mm, a tight solve), and so is each fit; the re-centring's stop is a
        threshold, but a refit that would stop it moves the result by < 1 mm: plate
        poses 1e-7 m apart give the same correction to 0.01-0.05 mm on the 28 article
        pings (1.5 / 3.1 mm in tx / tz on seed 0 before).
    relative : bool
        In the re-centred fits (whose reference is a fitted pose), weight each cell's
        residual by the model's predicted power there to the power
        ``-_VARIANCE_EXPONENT / 2`` (:meth:`_PoseStage.set_relative`): the amplitude
        residuals' variance grows with the echo's power (speckle, and the model's
        mismatch at the brightest echoes), and weighting by it shrinks the translation's
        and the yaw's speckle-correlated sandwich (the honest sigma of any weighting) by
        6-15 % on the article poses. The first fit keeps constant weights (its
        reference, the given poses, may be centimetres off).

    Returns
    -------
    FootprintCorrection
        ``cost_start`` and ``cost`` are the first fit's (before and after).

    Raises
    ------
    CalibrationError
        Different numbers of frames and poses, a malformed pose, no free parameter, or
        fewer than 3 pings whose predicted plate lies in the fan.

    References
    ----------
    .. [1] W. K. Newey, K. D. West, Econometrica 55, 1987.
    """
    from scipy.spatial.transform import Rotation

    corr = _fit_once(frames, poses, phantom=phantom, tilt_deg=tilt_deg, free=free,
                     max_nfev=max_nfev, scan_m=scan_m, speckle_weights=speckle_weights,
                     yaw_sigma_rad=yaw_sigma_rad, yaw_ratio=yaw_ratio, relative=False)
    q_tot = Rotation.from_rotvec(corr.params[:3]).as_matrix()
    t_tot = corr.params[3:].copy()
    n_eval = corr.n_eval
    last = corr
    trace = [corr.params.copy()]
    for k in range(max(0, int(recentre))):
        step_t = float(np.linalg.norm(last.params[3:]))
        step_r = float(np.linalg.norm(last.params[:3]))
        # with ``relative`` the first re-centred fit always runs: it is the first with
        # the power weights, so stopping before it would switch the estimator by
        # whether the constant-weight fit moved less than the threshold
        if (k > 0 or not relative) and step_t < 1e-3 and step_r < math.radians(0.005):
            break
        moved = [(q_tot @ np.asarray(r, np.float64),
                  q_tot @ np.asarray(t, np.float64).reshape(-1) + t_tot) for r, t in poses]
        last = _fit_once(frames, moved, phantom=phantom, tilt_deg=tilt_deg,
                         free=[bool(f) for f in corr.free],
                         max_nfev=max_nfev, scan_m=scan_m, speckle_weights=speckle_weights,
                         relative=relative)
        q2 = Rotation.from_rotvec(last.params[:3]).as_matrix()
        q_tot = q2 @ q_tot
        t_tot = q2 @ t_tot + last.params[3:]
        n_eval += last.n_eval
        step = np.r_[Rotation.from_matrix(q_tot).as_rotvec(), t_tot]
        step[:3][~corr.free[:3]] = 0.0
        trace.append(step)
    if last is corr:
        return corr
    params = trace[-1]
    out = FootprintCorrection(params, corr.free, last.covariance, last.lever, last.n_pings,
                              corr.cost_start, corr.cost, n_eval, last.converged,
                              last.hessian, last.meat, np.array(trace))
    # the stages' share: the scatter of the re-centred fits' results beside the last
    # fit's sandwich (see stage_covariance)
    out.covariance = out.covariance + out.stage_covariance
    return out


def _fit_once(
    frames: Sequence[SonarFrame],
    poses: Sequence[tuple[F64, F64]],
    *,
    phantom: Phantom | TargetModel | None = None,
    tilt_deg: float | None = None,
    free: Sequence[bool] = DEFAULT_FREE,
    max_nfev: int = 100,
    scan_m: float = 0.08,
    speckle_weights: bool = True,
    yaw_sigma_rad: float | None = None,
    yaw_ratio: float = 5.0,
    relative: bool = True,
) -> FootprintCorrection:
    """One fit of :func:`fit_footprint_correction` (its parameters but ``recentre``):
    every ping's stage -- window, cells, noise and speckle weights -- built at ``poses``."""
    from scipy.optimize import least_squares

    if len(frames) != len(poses):
        raise CalibrationError(f"frames and poses: expected the same number, got "
                               f"{len(frames)} and {len(poses)}")
    fr = np.asarray(free, bool).reshape(-1)
    if fr.size != 6 or not fr.any():
        raise CalibrationError(f"free: expected 6 flags with at least one set, got {free!r}")
    model = _sc._as_model(phantom)
    size_m = float(model.breaks_u[-1] - model.breaks_u[0])
    # OpenCV on one thread while the fit runs (its blurs and filters on the small
    # stages): beside another process of the same kind, the first fit of the 27 pings
    # of article seed 6 ended 1.5 mm / 0.006 deg from the same fit on an idle machine
    # (the re-centred chain 1 cm away, at a variance exponent of 1.25); with one
    # thread it ended at the same place under the same load
    with one_blas_thread(), one_cv2_thread():
        stages: list[tuple[_PoseStage, F64, F64, float]] = []
        for k, (frame, pose) in enumerate(zip(frames, poses, strict=True)):
            if not isinstance(frame, SonarFrame):
                raise CalibrationError(f"frames[{k}]: expected a SonarFrame, got "
                                       f"{type(frame).__name__}")
            rot = np.asarray(pose[0], np.float64)
            t = np.asarray(pose[1], np.float64).reshape(-1)
            if rot.shape != (3, 3) or t.shape != (3,) or not (
                    np.all(np.isfinite(rot)) and np.all(np.isfinite(t))):
                raise CalibrationError(f"poses[{k}]: expected a finite (3, 3) rotation and "
                                       f"a (3,) translation, got shapes {rot.shape}, {t.shape}")
            st = _pose_stage(frame, model, rot, t, tilt_deg, size_m, relative)
            if st is None:
                continue
            e = st.resid_rows(_rows(rot, t, np.zeros((1, 6))))[0]
            s2 = float(e @ e) / max(1.0, st.n_eff - 8)
            if s2 <= 0:
                continue
            w = 1.0 / math.sqrt(s2)
            if speckle_weights:
                # the ping's speckle correlation: how much its residuals' correlation
                # inflates the variance of the translation against independent noise
                tr3 = np.arange(3, 6)
                r4 = st.resid_rows(_rows(rot, t, _central_deltas(np.zeros(6), tr3)))
                jk = _central_jac(r4, tr3)
                hk = np.diag(jk.T @ jk) * s2
                mk = np.diag(_sc._hac(jk, r4[0], (st.nr, st.nb), (2, 3)))
                ok = hk > 0
                if ok.any():
                    w /= math.sqrt(max(1.0, float(np.mean(mk[ok] / hk[ok]))))
            stages.append((st, rot, t, w))
        if len(stages) < 3:
            raise CalibrationError(f"footprint correction: only {len(stages)} of "
                                   f"{len(frames)} pings have the predicted plate in the fan "
                                   "(need 3)")
        n_eval = 0

        def many(deltas: F64) -> list[F64]:
            """Weighted residuals ``(m, N_k)`` of every ping for corrections (m, 6)."""
            nonlocal n_eval
            n_eval += deltas.shape[0]
            return [w * st.resid_rows(_rows(rot, t, deltas)) for st, rot, t, w in stages]

        def full(theta: F64) -> F64:
            d = np.zeros(6)
            d[fr] = theta
            return d

        # initial scan of tz (all pings at once, one batch per ping)
        deltas = np.zeros((int(round(2 * scan_m / 0.02)) + 1, 6))
        deltas[:, 5] = np.linspace(-scan_m, scan_m, deltas.shape[0])
        costs = sum(np.sum(r ** 2, axis=1) for r in many(deltas))
        cost0 = 0.5 * float(costs[deltas.shape[0] // 2])
        z0 = float(deltas[int(np.argmin(costs)), 5]) if fr[5] else 0.0
        if yaw_sigma_rad is not None and not fr[2]:
            # fit the rotation about the sonar's z axis too when the footprints hold it
            # clearly better than the given sigma (sandwich at the scan's best start)
            base0 = np.zeros(6)
            base0[5] = z0
            d0 = _central_deltas(base0, np.arange(6))
            with_rz = fr.copy()
            with_rz[2] = True
            hm0, mid0 = _sandwich_terms([q[0] for q in stages], many(d0))
            h0 = np.linalg.pinv(hm0[np.ix_(with_rz, with_rz)])
            u = int(np.sum(with_rz[:2]))  # rz's place among the free parameters
            var_rz = float((h0 @ mid0[np.ix_(with_rz, with_rz)] @ h0)[u, u]) * INFLATION ** 2
            if yaw_sigma_rad > yaw_ratio * math.sqrt(max(var_rz, 0.0)):
                fr = with_rz
        theta0 = np.zeros(int(fr.sum()))
        if fr[5]:
            theta0[int(fr[:5].sum())] = z0
        idx_free = np.nonzero(fr)[0]
        h_free = _STEPS_C[idx_free]

        def fun(theta: F64) -> F64:
            # the residuals alone: a step the trust region rejects costs one evaluation
            base = full(np.asarray(theta, np.float64))
            return np.concatenate([r[0] for r in many(base[None])])

        def jac(theta: F64) -> F64:
            n = idx_free.size
            res = many(_central_deltas(full(np.asarray(theta, np.float64)), idx_free)[1:])
            return np.concatenate([((r[:n] - r[n:]) / (2.0 * h_free[:, None])).T for r in res])

        sol = least_squares(fun, theta0, jac, method="trf",
                            x_scale=np.where(np.nonzero(fr)[0] < 3, 1e-3, 1e-2),
                            max_nfev=max_nfev, ftol=_FTOL, xtol=_XTOL, gtol=_GTOL)
        theta = np.asarray(sol.x, np.float64)
        d_hat = full(theta)
        # sandwich at the solution, all six columns (held ones for the lever)
        res = many(_central_deltas(d_hat, np.arange(6)))
        hm, mid = _sandwich_terms([q[0] for q in stages], res)
        cost = 0.5 * float(sum(float(r[0] @ r[0]) for r in res))
    hi = np.linalg.pinv(hm[np.ix_(fr, fr)])
    cov = hi @ mid[np.ix_(fr, fr)] @ hi * INFLATION ** 2
    lever = -hi @ hm[np.ix_(fr, ~fr)]
    return FootprintCorrection(d_hat, fr, 0.5 * (cov + cov.T), lever, len(stages), cost0, cost,
                               n_eval, bool(sol.status > 0), hm, mid)
