"""Calibrate a rig from phantom views: corners, intrinsics, the article's and the nonlinear method.

:func:`calibrate_dataset` runs the whole chain on a dataset folder laid out as
``sonoptic simulate`` writes it (see ``docs/calibration.md``) and returns a
:class:`CalibrationResult` (its :meth:`~CalibrationResult.to_json` is what
``sonoptic calibrate --json`` prints). :func:`calibrate_observations` does the same from
observations already in memory.

Nonlinear method
----------------
Unknowns: per camera the camera -> sonar transform ``(roll, pitch, yaw, tx, ty, tz)``
(angles as :meth:`~sonoptic.calibration.model.Extrinsics.rotation_deg`), per view the
phantom's pose in the sonar frame (rotation vector, translation). Residuals: every
camera corner's reprojection error over its sigma, every sonar corner's
``(Δbearing/σ_θ, Δrange/σ_r)`` and, as the elevation-aperture constraint, the excess of
``|elevation|`` over half the aperture (over 0.1°). Solved jointly over all views and
cameras with :func:`scipy.optimize.least_squares` (``soft_l1`` loss), then
observations beyond 5 sigma are dropped as outliers and the problem is solved again
with a plain quadratic loss; the covariance is ``s² (JᵀJ)⁻¹`` with ``s²`` the reduced
chi-square (so the sigmas follow the actual scatter). Initial values need no user
guess: the phantom poses come from ``solvePnP`` and the transforms from the article's
planar reading (sonar points at zero elevation, Kabsch).

Article method
--------------
Per view and camera the plane -> pixel homography (normalized DLT, the article's P1/P3
restricted to the target plane) and plane -> sonar Cartesian homography (P2), chained
as Eq. 8 to a pixel -> sonar ``(x, y)`` map stored in
:attr:`CameraCalibration.plane_homographies`; the rigid transform it implies is the
zero-elevation Kabsch fit.

References
----------
.. [1] "Underwater Optical-Sonar Image Fusion Systems", Sensors 22, 2022, Eq. 7-8.
.. [2] Z. Zhang, "A flexible new technique for camera calibration", IEEE TPAMI 22, 2000.
.. [3] W. Kabsch, "A solution for the best rotation to relate two sets of vectors", 1976.
"""

from __future__ import annotations

import datetime as _dt
import math
import os
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from sonoptic.calibration.io import to_plain
from sonoptic.calibration.model import (
    CAMERA_FROM_BODY,
    CalibrationError,
    CameraCalibration,
    CameraIntrinsics,
    Extrinsics,
    RigCalibration,
    SonarCalibration,
    euler_to_matrix,
)
from sonoptic.calibration.phantom import TargetModel
from sonoptic.sim.scene import Phantom

__all__ = ["CalibrationResult", "CameraView", "SonarView", "View", "calibrate_dataset",
           "calibrate_observations", "load_dataset_views"]

F64 = NDArray[np.float64]
METHODS = ("nonlinear", "article")
#: Parameters per camera in the joint problem: 6 extrinsic, then fx, fy, cx, cy, k1, k2, p1, p2.
_NP = 14
#: One-sigma prior of the principal point about the image centre, as a fraction of the
#: image size (planar views that turn about one axis only observe it weakly).
PRINCIPAL_POINT_PRIOR = 0.005
_INTR = (("fx", 0, 0), ("fy", 1, 1), ("cx", 0, 2), ("cy", 1, 2))
_DIST = (("k1", 0), ("k2", 1), ("p1", 2), ("p2", 3))


@dataclass
class CameraView:
    """Corners of one view in one camera."""

    ids: list[str]
    uv: F64
    sigma_px: F64
    expected: int | None = None  # corners visible (ground truth) or detectable


@dataclass
class SonarView:
    ids: list[str]
    bearing_rad: F64
    range_m: F64
    sigma_bearing_rad: F64
    sigma_range_m: F64


@dataclass
class View:
    index: int
    name: str
    cameras: dict[str, CameraView] = field(default_factory=dict)
    sonar: SonarView | None = None
    truth: dict[str, Any] | None = None


@dataclass
class CalibrationResult:
    """Outcome of a calibration: the rig calibration, per-view table and summary."""

    rig: RigCalibration
    views: list[dict[str, Any]]
    summary: dict[str, Any]

    def to_json(self) -> dict[str, Any]:
        """The object ``sonoptic calibrate --json`` prints."""
        return to_plain(self.summary)

    def table(self) -> str:
        """Per-view table (text)."""
        cams = sorted({c for v in self.views for c in v["cameras"]})
        head = f"{'view':>4} {'pose':<18}" + "".join(f" {c + ' n':>10} {'rms px':>7}"
                                                     for c in cams) + "  sonar n  rms deg  rms m"
        lines = [head]
        for v in self.views:
            row = f"{v['index']:>4} {v['name'][:18]:<18}"
            for c in cams:
                cv_ = v["cameras"].get(c, {"n": 0, "rms_px": math.nan})
                row += f" {cv_['n']:>10d} {cv_['rms_px']:>7.3f}"
            s = v["sonar"]
            row += f"  {s['n']:>7d} {s['rms_bearing_deg']:>8.3f} {s['rms_range_m']:>6.3f}"
            lines.append(row)
        return "\n".join(lines)


