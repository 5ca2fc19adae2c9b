"""Calibrate a rig from phantom views: corners, intrinsics, the article's and the nonlinear method.

:func:`calibrate_dataset` runs the whole chain on a dataset folder laid out as
``sonoptic simulate`` writes it (see ``docs/calibration.md``) and returns a
:class:`CalibrationResult` (its :meth:`~CalibrationResult.to_json` is what
``sonoptic calibrate --json`` prints). :func:`calibrate_observations` does the same from
observations already in memory.

Nonlinear method
----------------
Unknowns: per camera the camera -> sonar transform ``(roll, pitch, yaw, tx, ty, tz)``
(angles as :meth:`~sonoptic.calibration.model.Extrinsics.rotation_deg`) and its
intrinsics, per view the phantom's pose in the sonar frame (rotation vector,
translation). Residuals: every camera corner's reprojection error over its sigma (times a
per-camera scale estimated from the data), every view's sonar corners
``(Δbearing, Δrange)`` whitened by that view's error covariance, and, as the
elevation-aperture constraint for corners known to lie in the aperture
(:attr:`SonarView.in_aperture`), the excess of ``|elevation|`` over half the aperture.
The sonar error covariance of view ``k`` is ``s C_k + G_k V G_kᵀ``: ``C_k`` the view's
own (:attr:`SonarView.covariance`, e.g. a detector's, or its sigmas), ``G_k`` the
derivative of the corners' bearings and ranges with respect to a small rigid motion of
the plate, ``V`` the (diagonal) covariance of such a per-view plate error -- a detector
that fits the plate errs that way, all corners of a view together -- with ``s`` and ``V``
estimated by restricted maximum likelihood [4]_. Solved jointly over all views and
cameras with :func:`scipy.optimize.least_squares` (``soft_l1``), then the error model is
estimated, outliers (beyond 5 sigma, sonar ones conditionally on the rest of their view)
are dropped and the problem is solved again with a plain quadratic loss, the error model
refitted and solved once more; the covariance is ``(JᵀJ)⁻¹`` of the whitened problem
without the one-sided aperture rows (a bound, not a measurement). Initial values need no
user guess: the phantom poses come from ``solvePnP`` and the transforms from the
article's planar reading (sonar points at zero elevation, Kabsch).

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
.. [4] D. A. Harville, "Maximum likelihood approaches to variance component estimation and
   to related problems", JASA 72, 1977.
"""

from __future__ import annotations

import datetime as _dt
import math
import os
import sys
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
from numpy.typing import NDArray

from sonoptic.calibration._threads import one_blas_thread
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

if TYPE_CHECKING:
    from sonoptic.calibration.sonar_direct import FootprintCorrection
    from sonoptic.sonar.frame import SonarFrame

#: Threads that detect the views' corners in :func:`load_dataset_views` (the machine's
#: cores, at most 4): the 28 article poses detect in 6.5 s instead of 9.8 s on 2 cores,
#: with the same corners.
DETECT_WORKERS = max(1, min(4, os.cpu_count() or 1))

__all__ = ["CalibrationResult", "CameraView", "SonarView", "View", "calibrate_dataset",
           "calibrate_observations", "load_dataset_views"]

F64 = NDArray[np.float64]
METHODS = ("nonlinear", "article")
#: Parameters per camera in the joint problem: 6 extrinsic, then fx, fy, cx, cy, k1, k2, p1, p2.
_NP = 14
#: Relative forward-difference step of the solve's Jacobian (scipy's ``2-point``).
_FD_STEP = float(np.finfo(np.float64).eps) ** 0.5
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
    """Corners of one view in the sonar.

    ``covariance`` (optional, ``(2n, 2n)``, order ``[bearing_0..bearing_{n-1},
    range_0..range_{n-1}]`` in rad and m) is the full covariance of the view's corners
    (a detector's fit makes them correlated); without it the corners are taken as
    independent with the given sigmas. ``in_aperture``: the corners are known to lie
    inside the elevation aperture (hand-picked corners were seen there), so the one-sided
    aperture constraint applies; off by default, since a model-fit detector reports the
    extrapolated corners of its fitted plate, some of which lie outside the aperture when
    the fitted height is off (the constraint then biases pitch).
    """

    ids: list[str]
    bearing_rad: F64
    range_m: F64
    sigma_bearing_rad: F64
    sigma_range_m: F64
    covariance: F64 | None = None
    in_aperture: bool = False
    frame: Any = None  # the raw ping (SonarFrame) the corners were detected in, if kept

    @classmethod
    def from_detection(cls, det: Any, frame: Any = None) -> SonarView:
        """A view from :class:`~sonoptic.calibration.sonar_corners.SonarCorners` (its
        ``covariance`` when it has one; not constrained to the aperture). ``frame``: the
        ping it was detected in, for the camera-informed footprint refinement
        (:func:`calibrate_observations`, ``footprint_refine``)."""
        return cls(list(det.ids), np.asarray(det.bearing_rad, np.float64),
                   np.asarray(det.range_m, np.float64),
                   np.asarray(det.sigma_bearing_rad, np.float64),
                   np.asarray(det.sigma_range_m, np.float64),
                   covariance=getattr(det, "covariance", None), in_aperture=False,
                   frame=frame)

    def base_covariance(self) -> F64:
        """``covariance`` or, without one, ``diag(sigma_bearing², sigma_range²)``."""
        if self.covariance is not None:
            c = np.asarray(self.covariance, np.float64)
            return 0.5 * (c + c.T)
        return np.diag(np.r_[np.square(self.sigma_bearing_rad),
                             np.square(self.sigma_range_m)])


@dataclass
class View:
    """One phantom pose: its corners per camera and in the sonar. ``sonar_ping``: the raw
    ping (SonarFrame) when the sonar detector found no plate in it
    (:func:`load_dataset_views` keeps it), for the camera-informed re-detection after the
    first solve (:func:`_recheck_sonar`)."""

    index: int
    name: str
    cameras: dict[str, CameraView] = field(default_factory=dict)
    sonar: SonarView | None = None
    truth: dict[str, Any] | None = None
    sonar_ping: SonarFrame | None = None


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
    size_lock = threading.Lock()
    # each camera's image size from its first image in view order, so that an image of
    # another size is the one named, whichever thread reads it first
    for cam in cam_names:
        rel0 = next((fr.get("files", {}).get(cam) for fr in frames
                     if fr.get("files", {}).get(cam) is not None), None)
        if rel0 is not None:
            img0 = _image(root / rel0)
            sizes[cam] = (img0.shape[1], img0.shape[0])

    def one_view(k: int, fr: dict[str, Any], ping: SonarFrame | None) -> View:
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
                with size_lock:
                    first = sizes.setdefault(cam, size)
                if first != size:
                    raise CalibrationError(f"{root / rel}: image size {size[0]}x{size[1]} "
                                           f"differs from the other {cam} images "
                                           f"({first[0]}x{first[1]})")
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
                                np.array([p.sigma_range_m or 0.01 for p in mine_s]),
                                in_aperture=True)  # picked: seen, so inside the aperture
        elif ping is not None:
            sres = detect_sonar_corners(ping, phantom=phantom)
            if sres.found:
                v.sonar = SonarView.from_detection(sres, frame=ping)
            else:
                v.sonar_ping = ping  # for a re-detection at the cameras' plate pose
        return v

    # the views are detected on the machine's cores (threads: the detectors spend their
    # time in OpenCV, NumPy and the compiled kernels; the pings are read in this thread,
    # the archive is not thread-safe); the first error is raised, in view order
    n_workers = max(1, min(DETECT_WORKERS, len(frames)))
    bar: Any = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(frames), desc="corners", unit="view", file=sys.stderr)
    try:
        with one_blas_thread(), ThreadPoolExecutor(max_workers=n_workers) as pool:
            views: list[View] = []
            pending: list[Any] = []   # a few views ahead of the one collected next
            for k, fr in enumerate(frames):
                ping = sonar_src[k] if (sonar_src is not None and k < len(sonar_src)) else None
                pending.append(pool.submit(one_view, k, fr, ping))
                while len(pending) > 2 * n_workers or (k == len(frames) - 1 and pending):
                    views.append(pending.pop(0).result())
                    if bar is not None:
                        bar.update(1)
    finally:
        if bar is not None:
            bar.close()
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
        o = model.corner_xyz(cv_.ids).astype(np.float32)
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
        o = model.corner_xyz(cv_.ids)
        ok, rv, tv = cv2.solvePnP(o, cv_.uv.astype(np.float64), intr.camera_matrix,
                                  intr.dist_coeffs, flags=cv2.SOLVEPNP_IPPE)
        if ok:
            out[v.index] = (_rodrigues(np.asarray(rv, np.float64)),
                            np.asarray(tv, np.float64).reshape(3))
    return out


def _planar_init(name: str, poses: Mapping[int, tuple[F64, F64]], views: Sequence[View],
                 model: TargetModel) -> Extrinsics | None:
    """The article's planar reading: sonar points at zero elevation, Kabsch fit."""
    a: list[F64] = []
    b: list[list[float]] = []
    for v in views:
        if v.sonar is None or v.index not in poses:
            continue
        r, t = poses[v.index]
        for k, p in enumerate(model.corner_xyz(v.sonar.ids)):
            a.append(r @ p + t)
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


#: Elevation-aperture constraint: the excess of ``|elevation|`` over half the aperture is
#: a residual over this scale (only for corners known to lie in the aperture).
APERTURE_SCALE_RAD = math.radians(0.1)
#: Outlier threshold (standardised, conditional on the rest of the view's corners).
OUTLIER_SIGMA = 5.0


def _pose_effect_jacobian(ps: F64) -> F64:
    """d(bearing, range)/d(omega, tau) of points ``ps`` (n, 3) under a small rigid motion
    ``p -> p + omega x (p - c) + tau`` about their centroid ``c``: ``(2n, 6)``, rows
    ``[bearings..., ranges...]``."""
    x, y = ps[:, 0], ps[:, 1]
    rho2 = np.maximum(x * x + y * y, 1e-12)
    g_th = np.c_[y / rho2, -x / rho2, np.zeros_like(x)]
    g_r = ps / np.maximum(np.linalg.norm(ps, axis=1), 1e-12)[:, None]
    d = ps - ps.mean(axis=0)
    return np.r_[np.c_[np.cross(d, g_th), g_th], np.c_[np.cross(d, g_r), g_r]]


