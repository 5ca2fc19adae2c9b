"""The phantom's lighting field in one view, and the known lit-step terms of its edges.

A light falling off across the phantom (the rig's lights: cone, ``1 / d**2``; the water's
attenuation along a rotated plate) multiplies the scene *before* the forward-scatter blur.
Across an edge at ``s0`` between cells whose (direct + veil) levels change along the
profile by ``g_l`` and ``g_r`` per pixel, the blurred profile is exactly::

    A + (B - A) Phi(z) + g_l s + (g_r - g_l) sigma (z Phi(z) + phi(z)),  z = (s - s0) / sigma

(the convolution of a piecewise-linear profile with a Gaussian; an additive veil ramp is
part of both ``g``'s and cancels from their difference). A constant-level step fitted to
it is biased: the ``phi`` part of the last term moves the edge by about
``-(g_r - g_l) sigma**2 / (B - A)`` (window-independent; what is left after
flat-fielding) and the slopes add a window-dependent part. This module fits
ONE field per view, shared by every edge, from the interiors of all plates seen through
the homography (known albedos, :func:`fit_light_field`), and turns it into the two terms
above with known coefficients for every edge profile (:meth:`LightField.nuisance`); the
profile fits subtract them from the sampled colours and keep their constant-level model.

Model per channel ``c`` (plane coordinates ``p`` of the phantom, metres)::

    opaque plate / frame of albedo rho:  I_c = rho_c (G_c + H_c . p) + v_c + m_c . p
    transparent plate (the water behind): I_c = t_c + t'_c . p
    water around the frame (_WATER_FIELD): I_c = w_c + w'_c . p

(``G + H . p``: the light falling on the phantom times the attenuation; ``v + m . p``:
the veil.) Linear least squares on a grid of points inside every plate, each well inside
its cell (a plate's central ``2 * reach``). A profile crossing a cell without a field
(by default the water around the frame: what lies behind the phantom need not be
smooth) or without an edge's change of colour keeps its plain fit.

References
----------
.. [1] D. Akkaynak, T. Treibitz, "A Revised Underwater Image Formation Model", CVPR 2018.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.special import ndtr

from sonoptic.calibration.model import CalibrationError
from sonoptic.calibration.phantom import WATER, TargetModel

__all__ = ["LightField", "fit_light_field"]

F64 = NDArray[np.float64]
F32 = NDArray[np.float32]

#: Half-width of the sampled part of a plate, in plates about its centre (0.2: the
#: samples stay 0.3 plate = 3-4 blurs from the edges in harbour water at 4.5-6 m).
_REACH = 0.2
#: Sample points per plate side.
_PER_SIDE = 5
#: Fit a field of the water around the frame too (False: its edge with the frame is
#: given no jump of the slopes; what lies behind the phantom need not be smooth).
_WATER_FIELD = False
#: A profile is corrected only where its colours change across the window by at least
#: this many times the lit-step terms' own change (see :meth:`LightField.nuisance`).
_MIN_CONTRAST_RATIO = 3.0
#: Fewest opaque-plate samples inside the image for a field.
_MIN_SAMPLES = 40
#: Largest standard error of a cell code's level gradient, as a fraction of its level per
#: plate, for the code to be given a field: the frame (never sampled) and a plate code
#: seen too little get their gradient through their albedo from the plates seen, which
#: a view of only some plates (two of them of similar albedo in a channel) extrapolates
#: far; such a code keeps the plain fit.
_MAX_GRAD_SE = 0.1


@dataclass
class LightField:
    """Level gradients of the phantom's cells in one view (see the module notes).

    ``grad[code]`` is the (2, 3) plane gradient (d/du, d/dv; per channel) of the observed
    linear level inside cells of that code, in intensity per metre; ``hom`` maps plane
    coordinates to the pixels of the image it was fitted on; ``rms`` is the fit's residual
    RMS (linear intensity). The frame (``F``) is never sampled (it is too narrow): its
    gradient is the opaque plates' field at its albedo. A code whose gradient the samples
    do not determine well (``_MAX_GRAD_SE``) has no entry.
    """

    hom: F64
    grad: dict[str, F64]
    rms: float  # residual RMS of the fit (linear intensity)

    def _plane(self, px: F64) -> F64:
        hi = np.linalg.inv(self.hom)
        q = px @ hi[:, :2].T + hi[:, 2]
        return np.asarray(q[:, :2] / q[:, 2:3], dtype=np.float64)

    def cell_index(self, model: TargetModel, px: F64) -> tuple[NDArray[np.int64],
                                                               NDArray[np.int64]]:
        """Row and column of :attr:`TargetModel.cells` (plates, ``F`` frame, ``~`` water)
        at every pixel of ``px``."""
        p = self._plane(px)
        cells = model.cells
        j = np.clip(np.searchsorted(model.breaks_u, p[:, 0]), 0, cells.shape[1] - 1)
        i = np.clip(np.searchsorted(-model.breaks_v_top_down, -p[:, 1]), 0,
                    cells.shape[0] - 1)
        return i, j

    def cell_codes(self, model: TargetModel, px: F64) -> list[str]:
        """The cell code (plate, ``F`` frame, ``~`` water) at every pixel of ``px``."""
        i, j = self.cell_index(model, px)
        return [str(c) for c in model.cells[i, j]]

    def _cell_grad(self, model: TargetModel) -> F64:
        """The (rows, cols, 2, 3) table of :attr:`grad` over the model's cells (NaN where
        a cell has no field)."""
        cells = model.cells
        out = np.full((*cells.shape, 2, 3), np.nan)
        for code, gr in self.grad.items():
            out[cells == code] = gr
        return out

    def nuisance(self, model: TargetModel, centre: F64, normal: F64, edges: F64,
                 sigma: float, lo: F64, hi: F64) -> Callable[[F64, F64], F64]:
        """The lit-step terms of edge profiles with known coefficients.

        Parameters
        ----------
        model : TargetModel
            The target.
        centre, normal : ndarray (N, 2)
            The profiles' centres and unit normals (pixels of the fitted image).
        edges : ndarray (N, K)
            The offsets along ``normal`` of the edges each profile holds (NaN: none).
        sigma : float
            The edge blur (px).
        lo, hi : ndarray (N,)
            The profiles' windows along ``normal`` (px).

        Returns
        -------
        callable
            ``f(s, col)`` with ``s`` the sample offsets ((S,) or (N, S)) and ``col`` the
            sampled colours (N, S, 3): the colours less ``g_0 s + sum_k (g_{k+1} - g_k)
            sigma (z_k Phi(z_k) + phi(z_k))`` per channel, ``g`` the level slopes (per
            pixel along ``normal``) of the cells between the edges. A profile whose
            colours change across its window by less than ``_MIN_CONTRAST_RATIO`` times
            the lit-step terms' own change is left as it is (a covered or clipped, flat
            stretch: the terms alone would make an edge of it).
        """
        n = centre.shape[0]
        e = np.sort(np.where(np.isfinite(edges), edges, np.inf), axis=1)   # (N, K) asc.
        k_e = e.shape[1]
        fin = np.isfinite(e)
        # a point inside every interval: left of the first edge, between edges, right
        lo_pt = np.where(fin[:, 0], e[:, 0], 0.0) - 3.0
        mids = [lo_pt]
        last = np.where(fin[:, 0], e[:, 0], 0.0)
        for k in range(1, k_e):
            mids.append(np.where(fin[:, k], 0.5 * (last + np.where(fin[:, k], e[:, k], 0.0)),
                                 np.nan))
            last = np.where(fin[:, k], e[:, k], last)
        mids.append(last + 3.0)
        m = np.stack(mids, axis=1)                                         # (N, K+1)
        # the plane direction of one pixel along the normal at each profile
        pa = self._plane(centre - 0.5 * normal)
        pb = self._plane(centre + 0.5 * normal)
        dpn = pb - pa                                                      # (N, 2)
        table = self._cell_grad(model)
        ci, cj = self.cell_index(model, (centre[:, None, :] + np.nan_to_num(m)[:, :, None]
                                         * normal[:, None, :]).reshape(-1, 2))
        # (N, K+1, 3): each interval's cell gradient along the normal
        g = np.einsum("nd,nkdc->nkc", dpn, table[ci, cj].reshape(n, k_e + 1, 2, 3))
        g[~np.isfinite(m)] = np.nan
        # an interval without an edge after it carries its predecessor's slope; a
        # profile crossing a cell without a field (the water when not fitted, a plate
        # too little seen) keeps its plain fit (no terms)
        for k in range(1, k_e + 1):
            miss = ~np.isfinite(m[:, k])
            g[miss, k] = g[miss, k - 1]
        g[~np.all(np.isfinite(g), axis=(1, 2))] = 0.0
        jumps = np.diff(g, axis=1)                                         # (N, K, 3)
        e0 = np.where(fin, e, 0.0)
        sg = float(sigma)

        def f(s: F64, col: F64) -> F64:
            s2 = np.broadcast_to(s if s.ndim == 2 else s[None, :], (n, s.shape[-1]))
            lit = np.zeros((n, s2.shape[1], 3))
            for k in range(k_e):
                z = (s2 - e0[:, k:k + 1]) / sg
                psi = z * ndtr(z) + np.exp(-0.5 * z * z) / math.sqrt(2 * math.pi)
                lit += (sg * psi)[:, :, None] * jumps[:, None, k, :]
            out = lit + s2[:, :, None] * g[:, None, 0, :]
            # the colours' change across the window against the terms' (its last 3 px
            # on either side)
            w_lo = ((s2 >= lo[:, None]) & (s2 <= lo[:, None] + 3.0)).astype(np.float64)
            w_hi = ((s2 <= hi[:, None]) & (s2 >= hi[:, None] - 3.0)).astype(np.float64)
            w_lo /= np.maximum(w_lo.sum(axis=1, keepdims=True), 1.0)
            w_hi /= np.maximum(w_hi.sum(axis=1, keepdims=True), 1.0)
            dw = (w_hi - w_lo)[:, :, None]
            seen = np.linalg.norm((col * dw).sum(axis=1), axis=1)
            own = np.linalg.norm((lit * dw).sum(axis=1), axis=1)
            use = seen >= _MIN_CONTRAST_RATIO * own
            return np.asarray(col - out * use[:, None, None], dtype=np.float64)

        return f


@lru_cache(maxsize=8)
def _grid_points(model: TargetModel, reach: float, per_side: int
                 ) -> tuple[F64, NDArray[np.str_]]:
    """Plane points inside every plate (``per_side`` x ``per_side`` over +-``reach``
    plate about its centre) and just outside the frame (water), with their cell codes."""
    ph = model.phantom
    rows, cols = ph.shape
    bu, bv = model.breaks_u, model.breaks_v_top_down
    t = np.linspace(-reach, reach, per_side) * ph.plate_size_m
    d = np.stack(np.meshgrid(t, t), axis=-1).reshape(-1, 2)
    pts, codes = [], []
    for r in range(rows):
        for c in range(cols):
            ctr = np.array([(bu[c + 1] + bu[c + 2]) / 2, (bv[r + 1] + bv[r + 2]) / 2])
            pts.append(ctr + d)
            codes += [ph.layout[r][c]] * d.shape[0]
    # water: a ring half a plate wide, from half a plate outside the frame
    half = ph.frame_size_m / 2
    out_d = half + ph.plate_size_m * np.array([0.5, 0.75, 1.0])
    lin = np.linspace(-half, half, 7)
    for o in out_d:
        for a in lin:
            for p in ((a, o), (a, -o), (o, a), (-o, a)):
                pts.append(np.array([p]))
                codes.append(WATER)
    out = np.concatenate(pts)
    out.setflags(write=False)
    code_a = np.array(codes)
    code_a.setflags(write=False)  # shared by the detection threads (lru_cache)
    return out, code_a


def fit_light_field(model: TargetModel, img: F32, hom: F64, *, reach: float = _REACH,
                    per_side: int = _PER_SIDE) -> LightField | None:
    """Fit the view's lighting and veil fields (see the module notes).

    Parameters
    ----------
    model : TargetModel
        The target (its albedos are those of the phantom description).
    img : ndarray (H, W, 3) float32
        The linear image.
    hom : ndarray (3, 3)
        Plane (metres) to pixels of ``img``.
    reach, per_side : float, int
        The sampled part of each plate (+-``reach`` plate about its centre) and the
        samples per plate side.

    Returns
    -------
    LightField or None
        None when fewer than ``_MIN_SAMPLES`` opaque-plate samples fall inside the image.

    Raises
    ------
    CalibrationError
        ``img`` is not an RGB image or ``hom`` not an invertible homography.
    """
    if img.ndim != 3 or img.shape[2] != 3:
        raise CalibrationError(f"img: expected a linear RGB image (H, W, 3), got shape "
                               f"{img.shape}")
    hom = np.asarray(hom, np.float64)
    if hom.shape != (3, 3) or not np.all(np.isfinite(hom)) or abs(
            float(np.linalg.det(hom))) < 1e-12:
        raise CalibrationError(f"hom: expected a finite, invertible (3, 3) homography, "
                               f"got {hom.tolist()!r}")
    ph = model.phantom
    pts, code_a = _grid_points(model, reach, per_side)
    h_img, w_img = img.shape[:2]
    q = pts @ hom[:, :2].T + hom[:, 2]
    px = q[:, :2] / q[:, 2:3]
    inside = ((q[:, 2] > 0) & (px[:, 0] >= 1) & (px[:, 1] >= 1) & (px[:, 0] <= w_img - 2)
              & (px[:, 1] <= h_img - 2))
    trans = {m.code for m in ph.materials if m.transmittance > 0.5}
    albedo = {m.code: np.asarray(m.albedo_rgb, np.float64) for m in ph.materials}
    albedo["F"] = np.asarray(ph.frame_albedo_rgb, np.float64)
    opaque = inside & ~np.isin(code_a, [*trans, WATER])
    if int(opaque.sum()) < _MIN_SAMPLES:
        return None
    groups = [c for c in sorted(trans) if int((inside & (code_a == c)).sum()) >= 6]
    if _WATER_FIELD and int((inside & (code_a == WATER)).sum()) >= 12:
        groups.append(WATER)
    keep = opaque | np.isin(code_a, groups)
    pk, ck = pts[keep], code_a[keep]
    m32 = np.ascontiguousarray(px[keep].astype(np.float32).reshape(-1, 1, 2))
    col = np.asarray(cv2.remap(img, m32, None, cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REPLICATE), np.float64).reshape(-1, 3)
    n = pk.shape[0]
    op = ~np.isin(ck, groups)
    rho = np.zeros((n, 3))
    rho[op] = np.array([albedo[c] for c in ck[op]])
    n_col = 6 + 3 * len(groups)
    res = np.zeros((n, 3))
    coefs = np.zeros((n_col, 3))
    covs = np.zeros((3, n_col, n_col))
    null: list[F64] = []
    for ch in range(3):
        x = np.zeros((n, n_col))
        x[op, 0] = rho[op, ch]
        x[op, 1] = rho[op, ch] * pk[op, 0]
        x[op, 2] = rho[op, ch] * pk[op, 1]
        x[op, 3] = 1.0
        x[op, 4] = pk[op, 0]
        x[op, 5] = pk[op, 1]
        for gi, gc in enumerate(groups):
            sel = ck == gc
            x[sel, 6 + 3 * gi] = 1.0
            x[sel, 7 + 3 * gi] = pk[sel, 0]
            x[sel, 8 + 3 * gi] = pk[sel, 1]
        coef, _r, rank, _sv = np.linalg.lstsq(x, col[:, ch], rcond=None)
        coefs[:, ch] = coef
        res[:, ch] = col[:, ch] - x @ coef
        # the coefficients' covariance (residual variance) and the directions the
        # samples do not determine (all seen plates of one albedo in this channel)
        xtx = x.T @ x
        ev, vec = np.linalg.eigh(xtx)
        small = ev <= 1e-10 * max(float(ev[-1]), 1e-300)
        null.append(vec[:, small])
        s2 = float(np.sum(res[:, ch] ** 2)) / max(n - int(rank), 1)
        covs[ch] = s2 * np.linalg.pinv(xtx, rcond=1e-10, hermitian=True)
    plate_m = float(ph.plate_size_m)

    def reliable(ch: int, w_u: F64, w_v: F64, level: float) -> bool:
        # determined by the samples (not in the null space) and to within
        # _MAX_GRAD_SE of the level per plate (an albedo far outside the seen ones
        # extrapolates the field)
        for w in (w_u, w_v):
            if null[ch].size and float(np.linalg.norm(null[ch].T @ w)) > 1e-6 * float(
                    np.linalg.norm(w)):
                return False
            se = math.sqrt(max(float(w @ covs[ch] @ w), 0.0))
            if not se * plate_m <= _MAX_GRAD_SE * max(abs(level), 1e-3):
                return False
        return True

    grad: dict[str, F64] = {}
    for code, a in albedo.items():
        if code in trans:
            continue
        ok = True
        for ch in range(3):
            w_u, w_v = np.zeros(n_col), np.zeros(n_col)
            w_u[1], w_u[4] = a[ch], 1.0
            w_v[2], w_v[5] = a[ch], 1.0
            ok &= reliable(ch, w_u, w_v, a[ch] * coefs[0, ch] + coefs[3, ch])
        if ok:
            grad[code] = np.stack([a * coefs[1] + coefs[4], a * coefs[2] + coefs[5]])
    for gi, gc in enumerate(groups):
        ok = True
        for ch in range(3):
            w_u, w_v = np.zeros(n_col), np.zeros(n_col)
            w_u[7 + 3 * gi] = 1.0
            w_v[8 + 3 * gi] = 1.0
            ok &= reliable(ch, w_u, w_v, coefs[6 + 3 * gi, ch])
        if ok:
            grad[gc] = np.stack([coefs[7 + 3 * gi], coefs[8 + 3 * gi]])
    return LightField(np.asarray(hom, np.float64), grad, float(np.sqrt(np.mean(res ** 2))))