# --------------------------------------------------------------------------- loading
def _image(path: Path) -> NDArray[np.uint8]:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise CalibrationError(f"{path}: cannot read the image")
    return np.ascontiguousarray(img[..., ::-1])


def load_dataset_views(
    path: str | os.PathLike[str],
    *,
    points: str | os.PathLike[str] | None = None,
    detect: bool = True,
    progress: bool = False,
) -> tuple[list[View], dict[str, Any], Phantom, dict[str, tuple[int, int]]]:
    """Observations of every view of a dataset: ``(views, manifest, phantom, image sizes)``.

    Corners are detected automatically (``detect=True``); hand-picked ``points``
    replace the detections of every (frame, sensor) they cover.
    """
    from sonoptic.calibration.optical_corners import detect_optical_corners
    from sonoptic.calibration.points import read_points
    from sonoptic.calibration.sonar_corners import detect_sonar_corners
    from sonoptic.calibration.truth import load_manifest
    from sonoptic.sim.config import from_mapping

    manifest, root = load_manifest(path)
    frames = manifest.get("frames")
    if not isinstance(frames, list) or not frames:
        raise CalibrationError(f"{root / 'manifest.json'}: key 'frames': expected a non-empty "
                               "list of frames")
    scene = manifest.get("scene", {})
    phantom = from_mapping(Phantom, scene["phantom"]) if "phantom" in scene else Phantom()
    rig = scene.get("rig", {})
    cam_names = [c["name"] for c in rig.get("cameras", [])] or sorted(
        k for k in frames[0].get("files", {}) if not k.endswith(("_mask", "_labels"))
        and not k.startswith("sonar"))
    sonar_name = rig.get("sonar", {}).get("name", "sonar")
    picked = read_points(points, sonar_name=sonar_name) if points is not None else []
    known = set(cam_names) | {sonar_name}
    for pt in picked:
        if pt.sensor not in known:
            raise CalibrationError(f"{points}: frame {pt.frame}: unknown sensor {pt.sensor!r}; "
                                   f"the rig has {sorted(known)}")
    sonar_src = None
    if detect and manifest.get("sonar_file"):
        from sonoptic.io.native import open_npz

        sonar_src = open_npz(root / manifest["sonar_file"])
    sizes: dict[str, tuple[int, int]] = {}
    views: list[View] = []
    it: Any = enumerate(frames)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, total=len(frames), desc="corners", unit="view", file=sys.stderr)
    for k, fr in it:
        idx = int(fr.get("index", k))
        name = str(fr.get("pose", {}).get("name", f"view{idx}"))
        v = View(idx, name, truth=fr.get("truth"))
        files = fr.get("files", {})
        for cam in cam_names:
            rel = files.get(cam)
            mine = [p for p in picked if p.frame == idx and p.sensor == cam]
            img = None
            if rel is not None and (detect or not sizes.get(cam)):
                img = _image(root / rel)
                size = (img.shape[1], img.shape[0])
                if sizes.setdefault(cam, size) != size:
                    raise CalibrationError(f"{root / rel}: image size {size[0]}x{size[1]} "
                                           f"differs from the other {cam} images "
                                           f"({sizes[cam][0]}x{sizes[cam][1]})")
            if mine:
                v.cameras[cam] = CameraView([p.id for p in mine],
                                            np.array([[p.u_px, p.v_px] for p in mine], float),
                                            np.array([p.sigma_px or 0.5 for p in mine]))
            elif detect and img is not None:
                res = detect_optical_corners(img, phantom)
                v.cameras[cam] = CameraView(res.ids, res.uv, res.sigma_px,
                                            len(res.ids) + len(res.missing))
        mine_s = [p for p in picked if p.frame == idx and p.sensor == sonar_name]
        if mine_s:
            v.sonar = SonarView([p.id for p in mine_s],
                                np.radians([float(p.bearing_deg or 0.0) for p in mine_s]),
                                np.array([p.range_m for p in mine_s], float),
                                np.radians([p.sigma_bearing_deg or 0.2 for p in mine_s]),
                                np.array([p.sigma_range_m or 0.01 for p in mine_s]))
        elif sonar_src is not None and k < len(sonar_src):
            sres = detect_sonar_corners(sonar_src[k], phantom=phantom)
            if sres.found:
                v.sonar = SonarView(sres.ids, sres.bearing_rad, sres.range_m,
                                    sres.sigma_bearing_rad, sres.sigma_range_m)
        views.append(v)
    if sonar_src is not None:
        sonar_src.close()
    return views, manifest, phantom, sizes