def _whitener(cov: F64) -> F64:
    """``L⁻¹`` with ``L Lᵀ = cov`` (a tiny ridge when ``cov`` is numerically singular)."""
    c = 0.5 * (cov + cov.T)
    ridge = 0.0
    for _ in range(8):
        try:
            chol = np.linalg.cholesky(c + ridge * np.eye(c.shape[0]))
            return np.asarray(np.linalg.inv(chol), np.float64)
        except np.linalg.LinAlgError:
            ridge = max(ridge * 100.0, 1e-12 * float(np.trace(c)) / max(1, c.shape[0]) + 1e-18)
    raise CalibrationError("sonar corner covariance is not positive definite")


@dataclass
class _PoseEffect:
    """Sonar error model of the views: ``Σ_k = scale · C_k + G_k diag(var · f_k) G_kᵀ``.

    ``C_k`` is the view's own covariance (:meth:`SonarView.base_covariance`), ``G_k``
    :func:`_pose_effect_jacobian` -- a random rigid error of the whole plate as the sonar
    reports it, common to all corners of a view (how a detector that fits the plate errs,
    and how a per-pose plate-pose error acts) -- with per-component variances ``var``
    (rotation about x, y, z [rad²], translation [m²]) estimated from the residuals by
    (restricted) maximum likelihood. ``f_k = (r_k / r_ref)^gamma / λ_k`` (:meth:`factor`):
    the plate error grows with the view's range ``r_k`` (``gamma`` estimated with
    ``var``), and ``λ_k`` (6 per view, :attr:`weights`) are the view's Student-t weights:
    each component of the plate error is a scale mixture of Gaussians with ``nu`` degrees
    of freedom, so a view whose plate is off far beyond the others (a wrong-height fit)
    gets a large variance along that component instead of pulling the transform [1]_.

    References
    ----------
    .. [1] J. C. Pinheiro, C. Liu, Y. N. Wu, "Efficient algorithms for robust estimation
       in linear mixed-effects models using the multivariate t distribution", Journal of
       Computational and Graphical Statistics 10, 2001.
    """

    scale: float = 1.0
    var: F64 = field(default_factory=lambda: np.zeros(6))
    gamma: float = 0.0
    r_ref: float = 1.0
    weights: dict[int, F64] = field(default_factory=dict)
    nu: float = math.inf

    def factor(self, k: int, range_m: float) -> F64:
        """``f_k`` of view ``k`` at mean range ``range_m`` (6 components)."""
        lam = self.weights.get(k)
        f = np.full(6, (max(range_m, 1e-6) / self.r_ref) ** self.gamma)
        return f if lam is None else f / lam

    def covariance(self, base: F64, g: F64, factor: F64 | None = None) -> F64:
        v = self.var if factor is None else self.var * factor
        return self.scale * base + (g * v) @ g.T


@dataclass
class _Fixed:
    """The rest of the linearised problem for REML: ``A = J_cᵀ J_c``, ``b = J_cᵀ r_c``,
    ``q = r_cᵀ r_c`` of the non-sonar rows, the columns in play, and per sonar block the
    parameter columns its raw residuals depend on and their Jacobian."""

    a: F64
    b: F64
    q: float
    active: NDArray[np.intp]
    cols: list[NDArray[np.intp]]
    jacs: list[F64]


#: Degrees of freedom of the Student-t plate error of the sonar views (each component a
#: scale mixture of Gaussians). Measured: the fitted-minus-true plate heights of the
#: footprint-fit detector over 221 simulated poses (8 sets) are best described by a t
#: with 3.3 degrees of freedom (log-likelihood -857 at 3-4, -876 at 30, near Gaussian).
PLATE_ERROR_NU = 4.0
#: Fewest sonar views for the range growth and the Student-t weights of the plate error
#: (8 more parameters of the error model; with fewer views the plain Gaussian model).
MIN_VIEWS_ROBUST = 12
#: EM iterations of the Student-t weights (each a warm-started REML fit of the variances;
#: 2 gave the same estimates as 4 on the article poses to 0.03 cm, 4 pushed the 28-pose
#: calibration with detection over 30 s).
_EM_ITERATIONS = 2
#: Plate-error components (indices into rotation about the sonar's x, y, z, translation
#: x, y, z) taken as plain pooled Gaussian in the covariance floor of
#: :func:`_solve_nonlinear`: the plate's tilt (x, y; the detector assumes a vertical
#: plate) and its height (z) -- the ones the sonar does not measure directly.
PLATE_FLOOR_POOLED = (0, 1, 5)
#: Bounds of the range exponent ``gamma`` of the plate error (:class:`_PoseEffect`).
_GAMMA_BOUNDS = (-2.0, 6.0)


def _reml_objective(blocks: Sequence[tuple[F64, F64, F64]], fixed: _Fixed | None, *,
                    lam: F64 | None = None, lrel: F64 | None = None, fit_gamma: bool = False
                    ) -> Callable[[F64], tuple[float, F64]]:
    """The negative (restricted, with ``fixed``) log-likelihood of :func:`_fit_pose_effect`
    as a function of ``θ = [log scale, log var_0..5(, gamma)]``, with its exact gradient;
    ``lam`` ``(n_blocks, 6)`` the views' Student-t weights, ``lrel`` their log relative
    ranges (the variances scale as ``exp(gamma lrel) / lam``)."""
    # all views at once: blocks padded to one size with an identity (exact: the padded
    # part adds nothing to the log-determinant or the quadratic form)
    nb, dim = len(blocks), max(r.size for r, _c, _g in blocks)
    rr = np.zeros((nb, dim, 1))
    cc = np.zeros((nb, dim, dim))
    pad = np.zeros((nb, dim, dim))
    gg = np.zeros((nb, dim, 6))
    jj = np.zeros((nb, dim, 6))
    for i, (r, c, g) in enumerate(blocks):
        n = r.size
        rr[i, :n, 0], cc[i, :n, :n], gg[i, :n] = r, c, g
        pad[i, range(n, dim), range(n, dim)] = 1.0
        if fixed is not None:
            jj[i, :n] = fixed.jacs[i]
    if fixed is not None:
        act = fixed.active
        pos = np.full(fixed.a.shape[0], -1)
        pos[act] = np.arange(act.size)
        ci = np.array([pos[c] for c in fixed.cols])  # (nb, 6) columns among the active
        a0, b0 = fixed.a[np.ix_(act, act)], fixed.b[act]
    lam_ = np.ones((nb, 6)) if lam is None else np.asarray(lam, np.float64)
    lrel_ = np.zeros(nb) if lrel is None else np.asarray(lrel, np.float64)

    def nll(theta: F64) -> tuple[float, F64]:
        """The (restricted) negative log-likelihood and its exact gradient: with
        ``M_k = Σ_k⁻¹ - e_k e_kᵀ - Σ_k⁻¹ J_k P_k J_kᵀ Σ_k⁻¹`` (``e_k`` the whitened residual
        after the fitted parameters, ``P_k`` their covariance block), d/dθ =
        ``Σ_k tr(M_k dΣ_k/dθ)`` (from d log det Σ = tr(Σ⁻¹ dΣ) and dΣ⁻¹ = -Σ⁻¹ dΣ Σ⁻¹)."""
        s, v = math.exp(theta[0]), np.exp(theta[1:7])
        gam = float(theta[7]) if fit_gamma else 0.0
        vk = v[None, :] * np.exp(gam * lrel_)[:, None] / lam_  # (nb, 6)
        cov = s * cc + (gg * vk[:, None, :]) @ gg.transpose(0, 2, 1) + pad
        try:
            chol = np.linalg.cholesky(cov)
        except np.linalg.LinAlgError:
            return 1e30, np.zeros_like(theta)
        z = np.linalg.solve(chol, rr)
        tot = 2.0 * float(np.sum(np.log(np.diagonal(chol, axis1=1, axis2=2)))) + float(
            np.sum(z * z))
        li = np.linalg.inv(chol)                                   # L⁻¹ per block
        s_inv = li.transpose(0, 2, 1) @ li                         # Σ⁻¹
        e = s_inv @ rr                                             # Σ⁻¹ r  (nb, dim, 1)
        m = s_inv
        if fixed is not None:
            jw = li @ jj
            a = a0.copy()
            bb = b0.copy()
            a[ci[:, :, None], ci[:, None, :]] += jw.transpose(0, 2, 1) @ jw
            bb[ci] += (jw.transpose(0, 2, 1) @ z)[:, :, 0]
            try:
                ca = np.linalg.cholesky(a)
            except np.linalg.LinAlgError:
                return 1e30, np.zeros_like(theta)
            w = np.linalg.solve(ca, bb)
            tot += fixed.q + 2.0 * float(np.sum(np.log(np.diag(ca)))) - float(w @ w)
            a_inv = np.linalg.inv(a)
            beta = a_inv @ bb                                      # the fitted parameters
            sj = s_inv @ jj                                        # Σ⁻¹ J  (nb, dim, 6)
            e = e - sj @ beta[ci][:, :, None]
            p_k = a_inv[ci[:, :, None], ci[:, None, :]]            # (nb, 6, 6)
            m = m - sj @ p_k @ sj.transpose(0, 2, 1)
        m = m - e @ e.transpose(0, 2, 1)
        gmg = vk * np.einsum("kdi,kde,kei->ki", gg, m, gg)         # per view: v g_iᵀ M g_i
        grad = np.empty_like(theta)
        grad[0] = s * float(np.sum(m * cc))                        # tr(M C), C symmetric
        grad[1:7] = gmg.sum(axis=0)
        if fit_gamma:
            grad[7] = float(np.sum(lrel_[:, None] * gmg))
        return tot, grad

    return nll


def _fit_pose_effect(blocks: Sequence[tuple[F64, F64, F64]], n_views: int,
                     fixed: _Fixed | None = None, *, ranges: F64 | None = None,
                     weights: F64 | None = None,
                     start: _PoseEffect | None = None) -> _PoseEffect:
    """:class:`_PoseEffect` from per-view ``(residual, C, G)`` by maximum likelihood or,
    with ``fixed`` (the linearised rest of the problem), by restricted maximum likelihood:
    the likelihood of the residuals after the fitted parameters -- plate poses and
    transforms absorb part of each view's error, which plain ML would not see [1]_.

    ``ranges`` (per block, m): the plate error's variances scale as
    ``(range / r_ref)^gamma`` with ``gamma`` estimated too (when the ranges differ by
    more than 10 %); ``weights`` ``(n_blocks, 6)``: the views' Student-t weights ``λ``
    (held fixed here, see :meth:`_Problem.refit_effect`); ``start``: a previous estimate
    to start from (one local search instead of several).

    References
    ----------
    .. [1] D. A. Harville, "Maximum likelihood approaches to variance component
       estimation and to related problems", JASA 72, 1977.
    """
    from scipy.optimize import minimize

    if not blocks:
        return _PoseEffect()
    nb = len(blocks)
    r_ref = 1.0
    lrel = np.zeros(nb)
    fit_gamma = False
    if ranges is not None and nb >= 3:
        rg = np.maximum(np.asarray(ranges, np.float64), 1e-6)
        r_ref = float(np.exp(np.mean(np.log(rg))))
        lrel = np.log(rg / r_ref)
        fit_gamma = bool(rg.max() > 1.1 * rg.min())
    nll = _reml_objective(blocks, fixed, lam=weights, lrel=lrel, fit_gamma=fit_gamma)
    lo, hi = math.log(1e-12), math.log(1.0)
    bounds = [(math.log(1e-2), math.log(1e2))] + [(lo, hi)] * 6
    if fit_gamma:
        bounds.append(_GAMMA_BOUNDS)
    g0 = [0.0] if fit_gamma else []
    if start is not None:
        starts = [np.r_[math.log(start.scale), np.log(np.maximum(start.var, 1e-11)),
                        np.clip([start.gamma], *_GAMMA_BOUNDS) if fit_gamma else []]]
    else:
        # from nearly no plate error and from a moderate one (sd 1 cm / 0.6 deg): the
        # likelihood is not convex, and with a grossly wrong view (a ping fitted 7.6 deg
        # off on the wide-harbour rig) the first start stopped at a local optimum with
        # the plate errors still ~0 and the scale absorbing that view (-3321 against
        # -4424 from the second start)
        starts = [np.r_[0.0, np.full(6, math.log(v0)), g0] for v0 in (1e-7, 1e-4)]
        if fixed is not None:  # also from the plain ML estimate (REML is flat near v = 0)
            ml = _fit_pose_effect(blocks, n_views, ranges=ranges, weights=weights)
            starts.append(np.r_[math.log(ml.scale), np.log(np.maximum(ml.var, 1e-11)),
                                [ml.gamma] if fit_gamma else []])
    theta, f_best = starts[0], nll(starts[0])[0]
    for x0 in starts:
        got = minimize(nll, x0, jac=True, method="L-BFGS-B", bounds=bounds,
                       options={"maxiter": 80 if start is None else 30})
        if got.fun < f_best:
            theta, f_best = got.x, float(got.fun)
    var = np.where(theta[1:7] <= lo + 1e-6, 0.0, np.exp(theta[1:7]))
    if fixed is None:  # the common transform absorbs the mean of the pose errors
        var = var * n_views / max(1, n_views - 1)
    return _PoseEffect(math.exp(theta[0]), var, float(theta[7]) if fit_gamma else 0.0, r_ref)


def _t_weights(blocks: Sequence[tuple[F64, F64, F64]], effect: _PoseEffect, ranges: F64,
               weights: F64, nu: float) -> F64:
    """E-step of the Student-t plate error: per view and component ``j`` with
    ``var_j > 0``, ``λ_j = (nu + 1) / (nu + E[u_j² | r] / (var_j ρ))`` where ``u`` is the
    view's plate error (posterior given its residual ``r`` under the current weights) and
    ``ρ = (range / r_ref)^gamma``."""
    out = np.ones((len(blocks), 6))
    on = effect.var > 0
    for i, (r, c, g) in enumerate(blocks):
        rho = (max(float(ranges[i]), 1e-6) / effect.r_ref) ** effect.gamma
        d = effect.var * rho / weights[i]
        cov = effect.scale * c + (g * d) @ g.T
        try:
            chol = np.linalg.cholesky(0.5 * (cov + cov.T))
        except np.linalg.LinAlgError:
            continue
        gw = np.linalg.solve(chol, g)  # L⁻¹ G
        zw = np.linalg.solve(chol, r)
        m = d * (gw.T @ zw)  # posterior mean of u
        p_diag = d - d * d * np.einsum("ij,ij->j", gw, gw)  # posterior variances
        delta = (m * m + np.clip(p_diag, 0.0, None)) / np.where(on, effect.var * rho, 1.0)
        out[i] = np.where(on, (nu + 1.0) / (nu + delta), 1.0)
    return out