# --------------------------------------------------------------------------- intrinsics
def _intrinsics(name: str, views: Sequence[View], model: TargetModel,
                size: tuple[int, int]) -> tuple[CameraIntrinsics, dict[int, float]]:
    obj, img, which = [], [], []
    for v in views:
        cv_ = v.cameras.get(name)
        if cv_ is None or len(cv_.ids) < 6:
            continue
        uv = model.corner_uv(cv_.ids)
        o = np.array([[*uv[c], 0.0] for c in cv_.ids], np.float32)
        if np.linalg.matrix_rank(o[:, :2] - o[:, :2].mean(axis=0), tol=1e-6) < 2:
            continue
        obj.append(o)
        img.append(cv_.uv.astype(np.float32))
        which.append(v.index)
    if len(obj) < 3:
        raise CalibrationError(f"camera {name!r}: intrinsics need at least 3 views with 6 or "
                               f"more non-collinear corners, got {len(obj)}")
    w, h = size
    k0 = np.array([[max(w, h), 0, (w - 1) / 2], [0, max(w, h), (h - 1) / 2], [0, 0, 1]],
                  np.float64)
    flags = cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_K3 | cv2.CALIB_FIX_PRINCIPAL_POINT
    out = cv2.calibrateCameraExtended(obj, img, (w, h), k0, np.zeros(5), flags=flags)
    _rms, k, dist, _rv, _tv, std_in, _std_ex, per_view = out
    sd = np.asarray(std_in).reshape(-1)
    names = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
    sigma = {n: float(sd[i]) for i, n in enumerate(names) if i < sd.size}
    intr = CameraIntrinsics(np.asarray(k, np.float64),
                            np.asarray(dist, np.float64).reshape(-1)[:5], (w, h), sigma)
    return intr, {vi: float(e) for vi, e in zip(which, np.asarray(per_view).reshape(-1),
                                                  strict=True)}


# --------------------------------------------------------------------------- geometry
def _polar(p: F64) -> tuple[F64, F64, F64]:
    r = np.linalg.norm(p, axis=-1)
    return np.arctan2(p[..., 0], p[..., 1]), r, np.arcsin(np.clip(p[..., 2] / r, -1, 1))


def _kabsch(a: F64, b: F64) -> tuple[F64, F64]:
    """R, t minimising |R a + t - b|."""
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return r, cb - r @ ca


def _rodrigues(rv: F64) -> F64:
    return np.asarray(cv2.Rodrigues(np.asarray(rv, np.float64).reshape(3))[0], np.float64)


def _ext_from_params(x: F64) -> Extrinsics:
    return Extrinsics.from_camera_euler(float(x[0]), float(x[1]), float(x[2]), x[3:6])


def _camera_poses(name: str, intr: CameraIntrinsics, views: Sequence[View],
                  model: TargetModel) -> dict[int, tuple[F64, F64]]:
    """Phantom -> camera pose (R, t) per view from solvePnP."""
    out = {}
    for v in views:
        cv_ = v.cameras.get(name)
        if cv_ is None or len(cv_.ids) < 4:
            continue
        uvm = model.corner_uv(cv_.ids)
        o = np.array([[*uvm[c], 0.0] for c in cv_.ids], np.float64)
        ok, rv, tv = cv2.solvePnP(o, cv_.uv.astype(np.float64), intr.camera_matrix,
                                  intr.dist_coeffs, flags=cv2.SOLVEPNP_IPPE)
        if ok:
            out[v.index] = (_rodrigues(np.asarray(rv, np.float64)),
                            np.asarray(tv, np.float64).reshape(3))
    return out


def _planar_init(name: str, poses: Mapping[int, tuple[F64, F64]], views: Sequence[View],
                 model: TargetModel) -> Extrinsics | None:
    """The article's planar reading: sonar points at zero elevation, Kabsch fit."""
    a, b = [], []
    for v in views:
        if v.sonar is None or v.index not in poses:
            continue
        r, t = poses[v.index]
        uvm = model.corner_uv(v.sonar.ids)
        for k, c in enumerate(v.sonar.ids):
            a.append(r @ np.array([*uvm[c], 0.0]) + t)
            th, rg = v.sonar.bearing_rad[k], v.sonar.range_m[k]
            b.append([rg * math.sin(th), rg * math.cos(th), 0.0])
    if len(a) < 3:
        return None
    r, t = _kabsch(np.asarray(a), np.asarray(b))
    return Extrinsics(r, t)


def _euler_of(ext: Extrinsics) -> F64:
    ang = ext.rotation_deg()
    return np.array([math.radians(ang[k]) for k in ("roll", "pitch", "yaw")]
                    + ext.translation_m.tolist())