def _rodrigues_many(rv: F64) -> F64:
    """Rotation matrices (n, 3, 3) of rotation vectors (n, 3)."""
    th = np.linalg.norm(rv, axis=1)
    k = rv / np.where(th > 1e-12, th, 1.0)[:, None]
    kx = np.zeros((rv.shape[0], 3, 3))
    kx[:, 0, 1], kx[:, 0, 2], kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    kx[:, 1, 0], kx[:, 2, 0], kx[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s, c = np.sin(th)[:, None, None], (1.0 - np.cos(th))[:, None, None]
    return np.eye(3)[None] + s * kx + c * (kx @ kx)


@dataclass
class _Problem:
    """The joint problem; residual rows per view: each camera's ``2n`` reprojection
    errors, then the sonar's ``2n`` whitened ``(Δbearing, Δrange)`` and ``n`` aperture
    excesses; last the principal-point priors."""

    cams: list[str]
    intr: dict[str, CameraIntrinsics]
    views: list[View]
    model: TargetModel
    half_aperture: float
    frozen: frozenset[str] = frozenset()
    cam_mask: dict[tuple[int, str], NDArray[np.bool_]] = field(default_factory=dict)
    son_mask: dict[int, NDArray[np.bool_]] = field(default_factory=dict)
    cam_scale: dict[str, float] = field(default_factory=dict)
    effect: _PoseEffect = field(default_factory=_PoseEffect)
    #: diagonal variance terms of the last covariance (see :func:`_solve_nonlinear`)
    cov_terms: dict[str, F64] = field(default_factory=dict)
    #: per camera the covariance of its (roll, pitch, yaw, position) given the plate poses
    #: in the sonar frame (see :func:`_solve_nonlinear`)
    camera_given_plates: dict[str, F64] = field(default_factory=dict)
    #: Student-t degrees of freedom of the per-view plate error (``inf``: Gaussian).
    nu: float = PLATE_ERROR_NU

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

    def jacobian(self, x: F64) -> F64:
        """Dense forward-difference Jacobian of :meth:`residuals` (scipy's ``2-point``
        steps), the columns whose rows do not overlap perturbed together: every camera
        parameter alone, each of the six pose parameters of all views at once -- about
        ``2 * 14 + 6`` residual evaluations instead of one per parameter.

        Dense, because the trust-region steps are solved exactly (SVD, ``tr_solver=
        "exact"``): see :func:`_solve_nonlinear`.
        """
        groups = self._groups
        f0 = self.residuals(x)
        out = np.zeros((f0.size, x.size))
        sign = np.where(x >= 0, 1.0, -1.0)
        h = _FD_STEP * sign * np.maximum(1.0, np.abs(x))
        for cols, rows in groups:
            xp = x.copy()
            xp[cols] += h[cols]
            dx = xp[cols] - x[cols]  # the step actually taken (rounding)
            df = self.residuals(xp) - f0
            for c, r, d in zip(cols, rows, dx, strict=True):
                out[r, c] = df[r] / d
        return out

    def set_groups(self, sparsity: Any) -> None:
        """Column groups of :meth:`jacobian` from the Jacobian's sparsity pattern: greedy,
        a column joins the first group none of whose columns shares a row with it."""
        csc = sparsity.tocsc()
        groups: list[tuple[list[int], list[NDArray[np.intp]], set[int]]] = []
        for c in range(csc.shape[1]):
            rows = csc.indices[csc.indptr[c]:csc.indptr[c + 1]].astype(np.intp)
            rs = set(rows.tolist())
            for cols, rlist, used in groups:
                if used.isdisjoint(rs):
                    cols.append(c)
                    rlist.append(rows)
                    used |= rs
                    break
            else:
                groups.append(([c], [rows], set(rs)))
        self._groups = [(np.array(c, np.intp), r) for c, r, _u in groups]

    def prepare(self) -> None:
        """Plane coordinates of every observation, the row layout and the base weights."""
        self._obj: dict[tuple[int, str], F64] = {}
        self._base: dict[int, F64] = {}
        self._range: dict[int, float] = {}
        self._diag: dict[int, F64] = {}
        self._white: dict[int, tuple[NDArray[np.intp], F64]] = {}
        self._g: dict[int, F64] = {}
        self._view_rows: dict[tuple[int, str], slice] = {}
        cam_parts: dict[str, list[tuple[int, F64, F64, F64, slice]]] = {c: [] for c in self.cams}
        son_parts: list[tuple[int, F64, slice]] = []
        r0 = 0
        for k, v in enumerate(self.views):
            for c in self.cams:
                cv_ = v.cameras.get(c)
                if cv_ is not None and len(cv_.ids):
                    self._obj[(k, c)] = self.model.corner_xyz(cv_.ids)
                    n = len(cv_.ids)
                    self._view_rows[(k, c)] = slice(r0, r0 + 2 * n)
                    cam_parts[c].append((k, self._obj[(k, c)], cv_.uv, cv_.sigma_px,
                                         self._view_rows[(k, c)]))
                    r0 += 2 * n
            if v.sonar is not None and len(v.sonar.ids):
                self._obj[(k, "")] = self.model.corner_xyz(v.sonar.ids)
                self._base[k] = v.sonar.base_covariance()
                self._range[k] = float(np.mean(v.sonar.range_m))
                self._diag[k] = np.diag(np.r_[np.square(v.sonar.sigma_bearing_rad),
                                              np.square(v.sonar.sigma_range_m)])
                n = len(v.sonar.ids)
                self._view_rows[(k, "")] = slice(r0, r0 + 3 * n)
                son_parts.append((k, self._obj[(k, "")], self._view_rows[(k, "")]))
                r0 += 3 * n
        self._n_rows = r0 + 2 * sum(1 for c in self.cams if c not in self.frozen)
        # concatenated per camera / for the sonar, for one vectorised pass
        self._cam_cat = {}
        for c, parts in cam_parts.items():
            if not parts:
                continue
            self._cam_cat[c] = (
                np.concatenate([np.full(len(o), k) for k, o, _u, _s, _r in parts]),
                np.concatenate([o for _k, o, _u, _s, _r in parts]),
                np.concatenate([u for _k, _o, u, _s, _r in parts]),
                np.concatenate([s for _k, _o, _u, s, _r in parts]),
                np.concatenate([np.arange(r.start, r.stop) for _k, _o, _u, _s, r in parts]))
        self._son_k = np.concatenate([np.full(len(o), k) for k, o, _r in son_parts]) \
            if son_parts else np.zeros(0, int)
        self._son_obj = np.concatenate([o for _k, o, _r in son_parts]) if son_parts \
            else np.zeros((0, 3))
        meas = []
        self._son_b = np.concatenate([self.views[k].sonar.bearing_rad  # type: ignore[union-attr]
                                      for k, _o, _r in son_parts]) if son_parts else np.zeros(0)
        self._son_r = np.concatenate([self.views[k].sonar.range_m  # type: ignore[union-attr]
                                      for k, _o, _r in son_parts]) if son_parts else np.zeros(0)
        # sonar rows: per view [bearings (n), ranges (n)] whitened, then n aperture rows
        b_rows, r_rows, a_rows, a_on = [], [], [], []
        for k, o, r in son_parts:
            n = len(o)
            b_rows.append(np.arange(r.start, r.start + n))
            r_rows.append(np.arange(r.start + n, r.start + 2 * n))
            a_rows.append(np.arange(r.start + 2 * n, r.start + 3 * n))
            a_on.append(np.full(n, bool(self.views[k].sonar.in_aperture)))  # type: ignore[union-attr]
            meas.append(np.r_[b_rows[-1], r_rows[-1]])
        self._son_meas_rows = np.concatenate(meas) if meas else np.zeros(0, int)
        self._aperture_rows = np.concatenate(a_rows) if a_rows else np.zeros(0, int)
        self._aperture_on = np.concatenate(a_on) if a_on else np.zeros(0, bool)
        # position of each view's [bearings, ranges] inside the concatenated raw vector
        self._son_slices: dict[int, NDArray[np.intp]] = {}
        off = 0
        n_tot = self._son_b.size
        for k, o, _r in son_parts:
            n = len(o)
            self._son_slices[k] = np.r_[np.arange(off, off + n), n_tot + np.arange(off, off + n)]
            off += n
        self._son_rows_of = {k: np.r_[b, r] for (k, _o, _r), b, r in zip(son_parts, b_rows,
                                                                         r_rows, strict=True)}
        self.update_weights()

    def update_weights(self) -> None:
        """Whitening of every sonar view (block-diagonal, from its inliers and the current
        error model) and the concatenated camera masks."""
        from scipy.sparse import coo_matrix

        rows, cols, vals = [], [], []
        for k, base in self._base.items():
            m = self.son_mask.get(k)
            n = base.shape[0] // 2
            keep = np.ones(n, bool) if m is None else m
            sel = np.r_[np.flatnonzero(keep), n + np.flatnonzero(keep)].astype(np.intp)
            g = self._g.get(k, np.zeros((2 * n, 6)))
            cov = self.view_covariance(k, self.effect, base, g)[np.ix_(sel, sel)]
            w = _whitener(cov) if sel.size else np.zeros((0, 0))
            self._white[k] = (sel, w)
            out_rows = self._son_rows_of[k][:sel.size]
            in_cols = self._son_slices[k][sel]
            rr, cc = np.meshgrid(out_rows, in_cols, indexing="ij")
            rows.append(rr.ravel())
            cols.append(cc.ravel())
            vals.append(w.ravel())
        n_raw = 2 * self._son_b.size
        self._son_w = coo_matrix(
            (np.concatenate(vals) if vals else np.zeros(0),
             (np.concatenate(rows) if rows else np.zeros(0, int),
              np.concatenate(cols) if cols else np.zeros(0, int))),
            shape=(self._n_rows, n_raw)).tocsr()
        self._cam_m = {c: np.concatenate([self.cam_mask[(k, c)] for k in np.unique(cat[0])])
                       for c, cat in self._cam_cat.items()}

    def view_covariance(self, k: int, effect: _PoseEffect, base: F64, g: F64) -> F64:
        """View ``k``'s sonar error covariance under ``effect`` (its range scaling and
        Student-t weights)."""
        return effect.covariance(base, g, effect.factor(k, self._range[k]))

    def _view_poses(self, x: F64) -> tuple[F64, F64]:
        nc = len(self.cams)
        q = x[_NP * nc:].reshape(-1, 6)
        return _rodrigues_many(q[:, :3]), q[:, 3:]

    def sonar_points(self, x: F64) -> dict[int, F64]:
        rs, ts = self._view_poses(x)
        return {k: self._obj[(k, "")] @ rs[k].T + ts[k] for k in self._base}

    def view_sonar_points(self, x: F64, k: int) -> F64:
        """View ``k``'s sonar corners in the sonar frame for parameters ``x``."""
        q = x[_NP * len(self.cams) + 6 * k:][:6]
        return self._obj[(k, "")] @ _rodrigues_many(q[None, :3])[0].T + q[3:]

    def sonar_raw(self, k: int, ps: F64) -> F64:
        """``[Δbearing..., Δrange...]`` (rad, m) of view ``k`` for its points ``ps``."""
        s = self.views[k].sonar
        assert s is not None
        th, rg, _ = _polar(ps)
        return np.r_[np.angle(np.exp(1j * (th - s.bearing_rad))), rg - s.range_m]

    def refit_effect(self, x: F64, jac: Any = None, *, own_sigmas: bool = False,
                     gaussian: bool = False) -> _PoseEffect:
        """Estimate the sonar error model from the residuals at ``x`` and re-weight; with
        ``jac`` (the problem's Jacobian at ``x``) by REML (see :func:`_fit_pose_effect`).
        ``own_sigmas``: with the views' sigmas as ``C`` instead of their covariances, and
        only return the model (no re-weighting); ``gaussian``: the plain Gaussian model
        (no range growth, no Student-t weights), only returned too."""
        bases = self._diag if own_sigmas else self._base
        blocks = []
        ks: list[int] = []
        nc = len(self.cams)
        cols, jacs = [], []
        for k, ps in self.sonar_points(x).items():
            self._g[k] = _pose_effect_jacobian(ps)
            m = self.son_mask[k]
            if m.sum() < 3:
                continue
            n = m.size
            sel = np.r_[np.flatnonzero(m), n + np.flatnonzero(m)]
            raw = self.sonar_raw(k, ps)
            blocks.append((raw[sel], bases[k][np.ix_(sel, sel)], self._g[k][sel]))
            ks.append(k)
            if jac is not None:  # d raw / d (this view's pose), central differences
                c0 = _NP * nc + 6 * k
                jk = np.empty((sel.size, 6))
                for j in range(6):
                    h = 1e-6 if j < 3 else 1e-6 * max(1.0, float(np.abs(x[c0 + 3:c0 + 6]).max()))
                    xp, xm = x.copy(), x.copy()
                    xp[c0 + j] += h
                    xm[c0 + j] -= h
                    pp = self.view_sonar_points(xp, k)
                    pm = self.view_sonar_points(xm, k)
                    jk[:, j] = (self.sonar_raw(k, pp) - self.sonar_raw(k, pm))[sel] / (2 * h)
                cols.append(np.arange(c0, c0 + 6))
                jacs.append(jk)
        fixed = None
        if jac is not None:
            from scipy.sparse import csr_matrix

            jm = csr_matrix(jac)
            r = self.residuals(x)
            other = np.ones(jm.shape[0], bool)
            other[self._son_meas_rows] = False
            other[self._aperture_rows] = False
            jc = jm[np.flatnonzero(other)]
            a = np.asarray((jc.T @ jc).toarray(), np.float64)
            active = np.flatnonzero((np.diag(a) > 0) | np.isin(np.arange(a.shape[0]),
                                                               np.concatenate(cols)))
            fixed = _Fixed(a, np.asarray(jc.T @ r[other], np.float64).ravel(),
                           float(r[other] @ r[other]), active, cols, jacs)
        rk = np.array([self._range[k] for k in ks])
        # the range growth and the Student-t weights need views enough to be estimated
        rich = not gaussian and len(blocks) >= MIN_VIEWS_ROBUST
        effect = _fit_pose_effect(blocks, len(blocks), fixed, ranges=rk if rich else None)
        if not rich:
            return effect if gaussian else self._set_effect(effect, own_sigmas)
        if fixed is not None and math.isfinite(self.nu) and np.any(effect.var > 0):
            # Student-t plate errors by EM: the views' weights from their plate errors'
            # posteriors, the variances again with the weights held, until they settle
            lam = np.ones((len(blocks), 6))
            for _ in range(_EM_ITERATIONS):
                new = _t_weights(blocks, effect, rk, lam, self.nu)
                done = float(np.max(np.abs(np.log(new / lam)))) < 0.02
                lam = new
                effect = _fit_pose_effect(blocks, len(blocks), fixed, ranges=rk,
                                          weights=lam, start=effect)
                if done:
                    break
            effect.weights = {k: lam[i] for i, k in enumerate(ks)}
            effect.nu = self.nu
        return self._set_effect(effect, own_sigmas)

    def _set_effect(self, effect: _PoseEffect, own_sigmas: bool) -> _PoseEffect:
        if not own_sigmas:
            self.effect = effect
            self.update_weights()
        return effect

    def _sonar_row_blocks(self) -> Iterator[tuple[int, NDArray[np.intp], F64, NDArray[np.intp],
                                                  F64]]:
        """Per sonar view in play: ``(k, sel, W, rows, G)`` -- its kept measurement indices,
        its current whitener, its rows in the residual vector and its plate-effect
        Jacobian on all of its measurements."""
        for k in self._base:
            sel, w_now = self._white[k]
            if not sel.size:
                continue
            n = self._base[k].shape[0] // 2
            yield (k, sel, w_now, self._son_rows_of[k][:sel.size],
                   self._g.get(k, np.zeros((2 * n, 6))))

    def rewhiten(self, jac: F64, effect: _PoseEffect) -> F64:
        """``jac`` (dense, whitened by the current model) with the sonar rows whitened by
        ``effect`` over the views' own sigmas instead."""
        out = jac.copy()
        for k, sel, w_now, rows, g in self._sonar_row_blocks():
            raw = np.linalg.solve(w_now, jac[rows])
            cov = self.view_covariance(k, effect, self._diag[k], g)[np.ix_(sel, sel)]
            out[rows] = _whitener(cov) @ raw
        return out

    def sandwich_jac(self, jac: F64, effect: _PoseEffect,
                     pooled: tuple[int, ...] = tuple(range(6))) -> F64:
        """``jac`` (dense, whitened by the current model ``W``) with each sonar view's rows
        ``W J`` replaced by ``(W L)ᵀ W J``, ``L Lᵀ`` the view's covariance under the
        meat's error model: the middle of the sandwich ``H⁻¹ (J_Sᵀ J_S) H⁻¹`` -- the
        covariance of the weighted estimate when that model is the true one.

        The meat's model: the plate-error components ``pooled`` (indices into ``(rx, ry,
        rz, tx, ty, tz)``) with ``effect``'s variances, the same for every view (no range
        growth, no Student-t weights); the others with the current model's per-view
        variances (:meth:`view_covariance`). All six pooled (default): ``effect``'s scale
        on the views' own covariances too."""
        out = jac.copy()
        pool = np.zeros(6, bool)
        pool[list(pooled)] = True
        for k, sel, w_now, rows, g in self._sonar_row_blocks():
            if pool.all():
                cov = effect.covariance(self._base[k], g)
            else:
                v = np.where(pool, effect.var,
                             self.effect.var * self.effect.factor(k, self._range[k]))
                cov = self.effect.scale * self._base[k] + (g * v) @ g.T
            lc = np.linalg.inv(_whitener(cov[np.ix_(sel, sel)]))  # L with L Lᵀ = cov
            out[rows] = (w_now @ lc).T @ jac[rows]
        return out

    def refit_camera_scale(self, x: F64) -> None:
        """Per camera, the reduced chi-square of its reprojection residuals."""
        r = self.residuals(x)
        for c, cat in self._cam_cat.items():
            rows = cat[4]
            n_obs = 2 * int(self._cam_m[c].sum())
            n_views = int(np.unique(cat[0]).size)
            dof = max(1.0, n_obs - 3.0 * n_views - (0 if c in self.frozen else _NP))
            self.cam_scale[c] = self.cam_scale.get(c, 1.0) * math.sqrt(
                max(float(np.sum(r[rows] ** 2)) / dof, 1e-6))

    def mark_outliers(self, x: F64) -> None:
        """Camera corners beyond :data:`OUTLIER_SIGMA` (scaled) and sonar corners beyond
        it conditionally on the view's other corners (the error model's covariance)."""
        r_all = self.residuals(x)
        for key, rows in self._view_rows.items():
            if key[1]:
                d = r_all[rows].reshape(-1, 2)
                self.cam_mask[key] = np.hypot(d[:, 0], d[:, 1]) < OUTLIER_SIGMA
        for k, ps in self.sonar_points(x).items():
            raw = self.sonar_raw(k, ps)
            n = raw.size // 2
            cov = self.view_covariance(k, self.effect, self._base[k],
                                       self._g.get(k, np.zeros((2 * n, 6))))
            w = _whitener(cov)
            prec = w.T @ w
            u = prec @ raw
            stat = np.empty(n)
            for i in range(n):
                ii = [i, n + i]
                stat[i] = math.sqrt(max(0.0, float(u[ii] @ np.linalg.solve(
                    prec[np.ix_(ii, ii)], u[ii]))))
            self.son_mask[k] = stat < OUTLIER_SIGMA
        self.update_weights()

    def covariance_rows(self, n_rows: int) -> NDArray[np.bool_]:
        """Rows that are measurements or priors (not the one-sided aperture constraint)."""
        keep = np.ones(n_rows, bool)
        keep[self._aperture_rows] = False
        return keep

    def residuals(self, x: F64) -> F64:
        out = np.zeros(self._n_rows)
        rs, ts = self._view_poses(x)
        for i, c in enumerate(self.cams):
            if c not in self._cam_cat:
                continue
            vk, obj, uv, sig, rows = self._cam_cat[c]
            p = x[_NP * i:_NP * i + _NP]
            r = euler_to_matrix(float(p[0]), float(p[1]), float(p[2])) @ CAMERA_FROM_BODY
            k0 = self.intr[c]
            km, dist = ((k0.camera_matrix, k0.dist_coeffs) if c in self.frozen
                        else _intr_from(k0, p))
            ps = np.einsum("nij,nj->ni", rs[vk], obj) + ts[vk]
            pc = (ps - p[3:6]) @ r  # r.T @ (ps - t)
            pc[:, 2] = np.maximum(pc[:, 2], 1e-3)
            img, _ = cv2.projectPoints(pc.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), km, dist)
            d = (np.asarray(img).reshape(-1, 2) - uv) / (sig[:, None] * self.cam_scale.get(c, 1.0))
            out[rows] = np.where(self._cam_m[c][:, None], d, 0.0).reshape(-1)
        if self._son_b.size:
            ps = np.einsum("nij,nj->ni", rs[self._son_k], self._son_obj) + ts[self._son_k]
            th, rg, el = _polar(ps)
            raw = np.r_[np.angle(np.exp(1j * (th - self._son_b))), rg - self._son_r]
            out += self._son_w @ raw
            ex = np.clip(np.abs(el) - self.half_aperture, 0.0, None) / APERTURE_SCALE_RAD
            out[self._aperture_rows] = np.where(self._aperture_on, ex, 0.0)
        r0 = self._n_rows - 2 * sum(1 for c in self.cams if c not in self.frozen)
        for i, c in enumerate(self.cams):
            if c not in self.frozen:
                w, h = self.intr[c].image_size
                p = x[_NP * i:_NP * i + _NP]
                out[r0:r0 + 2] = [(p[8] - (w - 1) / 2) / (PRINCIPAL_POINT_PRIOR * w),
                                  (p[9] - (h - 1) / 2) / (PRINCIPAL_POINT_PRIOR * h)]
                r0 += 2
        return out