def _intr_from(k0: CameraIntrinsics, p: F64) -> tuple[F64, F64]:
    """Camera matrix and distortion with the problem's intrinsic parameters ``p[6:]``."""
    km = k0.camera_matrix.copy()
    for q, (_n, a, b) in enumerate(_INTR):
        km[a, b] = p[6 + q]
    dist = k0.dist_coeffs.copy()
    for q, (_n, k) in enumerate(_DIST):
        dist[k] = p[6 + len(_INTR) + q]
    return km, dist


@dataclass
class _Problem:
    cams: list[str]
    intr: dict[str, CameraIntrinsics]
    views: list[View]
    model: TargetModel
    half_aperture: float
    frozen: frozenset[str] = frozenset()
    cam_mask: dict[tuple[int, str], NDArray[np.bool_]] = field(default_factory=dict)
    son_mask: dict[int, NDArray[np.bool_]] = field(default_factory=dict)

    def sparsity(self, n_params: int) -> Any:
        """Jacobian sparsity: a view's residuals depend on its pose and its camera only."""
        from scipy.sparse import lil_matrix

        nc = len(self.cams)
        rows: list[tuple[int, list[int]]] = []
        for k, v in enumerate(self.views):
            vcols = list(range(_NP * nc + 6 * k, _NP * nc + 6 * k + 6))
            for i, c in enumerate(self.cams):
                cv_ = v.cameras.get(c)
                if cv_ is None or not len(cv_.ids):
                    continue
                rows += [(2 * len(cv_.ids), vcols + list(range(_NP * i, _NP * i + _NP)))]
            if v.sonar is not None:
                rows += [(3 * len(v.sonar.ids), vcols)]
        for i, c in enumerate(self.cams):  # principal-point prior
            if c not in self.frozen:
                rows += [(2, [_NP * i + 8, _NP * i + 9])]
        m = lil_matrix((sum(n for n, _ in rows), n_params), dtype=int)
        r0 = 0
        for n, cols in rows:
            for cc in cols:
                m[r0:r0 + n, cc] = 1
            r0 += n
        return m

    def prepare(self) -> None:
        """Plane coordinates of every observation, computed once."""
        self._obj: dict[tuple[int, str], F64] = {}
        for k, v in enumerate(self.views):
            for c in self.cams:
                cv_ = v.cameras.get(c)
                if cv_ is not None and len(cv_.ids):
                    uvm = self.model.corner_uv(cv_.ids)
                    self._obj[(k, c)] = np.array([[*uvm[i], 0.0] for i in cv_.ids])
            if v.sonar is not None:
                uvm = self.model.corner_uv(v.sonar.ids)
                self._obj[(k, "")] = np.array([[*uvm[i], 0.0] for i in v.sonar.ids])

    def residuals(self, x: F64) -> F64:
        nc = len(self.cams)
        inv = []
        kd = []
        for i in range(nc):
            p = x[_NP * i:_NP * i + _NP]
            r = euler_to_matrix(float(p[0]), float(p[1]), float(p[2])) @ CAMERA_FROM_BODY
            inv.append((r.T, -r.T @ p[3:6]))
            k0 = self.intr[self.cams[i]]
            if self.cams[i] in self.frozen:
                kd.append((k0.camera_matrix, k0.dist_coeffs))
                continue
            kd.append(_intr_from(k0, p))
        out = []
        for k, v in enumerate(self.views):
            q = x[_NP * nc + 6 * k: _NP * nc + 6 * k + 6]
            rp, tp = _rodrigues(q[:3]), q[3:]
            for i, c in enumerate(self.cams):
                obj = self._obj.get((k, c))
                if obj is None:
                    continue
                cv_ = v.cameras[c]
                m = self.cam_mask[(k, c)]
                ri, ti = inv[i]
                pc = (obj @ rp.T + tp) @ ri.T + ti
                pc[:, 2] = np.maximum(pc[:, 2], 1e-3)
                img, _ = cv2.projectPoints(pc.reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                                           kd[i][0], kd[i][1])
                d = (np.asarray(img).reshape(-1, 2) - cv_.uv) / cv_.sigma_px[:, None]
                out.append(np.where(m[:, None], d, 0.0).reshape(-1))
            obj = self._obj.get((k, ""))
            if obj is not None and v.sonar is not None:
                m = self.son_mask[k]
                ps = obj @ rp.T + tp
                th, rg, el = _polar(ps)
                db = np.angle(np.exp(1j * (th - v.sonar.bearing_rad))) / v.sonar.sigma_bearing_rad
                dr = (rg - v.sonar.range_m) / v.sonar.sigma_range_m
                ex = np.clip(np.abs(el) - self.half_aperture, 0.0, None) / math.radians(0.1)
                out.append(np.where(m, db, 0.0))
                out.append(np.where(m, dr, 0.0))
                out.append(ex)
        for i, c in enumerate(self.cams):
            if c not in self.frozen:
                w, h = self.intr[c].image_size
                p = x[_NP * i:_NP * i + _NP]
                out.append(np.array([(p[8] - (w - 1) / 2) / (PRINCIPAL_POINT_PRIOR * w),
                                     (p[9] - (h - 1) / 2) / (PRINCIPAL_POINT_PRIOR * h)]))
        return np.concatenate(out) if out else np.zeros(0)