def _solve_nonlinear(cams: list[str], intr: dict[str, CameraIntrinsics], views: list[View],
                     model: TargetModel, sonar: SonarCalibration,
                     inits: dict[str, Extrinsics], poses: dict[str, dict[int, tuple[F64, F64]]],
                     frozen: frozenset[str] = frozenset(),
                     ) -> tuple[dict[str, Extrinsics], dict[int, tuple[F64, F64]], _Problem]:
    from scipy.optimize import least_squares

    use = [v for v in views if any(v.index in poses[c] for c in cams)]
    prob = _Problem(cams, intr, use, model, sonar.vertical_aperture_rad / 2, frozen,
                    nu=PLATE_ERROR_NU)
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
    prob.set_groups(prob.sparsity(x.size))
    # the trust-region steps are solved exactly (dense SVD of the Jacobian: a few hundred
    # parameters at most). The sparse LSMR inner solve stalls along the weakly observable
    # pitch/height direction (rotation about the sonar's x axis, the elevation being
    # lost): with scipy's default regularised LSMR it left a deterministic pitch error of
    # ~1 deg; unregularised and tight, the 28 article poses converged (in ~60 evaluations
    # of each pass), but a weak set (10 poses at 640x360) hit every evaluation cap
    # (120/120/60, and 1200/1200/600) with a translation error of 6.1 cm against 3.9 cm at
    # convergence. Exact steps: 40-80 evaluations for the soft-L1 pass, 4-10 for the
    # others, on both, and the 28 poses' results unchanged (seeds 0-4, <= 0.03 cm).
    opts: dict[str, Any] = {"jac": prob.jacobian, "x_scale": "jac", "method": "trf",
                            "tr_solver": "exact"}
    res = least_squares(prob.residuals, x, loss="soft_l1", f_scale=3.0, max_nfev=200, **opts)
    x = res.x
    # error model of the sonar corners (a rigid plate error common to a view's corners),
    # then outliers conditional on it, the model again from the inliers, and the solve
    prob.refit_effect(x)
    prob.mark_outliers(x)
    prob.refit_effect(x)
    prob.refit_camera_scale(x)
    res = least_squares(prob.residuals, x, loss="linear", max_nfev=100, **opts)
    x = res.x
    prob.refit_camera_scale(x)
    prob.refit_effect(x, res.jac)
    res = least_squares(prob.residuals, x, loss="linear", max_nfev=100, **opts)
    x = res.x
    j = res.jac.toarray() if hasattr(res.jac, "toarray") else np.asarray(res.jac)
    # every residual is whitened by its error model (scales estimated from the data), so
    # the covariance is (JᵀJ)⁻¹ over the measurements and priors -- without the one-sided
    # aperture constraint, which bounds the solution but is no measurement
    keep = prob.covariance_rows(j.shape[0])
    prob.cov_terms = {}
    jk = j[keep]
    h_all = jk.T @ jk
    try:
        h_inv = np.linalg.pinv(h_all)
        cov_all = h_inv.copy()
        prob.cov_terms["model"] = np.diag(cov_all).copy()
        if any(v.sonar is not None and v.sonar.covariance is not None for v in use):
            # a given covariance can claim more than the corners hold (a detector's model
            # fixes what it assumes): never report less than the views' own sigmas plus
            # the per-view error estimated from the data would give
            alt = prob.refit_effect(x, res.jac, own_sigmas=True)
            jb = prob.rewhiten(j, alt)[keep]
            var_b = np.diag(np.linalg.pinv(jb.T @ jb))
            prob.cov_terms["own_sigmas"] = var_b
            cov_all = cov_all + np.diag(np.clip(var_b - np.diag(cov_all), 0.0, None))
        if prob.effect.weights or prob.effect.gamma != 0.0:
            # the range growth and the Student-t weights are a model too: never report
            # less than the sandwich covariance of this weighted estimate would be if the
            # plate errors the detector does not measure -- its plate's tilt (rotation
            # about the sonar's x and y: it assumes a vertical plate) and its height --
            # were plain Gaussian (their REML estimate, one variance for all views).
            # Measured on 4 automatic seeds, the t model's own sigma of tz was about half
            # the error's scatter (a common part of the plate-height errors, +2 cm over
            # 221 poses, that no per-view weighting removes), and its tilt variance comes
            # out 0 (the detector's covariance has none along the tilt pattern). The
            # components the sonar measures directly -- the plate's rotation about the
            # vertical, its lateral and range position -- keep the t model: pooled
            # Gaussian there, the floor put the yaw sigma at 0.25-0.33 deg against errors
            # of 0.02-0.23 deg (RMS ~0.1) on the five article seeds (PLATE_FLOOR_POOLED)
            gauss = prob.refit_effect(x, res.jac, gaussian=True)
            js = prob.sandwich_jac(j, gauss, PLATE_FLOOR_POOLED)[keep]
            var_s = np.diag(h_inv @ (js.T @ js) @ h_inv)
            prob.cov_terms["gaussian_sandwich"] = var_s
            cov_all = cov_all + np.diag(np.clip(var_s - np.diag(cov_all), 0.0, None))
    except np.linalg.LinAlgError:
        cov_all = None
    # each camera's transform given the sonar-frame plate poses: the sonar rows depend on
    # the plate poses only, so this is the camera rows' information on the camera's own
    # parameters (with its intrinsics): what a correction of the plate poses (the
    # footprint refinement) leaves of the camera's own uncertainty
    try:
        prob.camera_given_plates = {
            c: np.asarray(np.linalg.pinv(h_all[_NP * i:_NP * i + _NP, _NP * i:_NP * i + _NP]
                                         )[:6, :6], np.float64) for i, c in enumerate(cams)}
    except np.linalg.LinAlgError:  # SVD did not converge: no own share is added
        prob.camera_given_plates = {}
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