def _solve_nonlinear(cams: list[str], intr: dict[str, CameraIntrinsics], views: list[View],
                     model: TargetModel, sonar: SonarCalibration,
                     inits: dict[str, Extrinsics], poses: dict[str, dict[int, tuple[F64, F64]]],
                     frozen: frozenset[str] = frozenset(),
                     ) -> tuple[dict[str, Extrinsics], dict[int, tuple[F64, F64]], _Problem]:
    from scipy.optimize import least_squares

    use = [v for v in views if any(v.index in poses[c] for c in cams)]
    prob = _Problem(cams, intr, use, model, sonar.vertical_aperture_rad / 2, frozen)
    x0 = [np.r_[_euler_of(inits[c]), [intr[c].camera_matrix[a, b] for _n, a, b in _INTR],
                [intr[c].dist_coeffs[k] for _n, k in _DIST]] for c in cams]
    for k, v in enumerate(use):
        for c in cams:
            cv_ = v.cameras.get(c)
            if cv_ is not None:
                prob.cam_mask[(k, c)] = np.ones(len(cv_.ids), bool)
        if v.sonar is not None:
            prob.son_mask[k] = np.ones(len(v.sonar.ids), bool)
        c0 = next(c for c in cams if v.index in poses[c])
        r, t = poses[c0][v.index]
        e = inits[c0]
        rs, ts = e.rotation @ r, e.rotation @ t + e.translation_m
        x0.append(np.r_[np.asarray(cv2.Rodrigues(rs)[0]).reshape(3), ts])
    x = np.concatenate(x0)
    prob.prepare()
    sp = prob.sparsity(x.size)
    # the trust-region steps are solved by LSMR on the sparse Jacobian; its default
    # (regularised, 1e-8) inner solve stalls along the weakly observable pitch direction
    # (rotation about the sonar's x axis), leaving a deterministic pitch error of ~1 deg
    # that no covariance explains -- solve the inner problem tightly instead
    tr_opt = {"regularize": False, "atol": 1e-12, "btol": 1e-12}
    res = least_squares(prob.residuals, x, loss="soft_l1", f_scale=3.0, x_scale="jac",
                        method="trf", max_nfev=60, jac_sparsity=sp, tr_options=tr_opt)
    x = res.x
    # outliers: observations beyond 5 sigma of the robust solution
    r_all = prob.residuals(x)
    pos = 0
    for k, v in enumerate(use):
        for c in cams:
            cv_ = v.cameras.get(c)
            if cv_ is None or not len(cv_.ids):
                continue
            n = len(cv_.ids)
            d = r_all[pos:pos + 2 * n].reshape(n, 2)
            prob.cam_mask[(k, c)] = np.hypot(d[:, 0], d[:, 1]) < 5.0
            pos += 2 * n
        if v.sonar is not None:
            n = len(v.sonar.ids)
            db, dr = r_all[pos:pos + n], r_all[pos + n:pos + 2 * n]
            prob.son_mask[k] = np.hypot(db, dr) < 5.0
            pos += 3 * n
    res = least_squares(prob.residuals, x, loss="linear", x_scale="jac", method="trf",
                        max_nfev=40, jac_sparsity=sp, tr_options=tr_opt)
    x = res.x
    j = res.jac.toarray() if hasattr(res.jac, "toarray") else np.asarray(res.jac)
    n_obs = int(sum(m.sum() * 2 for m in prob.cam_mask.values())
                + sum(m.sum() * 2 for m in prob.son_mask.values()))
    n_obs += 2 * sum(1 for c in cams if c not in frozen)
    dof = max(1, n_obs - x.size)
    s2 = float(2 * res.cost) / dof
    try:
        cov_all = np.linalg.pinv(j.T @ j) * max(s2, 1e-12)
    except np.linalg.LinAlgError:
        cov_all = None
    out = {}
    intr_out = {}
    for i, c in enumerate(cams):
        b0 = _NP * i
        cov = None if cov_all is None else cov_all[b0:b0 + 6, b0:b0 + 6]
        p = x[b0:b0 + _NP]
        out[c] = Extrinsics.from_camera_euler(float(p[0]), float(p[1]), float(p[2]), p[3:6], cov)
        km, dist = _intr_from(intr[c], p)
        sig = dict(intr[c].sigma)
        if cov_all is not None:
            sd = np.sqrt(np.clip(np.diag(cov_all)[b0 + 6:b0 + _NP], 0.0, None))
            names = [n for n, _a, _b in _INTR] + [n for n, _k in _DIST]
            sig.update({n: float(v) for n, v in zip(names, sd, strict=True)})
        if c not in frozen:
            intr_out[c] = CameraIntrinsics(km, dist, intr[c].image_size, sig)
    ph = {}
    nc = len(cams)
    for k, v in enumerate(use):
        q = x[_NP * nc + 6 * k: _NP * nc + 6 * k + 6]
        ph[v.index] = (_rodrigues(q[:3]), q[3:].copy())
    intr.update(intr_out)
    return out, ph, prob