#: Camera-informed check of the detected sonar corners (:func:`_recheck_sonar`): a view
#: whose corners differ from the ones the first solve predicts (cameras + transform) by
#: more than this RMS of the differences over the detector's sigmas is re-detected,
#: seeded at the predicted plate pose. Measured on the 200-sample sets after the first
#: solve: good pings 0.04-0.8 (wide harbour) and up to 2.5 (article seed 0, a far plate
#: 6 cm off in range, within its sigma's tail); the harbour's noise fit (ping 27: 7.9 deg
#: and 63 cm off) 12.
RECHECK_Z = 3.0


def _corner_z(sv: SonarView, pose: tuple[F64, F64], model: TargetModel) -> float:
    """RMS over a sonar view's corners (bearings and ranges) of their differences from
    the corners of the plate at ``pose`` (sonar frame), each over the view's sigma."""
    r, t = pose
    ps = model.corner_xyz(sv.ids) @ np.asarray(r).T + np.asarray(t)
    th, rg, _ = _polar(ps)
    db = np.angle(np.exp(1j * (np.asarray(sv.bearing_rad) - th)))
    dr = np.asarray(sv.range_m) - rg
    sd = np.sqrt(np.clip(np.diag(sv.base_covariance()), 1e-30, None))
    n = len(sv.ids)
    z = np.r_[db / sd[:n], dr / sd[n:]]
    return float(np.sqrt(np.mean(z ** 2))) if z.size else 0.0


def _second_solve_unfit(views: Sequence[View]) -> str | None:
    """Why the re-checked views cannot be calibrated again (the minimums the first solve
    was held to), or None."""
    son = [v for v in views if v.sonar is not None and len(v.sonar.ids) >= 3]
    if len(son) < 2:
        return f"only {len(son)} view(s) with sonar corners, at least 2 needed"
    n_corr = sum(len(v.sonar.ids) for v in son if v.sonar is not None)
    if n_corr < 6:
        return f"only {n_corr} sonar correspondences, at least 6 needed"
    return None


def _recheck_sonar(views: list[View], ph: Mapping[int, tuple[F64, F64]], model: TargetModel,
                   phantom: Phantom, recover: bool = False
                   ) -> tuple[list[View], dict[str, Any]]:
    """Check every detected sonar view (one that keeps its raw ping) against the first
    solve: its corners' RMS normalised difference from the plate the cameras and the
    transform place (``ph``, :func:`_corner_z`) above :data:`RECHECK_Z` marks a doubtful
    detection (a noise fit, or the wrong one of two basins). The ping is then re-detected
    seeded at that plate pose
    (:func:`~sonoptic.calibration.sonar_corners.detect_sonar_corners` ``plate_pose``:
    a local fit of the ping's own footprint, with the detector's validity tests); the
    new corners replace the old when they are found and agree within
    :data:`RECHECK_Z`, otherwise the view's sonar corners are left out -- never
    guessed. With ``recover``, a view whose ping the blind detector found no plate in
    (``View.sonar_ping``) is tried the same way at its plate pose and gains the corners
    on the same terms (off by default: on the article seeds 6 and 7 it found the one
    missing ping each, found fraction 0.964 -> 1, but the translation went 1.85/1.89 ->
    1.88/1.90 and 0.35/0.28 -> 0.47/0.46 cm).
    Returns the views (copies where changed) and ``{"replaced": [...], "excluded":
    [...], "recovered": [...], "z": {index: z}}`` (view indices; ``z`` of the doubtful
    views before)."""
    import dataclasses

    from sonoptic.calibration.sonar_corners import detect_sonar_corners

    def at_plate(frame: SonarFrame, pose: tuple[F64, F64]) -> SonarView | None:
        """The ping re-detected seeded at the cameras' plate ``pose``, when found with
        at least 3 corners that agree with it within RECHECK_Z; else None."""
        try:
            det = detect_sonar_corners(frame, phantom=phantom, plate_pose=pose)
        except (CalibrationError, ValueError, np.linalg.LinAlgError):
            return None
        if not det.found or len(det.ids) < 3:
            return None
        cand = SonarView.from_detection(det, frame)
        return cand if _corner_z(cand, pose, model) <= RECHECK_Z else None

    out: list[View] = []
    info: dict[str, Any] = {"replaced": [], "excluded": [], "recovered": [], "z": {}}
    for v in views:
        sv = v.sonar
        ping = getattr(v, "sonar_ping", None)  # (views pickled before the field: none)
        if recover and sv is None and ping is not None and v.index in ph:
            # a ping the blind detector found no plate in: tried at the cameras' plate
            cand = at_plate(ping, ph[v.index])
            if cand is not None:
                info["recovered"].append(v.index)
                out.append(dataclasses.replace(v, sonar=cand, sonar_ping=None))
            else:
                out.append(v)
            continue
        if (sv is None or sv.frame is None or sv.in_aperture or v.index not in ph
                or not len(sv.ids)):
            out.append(v)
            continue
        z = _corner_z(sv, ph[v.index], model)
        if not z > RECHECK_Z:
            out.append(v)
            continue
        info["z"][v.index] = z
        new = at_plate(sv.frame, ph[v.index])
        info["replaced" if new is not None else "excluded"].append(v.index)
        out.append(dataclasses.replace(v, sonar=new))
    return out, info


#: Largest footprint correction accepted (translation m, rotation rad): beyond it the
#: first solve is kept (a correction that large means the pings were fitted off the plate).
MAX_FOOTPRINT_SHIFT_M = 0.15
MAX_FOOTPRINT_ROTATION_RAD = math.radians(1.0)
#: ``footprint_yaw="ratio"`` (the rule before ``"refit"``): the refinement also fits the
#: rotation about the sonar's z axis only when the solve's sigma of it exceeds this many
#: times the footprints'. Chosen when the solve's yaw sigma was 3-4x too large (the
#: covariance floor pooled the plate's rotation, see PLATE_FLOOR_POOLED); with the honest
#: sigma it never refits on the article poses, and their solve yaw errors (RMS 0.16 deg
#: over 10 seeds) are worse than the footprints' (0.09-0.10 deg).
YAW_REFIT_RATIO = 5.0
#: ``footprint_yaw`` modes of the refinement: ``"refit"`` (the default,
#: :data:`FOOTPRINT_YAW_DEFAULT`): always fit the yaw with the translation (re-centred,
#: :data:`FOOTPRINT_RECENTRE`) and take the footprints' value and covariance -- the
#: solve's yaw comes from the corners the detector fitted to the same pings, one ping at
#: a time, so the two are not independent estimates to be combined, and the footprints
#: hold the pings' whole information (10 automatic seeds of the article poses, camera1:
#: footprint yaw errors RMS 0.088 deg against its sigma 0.08-0.09 deg, the solve's RMS
#: 0.16 deg); ``"ratio"``: held unless the solve's sigma is :data:`YAW_REFIT_RATIO` times
#: the footprints' (the rule before); ``"combine"``: fitted and combined with the solve's
#: by both covariances as if independent (``FootprintCorrection.with_rotation_prior``;
#: measured, its yaw sigma is too small: within 2 sigma on 13 of 20 estimates).
FOOTPRINT_YAW_MODES = ("refit", "ratio", "combine")
FOOTPRINT_YAW_DEFAULT = "refit"
#: Re-centrings of the footprint fit when it fits the yaw (``"refit"``, the default, and
#: ``"combine"``): its stages rebuilt at the corrected poses, since one fit is anchored to
#: its starting yaw.
FOOTPRINT_RECENTRE = 3
#: The refinement's pitch rule (``"refit"`` and ``"ratio"``): the rotation about the
#: sonar's x axis (the camera's pitch) is held from the solve unless the solve's sigma of
#: it exceeds this many times the sigma the footprints would give it (their sandwich with
#: ``rx`` fitted too, at the first fit's solution); then it is fitted with the yaw and the
#: translation, and the footprints' value and covariance are taken (the solve's pitch
#: comes from the corners the detector fitted to the same pings: not an independent
#: estimate to be combined). Measured: on the ten article seeds the solve's sigma is
#: 0.20-0.53 deg against the footprints' ~0.46-0.49 deg, never refitted; on the wide
#: harbour with its wrong sonar fit of ping 27 kept (solve 1.9 deg, footprints 0.26) it
#: is refitted (pitch 0.43 -> 0.17 deg, translation sigma 15 -> 3.8 cm, but tz, which
#: trades with pitch along the range spread, +3.4 cm), after the sonar check (solve
#: 0.38 deg) held. A ratio of 1 refits it there too and gave 2.16 / 2.20 cm against
#: 1.41 / 1.53 cm held (both within the ~4 cm sigma of tz).
PITCH_REFIT_RATIO = 2.0


def _rotvec_jacobian(ext: Extrinsics) -> F64:
    """``d(rotation vector, sonar frame) / d(roll, pitch, yaw)`` at ``ext``."""
    p = _euler_of(ext)
    r0 = ext.rotation
    j = np.zeros((3, 3))
    for i in range(3):
        q = p.copy()
        q[i] += 1e-6
        sk = Extrinsics.from_camera_euler(float(q[0]), float(q[1]), float(q[2]),
                                          q[3:]).rotation @ r0.T
        j[:, i] = 0.5 * np.array([sk[2, 1] - sk[1, 2], sk[0, 2] - sk[2, 0],
                                  sk[1, 0] - sk[0, 1]]) / 1e-6
    return j


def _pitch_sigmas(corr: FootprintCorrection, c_rot: Mapping[str, F64]) -> tuple[float, float]:
    """``(solve, footprints)`` standard deviations of the rotation about the sonar's x
    axis: the solve's largest over the cameras (rotation-vector covariance ``c_rot``), the
    footprints' from the fit ``corr``'s sandwich terms with ``rx`` fitted beside its free
    parameters (inf when it holds no terms)."""
    sd_solve = max((math.sqrt(max(float(c[0, 0]), 0.0)) for c in c_rot.values()),
                   default=0.0)
    if corr.hessian is None or corr.meat is None:
        return sd_solve, math.inf
    fr = np.asarray(corr.free, bool).copy()
    fr[0] = True
    var = float(corr.sandwich([bool(f) for f in fr])[0, 0])
    return sd_solve, math.sqrt(var) if var > 0 else math.inf


def _refit_pitch(corr: FootprintCorrection, frames: Sequence[SonarFrame],
                 plates: Sequence[tuple[F64, F64]], phantom: Phantom, c_rot: Mapping[str, F64]
                 ) -> tuple[FootprintCorrection, dict[str, Any]]:
    """The footprint correction ``corr`` refitted with the rotation about the sonar's x
    axis free too (re-centred, :data:`FOOTPRINT_RECENTRE`) when the solve's sigma of it
    exceeds :data:`PITCH_REFIT_RATIO` times the footprints' (:func:`_pitch_sigmas`);
    otherwise ``corr``; with the two sigmas (deg) for the summary. The refit starts from
    the solve's plate poses again, so its covariance and stage scatter are those of one
    chain of fits. When that refit fails, ``corr`` stands (``info["refit_failed"]``
    says why): the yaw and translation fit it refines had succeeded."""
    from sonoptic.calibration.sonar_direct import fit_footprint_correction

    sd_solve, sd_fp = _pitch_sigmas(corr, c_rot)
    info: dict[str, Any] = {"solve": math.degrees(sd_solve),
                            "footprints": math.degrees(sd_fp) if math.isfinite(sd_fp) else None}
    if corr.free[0] or not sd_solve > PITCH_REFIT_RATIO * sd_fp:
        return corr, info
    fr = np.asarray(corr.free, bool).copy()
    fr[0] = True
    try:
        return fit_footprint_correction(frames, plates, phantom=phantom,
                                        free=[bool(f) for f in fr],
                                        recentre=FOOTPRINT_RECENTRE), info
    except (CalibrationError, np.linalg.LinAlgError, ValueError) as err:
        info["refit_failed"] = str(err)
        return corr, info