# --------------------------------------------------------------------------- summary
def _error_vs_truth(ext: Extrinsics, truth: Extrinsics) -> dict[str, Any]:
    a, b = ext.rotation_deg(), truth.rotation_deg()
    return {"translation_m": float(np.linalg.norm(ext.translation_m - truth.translation_m)),
            "rotation_deg": {k: abs((a[k] - b[k] + 180.0) % 360.0 - 180.0)
                             for k in ("roll", "pitch", "yaw")}}


def calibrate_observations(
    views: list[View],
    phantom: Phantom,
    image_sizes: Mapping[str, tuple[int, int]],
    *,
    method: str = "nonlinear",
    intrinsics: Mapping[str, CameraIntrinsics] | None = None,
    sonar: SonarCalibration | None = None,
    rig_name: str = "rig",
    truth: RigCalibration | None = None,
) -> CalibrationResult:
    """Calibrate from observations (see the module notes for both methods).

    Raises
    ------
    CalibrationError
        Unknown method, fewer than two views with sonar and camera corners, fewer than 6
        correspondences, NaN observations, or intrinsics for another image size.
    """
    if method not in METHODS:
        raise CalibrationError(f"method: expected one of {list(METHODS)}, got {method!r}")
    model = TargetModel(phantom)
    sonar = sonar or SonarCalibration()
    cams = sorted(image_sizes)
    if not cams:
        raise CalibrationError("no camera images in the dataset")
    for v in views:
        for c, cv_ in v.cameras.items():
            if not np.all(np.isfinite(cv_.uv)):
                raise CalibrationError(f"view {v.index} ({v.name}): camera {c!r}: NaN corner "
                                       "positions")
        if v.sonar is not None and not (np.all(np.isfinite(v.sonar.bearing_rad))
                                        and np.all(np.isfinite(v.sonar.range_m))):
            raise CalibrationError(f"view {v.index} ({v.name}): sonar: NaN bearing or range")
    intr: dict[str, CameraIntrinsics] = {}
    per_view_rms: dict[str, dict[int, float]] = {}
    for c in cams:
        if intrinsics is not None and c in intrinsics:
            given = intrinsics[c]
            if given.image_size != tuple(image_sizes[c]):
                raise CalibrationError(
                    f"intrinsics for camera {c!r} are for {given.image_size[0]}x"
                    f"{given.image_size[1]} images, the dataset's are "
                    f"{image_sizes[c][0]}x{image_sizes[c][1]}")
            intr[c] = given
        else:
            intr[c], per_view_rms[c] = _intrinsics(c, views, model, image_sizes[c])
    poses = {c: _camera_poses(c, intr[c], views, model) for c in cams}
    n_son = [v for v in views if v.sonar is not None and len(v.sonar.ids) >= 3]
    n_corr = sum(len(v.sonar.ids) for v in n_son if v.sonar is not None)
    if len(n_son) < 2:
        raise CalibrationError(f"camera-sonar calibration needs at least 2 views with sonar "
                               f"corners, got {len(n_son)} (one pose only is degenerate)")
    if n_corr < 6:
        raise CalibrationError(f"camera-sonar calibration needs at least 6 sonar "
                               f"correspondences, got {n_corr}")
    inits: dict[str, Extrinsics] = {}
    for c in cams:
        e = _planar_init(c, poses[c], views, model)
        if e is None:
            raise CalibrationError(f"camera {c!r}: fewer than 3 sonar corners in views the "
                                   "camera also sees")
        inits[c] = e
    homs: dict[str, dict[str, F64]] = {c: {} for c in cams}
    for v in views:
        if v.sonar is None or len(v.sonar.ids) < 4:
            continue
        uvs = model.corner_uv(v.sonar.ids)
        src = np.array([uvs[i] for i in v.sonar.ids])
        dst = np.c_[v.sonar.range_m * np.sin(v.sonar.bearing_rad),
                    v.sonar.range_m * np.cos(v.sonar.bearing_rad)]
        h_son, _ = cv2.findHomography(src, dst, 0)
        for c in cams:
            cvh = v.cameras.get(c)
            if cvh is None or len(cvh.ids) < 4 or h_son is None:
                continue
            uvc = model.corner_uv(cvh.ids)
            h_cam, _ = cv2.findHomography(np.array([uvc[i] for i in cvh.ids]), cvh.uv, 0)
            if h_cam is not None:
                homs[c][f"{v.index:04d}_{v.name}"] = h_son @ np.linalg.inv(h_cam)
    if method == "nonlinear":
        frozen = frozenset(c for c in cams if intrinsics is not None and c in intrinsics)
        exts, ph_poses, prob = _solve_nonlinear(cams, intr, views, model, sonar, inits, poses,
                                                frozen)
    else:
        exts = inits
        ph_poses = {}
        for v in views:
            for c in cams:
                if v.index in poses[c] and v.index not in ph_poses:
                    r, t = poses[c][v.index]
                    e = exts[c]
                    ph_poses[v.index] = (e.rotation @ r, e.rotation @ t + e.translation_m)
        prob = None
    # residuals per view
    table: list[dict[str, Any]] = []
    cam_err: dict[str, list[float]] = {c: [] for c in cams}
    son_b: list[float] = []
    son_r: list[float] = []
    found: dict[str, list[int]] = {c: [0, 0] for c in cams}
    for v in views:
        row: dict[str, Any] = {"index": v.index, "name": v.name, "cameras": {}, "sonar": {}}
        for c in cams:
            cvo = v.cameras.get(c)
            n = 0 if cvo is None else len(cvo.ids)
            exp = None
            if v.truth is not None:
                exp = sum(1 for t in v.truth["corners"] if t["optical"]
                          and t["cameras"].get(c, {}).get("visible"))
            elif cvo is not None:
                exp = cvo.expected if cvo.expected is not None else n
            found[c][0] += n
            found[c][1] += exp or 0
            view_rms = math.nan
            if cvo is not None and n and v.index in ph_poses:
                rp, tp = ph_poses[v.index]
                uvm = model.corner_uv(cvo.ids)
                ps = np.array([rp @ np.array([*uvm[i], 0.0]) + tp for i in cvo.ids])
                uv, _ = CameraCalibration(c, intr[c], exts[c]).sonar_to_pixels(ps)
                e = np.linalg.norm(uv - cvo.uv, axis=1)
                e = e[np.isfinite(e)]
                cam_err[c] += e.tolist()
                view_rms = float(np.sqrt(np.mean(e ** 2))) if e.size else math.nan
            row["cameras"][c] = {"n": n, "rms_px": view_rms,
                                 "intrinsics_rms_px": per_view_rms.get(c, {}).get(v.index)}
        sb = sr = math.nan
        ns = 0 if v.sonar is None else len(v.sonar.ids)
        if ns and v.index in ph_poses:
            assert v.sonar is not None
            rp, tp = ph_poses[v.index]
            uvm = model.corner_uv(v.sonar.ids)
            ps = np.array([rp @ np.array([*uvm[i], 0.0]) + tp for i in v.sonar.ids])
            if method == "article":
                ps[:, 2] = 0.0
            th, rg, _ = _polar(ps)
            db = np.degrees(np.angle(np.exp(1j * (th - v.sonar.bearing_rad))))
            dr = rg - v.sonar.range_m
            son_b += db.tolist()
            son_r += dr.tolist()
            sb, sr = float(np.sqrt(np.mean(db ** 2))), float(np.sqrt(np.mean(dr ** 2)))
        row["sonar"] = {"n": ns, "rms_bearing_deg": sb, "rms_range_m": sr}
        table.append(row)

    def rms(x: list[float]) -> float:
        return float(np.sqrt(np.mean(np.square(x)))) if x else math.nan

    cameras_out: dict[str, CameraCalibration] = {
        c: CameraCalibration(c, intr[c], exts[c], homs[c] if method == "article" else {})
        for c in cams}
    summary: dict[str, Any] = {
        "method": method,
        "rig": rig_name,
        "cameras": {c: {"rms_px": rms(cam_err[c]),
                        "found_fraction": (found[c][0] / found[c][1]) if found[c][1] else 0.0,
                        "views": sum(1 for v in views if v.cameras.get(c) is not None
                                     and len(v.cameras[c].ids)),
                        "intrinsics": {"camera_matrix": intr[c].camera_matrix.tolist(),
                                       "dist_coeffs": intr[c].dist_coeffs.tolist(),
                                       "sigma": intr[c].sigma}} for c in cams},
        "sonar": {"rms_bearing_deg": rms(son_b), "rms_range_m": rms(son_r),
                  "found_fraction": sum(1 for v in views if v.sonar is not None
                                        and len(v.sonar.ids)) / max(1, len(views))},
        "camera_to_sonar": {},
    }
    for c in cams:
        e = exts[c]
        entry: dict[str, Any] = {"translation_m": e.translation_m.tolist(),
                                 "rotation_deg": e.rotation_deg(), "sigma": e.sigma()}
        if truth is not None and c in truth.cameras:
            entry["error"] = _error_vs_truth(e, truth.cameras[c].camera_to_sonar)
        summary["camera_to_sonar"][c] = entry
    warn: list[str] = []
    if summary["sonar"]["found_fraction"] < 0.9:
        warn.append(f"sonar corners in only {summary['sonar']['found_fraction']:.0%} of the "
                    "views: give hand-picked sonar points (--points) for an accurate result")
    if prob is not None:
        n_son_obs = sum(m.size for m in prob.son_mask.values())
        n_son_out = int(sum((~m).sum() for m in prob.son_mask.values()))
        if n_son_obs and n_son_out > 0.2 * n_son_obs:
            warn.append(f"{n_son_out} of {n_son_obs} sonar corners rejected as outliers: the "
                        "sonar corners are unreliable")
    summary["warnings"] = warn
    for w_ in warn:
        import warnings

        warnings.warn(w_, UserWarning, stacklevel=3)
    if prob is not None:
        summary["outliers"] = {
            "camera": int(sum((~m).sum() for m in prob.cam_mask.values())),
            "sonar": int(sum((~m).sum() for m in prob.son_mask.values()))}
    from sonoptic import __version__

    rig = RigCalibration(
        cameras_out, sonar, method, rig_name,
        residuals={"cameras": {c: summary["cameras"][c]["rms_px"] for c in cams},
                   "sonar": summary["sonar"], "views": len(views)},
        meta={"date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
              "software_version": __version__})
    return CalibrationResult(rig, table, summary)