def _footprint_refine(exts: dict[str, Extrinsics], ph: dict[int, tuple[F64, F64]],
                      views: Sequence[View], phantom: Phantom,
                      yaw: str = FOOTPRINT_YAW_DEFAULT,
                      own: Mapping[str, F64] | None = None
                      ) -> tuple[dict[str, Extrinsics], dict[int, tuple[F64, F64]],
                                 dict[str, Any]] | None:
    """The camera -> sonar transforms corrected by the raw pings' footprints
    (:func:`~sonoptic.calibration.sonar_direct.fit_footprint_correction`: a rigid
    correction of the solve's sonar-frame plate poses -- cameras + transform -- fitted to
    all pings at once): ``(extrinsics, plate poses, summary entry)``, or None when fewer
    than :data:`MIN_VIEWS_ROBUST` views keep their ping or the fit fails or runs away.

    Covariance: the fitted parameters' (speckle-correlated sandwich, x2 for the model's
    mismatch) plus the held rotation components' error from the solve, propagated
    through their lever on the fitted ones; the held components keep the solve's
    variances. Rotation vector and translation are mapped to the Euler angles and the
    camera's position (its lever ``t_c`` on a rotation error). ``own``: per camera the
    covariance of its ``(roll, pitch, yaw, position)`` given the plate poses
    (``_Problem.camera_given_plates``): the camera's own share, which a correction of
    the plate poses does not touch, added to the fitted components (the held ones keep
    the solve's variances, which include it)."""
    from sonoptic.calibration.sonar_direct import fit_footprint_correction

    use = [v for v in views if v.sonar is not None and getattr(v.sonar, "frame", None)
           is not None and v.index in ph]
    if len(use) < MIN_VIEWS_ROBUST:
        return None
    frames = [v.sonar.frame for v in use if v.sonar is not None]
    plates = [ph[v.index] for v in use]
    # the solve's rotation-vector covariance per camera
    c_rot = {c: (_rotvec_jacobian(e) @ np.asarray(e.covariance, np.float64)[:3, :3]
                 @ _rotvec_jacobian(e).T) for c, e in exts.items()
             if e.covariance is not None}
    if yaw not in FOOTPRINT_YAW_MODES:
        raise CalibrationError(f"footprint_yaw: expected one of {FOOTPRINT_YAW_MODES}, "
                               f"got {yaw!r}")
    combine = yaw == "combine" and bool(c_rot)
    pitch_sd: dict[str, Any] = {}
    try:  # the fit on the pings (a bad ping: scipy's ValueError, a singular system)
        if combine or yaw == "refit":
            corr = fit_footprint_correction(frames, plates, phantom=phantom,
                                            free=(False, False, True, True, True, True),
                                            recentre=FOOTPRINT_RECENTRE)
            if not combine:
                corr, pitch_sd = _refit_pitch(corr, frames, plates, phantom, c_rot)
            d, gain = corr.params, np.zeros(int(corr.free.sum()))
            if combine:
                # one common correction: the gain of the camera whose yaw is least certain
                ref = max(c_rot, key=lambda c: float(c_rot[c][2, 2]))
                d, _cf, _cx, gain = corr.with_rotation_prior(c_rot[ref])
        else:
            # a weak solve's rotation about the sonar's vertical (its yaw) moves the
            # plates sideways through a 5 m lever: when the footprints hold it clearly
            # better, it is fitted too
            sd_solve = max((math.sqrt(max(float(c[2, 2]), 0.0)) for c in c_rot.values()),
                           default=0.0)
            corr = fit_footprint_correction(frames, plates, phantom=phantom,
                                            yaw_sigma_rad=sd_solve,
                                            yaw_ratio=YAW_REFIT_RATIO)
            corr, pitch_sd = _refit_pitch(corr, frames, plates, phantom, c_rot)
            d, gain = corr.params, np.zeros(int(corr.free.sum()))
    except (CalibrationError, np.linalg.LinAlgError, ValueError) as err:
        import warnings

        warnings.warn(f"footprint refinement skipped: {err}", UserWarning, stacklevel=3)
        return None
    fr = corr.free
    if (not np.all(np.isfinite(d)) or not fr[3:].all()
            or np.linalg.norm(d[3:]) > MAX_FOOTPRINT_SHIFT_M
            or np.linalg.norm(d[:3]) > MAX_FOOTPRINT_ROTATION_RAD
            or corr.cost > corr.cost_start):
        return None
    from scipy.spatial.transform import Rotation

    q_rot = np.asarray(Rotation.from_rotvec(d[:3]).as_matrix(), np.float64)
    tau = d[3:]
    held = np.nonzero(~fr)[0]  # rotation components only (the translation is free)
    free = np.nonzero(fr)[0]
    out: dict[str, Extrinsics] = {}
    for c, e in exts.items():
        new = Extrinsics(q_rot @ e.rotation, q_rot @ e.translation_m + tau)
        p = _euler_of(new)
        cov = None
        if e.covariance is not None:
            j_old = _rotvec_jacobian(e)
            c_ww = j_old @ np.asarray(e.covariance, np.float64)[:3, :3] @ j_old.T
            c_h = c_ww[np.ix_(held, held)]
            if combine:
                _d, c_ff, c_fh, _k = corr.with_rotation_prior(c_ww, gain)
            else:
                c_ff = corr.covariance + corr.lever @ c_h @ corr.lever.T
                c_fh = corr.lever @ c_h
            cu = np.zeros((6, 6))  # errors of (rotation vector, plate-pose translation)
            cu[np.ix_(held, held)] = c_h
            cu[np.ix_(free, free)] = c_ff
            cu[np.ix_(free, held)] = c_fh
            cu[np.ix_(held, free)] = c_fh.T
            t_c = new.translation_m
            m = np.zeros((6, 6))
            m[:3, :3] = np.linalg.inv(_rotvec_jacobian(new))
            m[3:, :3] = -np.array([[0.0, -t_c[2], t_c[1]], [t_c[2], 0.0, -t_c[0]],
                                   [-t_c[1], t_c[0], 0.0]])
            m[3:, 3:] = np.eye(3)
            cov = m @ cu @ m.T
            if own is not None and c in own:
                # the camera's own error given the plate poses, on the fitted components
                jn = np.linalg.inv(_rotvec_jacobian(new))
                a_old = np.eye(6)
                a_old[:3, :3] = j_old
                co = a_old @ np.asarray(own[c], np.float64) @ a_old.T  # rotvec, position
                pf = np.diag(fr.astype(np.float64))
                b_new = np.eye(6)
                b_new[:3, :3] = jn
                cov = cov + b_new @ pf @ co @ pf @ b_new.T
            cov = 0.5 * (cov + cov.T)
        out[c] = Extrinsics.from_camera_euler(float(p[0]), float(p[1]), float(p[2]), p[3:],
                                              cov)
    ph2 = {k: (q_rot @ r, q_rot @ t + tau) for k, (r, t) in ph.items()}
    sd = np.sqrt(np.clip(np.diag(corr.covariance), 0.0, None))
    names = ("rx", "ry", "rz", "tx", "ty", "tz")
    info = {"rotation_deg": np.degrees(d[:3]).tolist(), "translation_m": d[3:].tolist(),
            "yaw_mode": yaw, "free": [names[i] for i in free], "n_pings": corr.n_pings,
            "sigma": {names[i]: float(math.degrees(sd[k]) if i < 3 else sd[k])
                      for k, i in enumerate(free)},
            "cost_start": corr.cost_start, "cost": corr.cost, "converged": corr.converged}
    if not corr.converged:
        import warnings

        warnings.warn("footprint refinement: its last fit stopped at its evaluation cap "
                      "before converging (sonar.footprint_refinement.converged)",
                      UserWarning, stacklevel=3)
    if pitch_sd:
        # the pitch rule's two sigmas (PITCH_REFIT_RATIO): the solve's, the footprints'
        info["pitch_sigma_deg"] = pitch_sd
    if combine:
        # the footprints' own yaw and its share in the combined one (1 - K_rz)
        info["footprint_rotation_deg"] = np.degrees(corr.params[:3]).tolist()
        info["footprint_yaw_weight"] = float(1.0 - gain[int(np.sum(fr[:2]))])
    return out, ph2, info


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
    footprint_refine: bool = True,
    footprint_yaw: str = FOOTPRINT_YAW_DEFAULT,
    sonar_recheck: bool = True,
    sonar_recover: bool = False,
) -> CalibrationResult:
    """Calibrate from observations (see the module notes for both methods).

    ``footprint_refine``: after the nonlinear solve, when at least
    :data:`MIN_VIEWS_ROBUST` sonar views keep their raw ping (``SonarView.frame``, as
    :func:`load_dataset_views` does for detected corners), refit the camera -> sonar
    translation to all pings' footprints with the plate poses the cameras give
    (:func:`~sonoptic.calibration.sonar_direct.fit_footprint_correction`; summary key
    ``sonar.footprint_refinement``). ``footprint_yaw``: how its rotation about the sonar's
    z axis is treated, one of :data:`FOOTPRINT_YAW_MODES` (``"refit"``, the default:
    fitted with the translation, the footprints' value and covariance; ``"ratio"``:
    held unless the solve's is :data:`YAW_REFIT_RATIO` times less certain;
    ``"combine"``: fitted and combined with the solve's by both covariances).
    ``sonar_recheck``: after the nonlinear solve, the detected sonar corners of each
    view that keeps its raw ping are checked against the corners the cameras and the
    transform predict (:func:`_recheck_sonar`); a ping whose corners disagree is
    re-detected seeded at the cameras' plate pose, or its corners are left out, and the
    solve is run again (summary key ``sonar.recheck``). ``sonar_recover``: the check also
    tries the pings the detector found no plate in (``View.sonar_ping``) at the cameras'
    plate pose (off by default, see :func:`_recheck_sonar`).

    Raises
    ------
    CalibrationError
        Unknown method, fewer than two views with sonar and camera corners, fewer than 6
        correspondences, NaN observations, or intrinsics for another image size.
    """
    if method not in METHODS:
        raise CalibrationError(f"method: expected one of {list(METHODS)}, got {method!r}")
    if footprint_yaw not in FOOTPRINT_YAW_MODES:
        raise CalibrationError(f"footprint_yaw: expected one of {list(FOOTPRINT_YAW_MODES)}, "
                               f"got {footprint_yaw!r}")
    footprint_info: dict[str, Any] | None = None
    recheck_info: dict[str, Any] | None = None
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
        if v.sonar is not None and v.sonar.covariance is not None:
            cs = np.shape(v.sonar.covariance)
            n2 = 2 * len(v.sonar.ids)
            if cs != (n2, n2) or not np.all(np.isfinite(v.sonar.covariance)):
                raise CalibrationError(
                    f"view {v.index} ({v.name}): sonar covariance: expected a finite "
                    f"({n2}, {n2}) matrix (bearings then ranges of its {n2 // 2} corners), "
                    f"got shape {cs}")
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
    pre_warn: list[str] = []
    if method == "nonlinear":
        frozen = frozenset(c for c in cams if intrinsics is not None and c in intrinsics)
        with one_blas_thread():  # small products: threads only spin (see _threads)
            intr0 = dict(intr)  # (the solve updates intr)
            exts, ph_poses, prob = _solve_nonlinear(cams, intr, views, model, sonar, inits,
                                                    poses, frozen)
            if sonar_recheck:
                checked, recheck_info = _recheck_sonar(views, ph_poses, model, phantom,
                                                       sonar_recover)
                if (recheck_info["replaced"] or recheck_info["excluded"]
                        or recheck_info["recovered"]):
                    # the solve again, from scratch on the checked views (the doubtful
                    # pings' corners re-detected or left out); when they no longer hold
                    # a calibration, or it fails, the first solve stands
                    err = _second_solve_unfit(checked)
                    inits2: dict[str, Extrinsics] = {}
                    if err is None:
                        for c in cams:
                            e2 = _planar_init(c, poses[c], checked, model)
                            if e2 is not None:
                                inits2[c] = e2
                        if len(inits2) < len(cams):
                            err = "fewer than 3 sonar corners in views a camera also sees"
                    if err is None:
                        intr2 = dict(intr0)
                        try:
                            exts, ph_poses, prob = _solve_nonlinear(
                                cams, intr2, checked, model, sonar, inits2, poses, frozen)
                            intr, views = intr2, checked
                        except (CalibrationError, np.linalg.LinAlgError, ValueError) as exc:
                            err = f"its solve failed: {exc}"
                    if err is not None:
                        recheck_info["second_solve"] = f"not used ({err})"
                        pre_warn.append(f"sonar re-check: the checked views were not used "
                                        f"({err}); the first solve stands")
                    if recheck_info["excluded"]:
                        pre_warn.append(f"sonar re-check: the sonar corners of views "
                                        f"{recheck_info['excluded']} disagree with the cameras "
                                        "and were left out")
            if footprint_refine:
                refined = _footprint_refine(exts, ph_poses, views, phantom, footprint_yaw,
                                            prob.camera_given_plates)
                if refined is not None:
                    exts, ph_poses, footprint_info = refined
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
                ps = model.corner_xyz(cvo.ids) @ rp.T + tp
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
            ps = model.corner_xyz(v.sonar.ids) @ rp.T + tp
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
    warn: list[str] = list(pre_warn)
    if summary["sonar"]["found_fraction"] < 0.9:
        warn.append(f"sonar corners in only {summary['sonar']['found_fraction']:.0%} of the "
                    "views: give hand-picked sonar points (--points) for an accurate result")
    if prob is not None:
        n_son_obs = sum(m.size for m in prob.son_mask.values())
        n_son_out = int(sum((~m).sum() for m in prob.son_mask.values()))
        if n_son_obs and n_son_out > 0.2 * n_son_obs:
            warn.append(f"{n_son_out} of {n_son_obs} sonar corners rejected as outliers: the "
                        "sonar corners are unreliable")
    if footprint_info is not None:
        summary["sonar"]["footprint_refinement"] = footprint_info
    if recheck_info is not None:
        summary["sonar"]["recheck"] = recheck_info
    summary["warnings"] = warn
    for w_ in warn:
        import warnings

        warnings.warn(w_, UserWarning, stacklevel=3)
    if prob is not None:
        summary["outliers"] = {
            "camera": int(sum((~m).sum() for m in prob.cam_mask.values())),
            "sonar": int(sum((~m).sum() for m in prob.son_mask.values()))}
        sd = np.sqrt(prob.effect.var)
        # the estimated per-view plate error of the sonar corners (and the scale of their
        # own covariance): what the covariance of the transforms accounts for
        summary["sonar"]["pose_error"] = {
            "rotation_deg": np.degrees(sd[:3]).tolist(), "translation_m": sd[3:].tolist(),
            "covariance_scale": float(prob.effect.scale),
            "range_exponent": float(prob.effect.gamma),
            "reference_range_m": float(prob.effect.r_ref),
            "student_t_nu": float(prob.effect.nu) if math.isfinite(prob.effect.nu) else None,
            "min_weight": float(min((float(w.min()) for w in prob.effect.weights.values()),
                                    default=1.0))}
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