def calibrate_dataset(
    path: str | os.PathLike[str],
    *,
    method: str = "nonlinear",
    points: str | os.PathLike[str] | None = None,
    intrinsics: str | os.PathLike[str] | Mapping[str, CameraIntrinsics] | None = None,
    rig_name: str | None = None,
    detect: bool = True,
    progress: bool = False,
    log: Callable[[str], None] | None = None,
) -> CalibrationResult:
    """Calibrate the rig of a dataset folder (layout in ``docs/calibration.md``).

    Parameters
    ----------
    path : path
        Dataset folder (or its ``manifest.json``), or a ROS 2 bag
        (:func:`sonoptic.calibration.bag.calibrate_bag` with its default options).
    method : {"nonlinear", "article"}
    points : path, optional
        Hand-picked points (CSV/JSON, :mod:`sonoptic.calibration.points`); they replace
        the detections of the (frame, sensor) pairs they cover.
    intrinsics : path or mapping, optional
        Camera intrinsics (rig calibration, ROS ``camera_info`` or OpenCV YAML) instead
        of calibrating them from the views.
    rig_name : str, optional
        Name recorded in the file (default: the manifest's ``rig_name`` or
        :func:`~sonoptic.calibration.truth.rig_name_for` of its rig).
    detect : bool
        Detect corners automatically (otherwise only ``points`` are used).
    progress : bool
        Show a progress bar on stderr.

    Returns
    -------
    CalibrationResult
    """
    from sonoptic.calibration.io import load_intrinsics
    from sonoptic.calibration.truth import rig_calibration_from_truth, rig_name_for

    if method not in METHODS:
        raise CalibrationError(f"method: expected one of {list(METHODS)}, got {method!r}")
    from sonoptic.calibration.bag import calibrate_bag, is_bag

    if is_bag(path):  # a ROS 2 bag: topics, pairing and view selection in calibration.bag
        return calibrate_bag(path, method=method, points=points, intrinsics=intrinsics,
                             rig_name=rig_name, detect=detect, progress=progress)
    views, manifest, phantom, sizes = load_dataset_views(path, points=points, detect=detect,
                                                         progress=progress)
    intr_map: Mapping[str, CameraIntrinsics] | None
    if intrinsics is None or isinstance(intrinsics, Mapping):
        intr_map = intrinsics
    else:
        intr_map = load_intrinsics(intrinsics)
        if len(intr_map) == 1 and not set(intr_map) & set(sizes):
            only = next(iter(intr_map.values()))
            intr_map = {c: only for c in sizes}
    rig = manifest.get("scene", {}).get("rig")
    name = rig_name or manifest.get("rig_name") or (rig_name_for(rig) if rig else "rig")
    sonar = SonarCalibration()
    truth = None
    if rig is not None:
        s = rig.get("sonar", {})
        sonar = SonarCalibration(
            name=str(s.get("name", "sonar")),
            vertical_aperture_rad=math.radians(float(s.get("vertical_aperture_deg", 20.0))),
            n_beams=int(s["n_beams"]) if "n_beams" in s else None,
            fov_rad=math.radians(float(s["fov_deg"])) if "fov_deg" in s else None)
    if manifest.get("frames") and "truth" in manifest["frames"][0]:
        truth = rig_calibration_from_truth(manifest)
    if log is not None:
        log(f"calibrating {len(views)} views ({method})")
    return calibrate_observations(views, phantom, sizes, method=method, intrinsics=intr_map,
                                  sonar=sonar, rig_name=str(name), truth=truth)


