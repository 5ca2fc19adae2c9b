"""Stereo depth from the rig's two cameras, and the scene plane fitted to it.

The two cameras' calibrations (both camera -> sonar) give their relative pose;
:func:`stereo_points` rectifies the pair (``cv2.stereoRectify``), matches it with
semi-global block matching (``cv2.StereoSGBM``) at a reduced scale and returns the 3-D
points in the sonar frame. :func:`fit_plane` fits the dominant plane to them (RANSAC,
then least squares on the inliers); fusion's ``"stereo"`` method cuts the sonar's
elevation arcs with it.

References
----------
.. [1] H. Hirschmuller, "Stereo processing by semiglobal matching and mutual
       information", IEEE TPAMI 30(2), 2008.
.. [2] M. A. Fischler, R. C. Bolles, "Random sample consensus", CACM 24(6), 1981.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from sonoptic.calibration.model import CameraCalibration
from sonoptic.fusion.geometry import FusionError, ScenePlane, point_polar

__all__ = ["PlaneFit", "StereoPoints", "fit_plane", "stereo_plane", "stereo_points"]

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class StereoPoints:
    """Stereo points: ``points`` (N, 3) in the sonar frame, ``pixels`` (N, 2) in camera 1."""

    points: F64
    pixels: F64
    disparity_px: NDArray[np.float32]


@dataclass(frozen=True)
class PlaneFit:
    """A fitted plane with its inlier count, RMS residual (m) and the number of points."""

    plane: ScenePlane
    inliers: int
    n_points: int
    rms_m: float


_RECT: OrderedDict[tuple[Any, ...], tuple[Any, ...]] = OrderedDict()
_LOCK = threading.Lock()


def _scaled_k(k: F64, s: float) -> F64:
    out = k.copy()
    out[:2] *= s
    out[0, 2] = (k[0, 2] + 0.5) * s - 0.5
    out[1, 2] = (k[1, 2] + 0.5) * s - 0.5
    return out


def _rectification(cam1: CameraCalibration, cam2: CameraCalibration, scale: float
                   ) -> tuple[Any, ...]:
    i1, i2 = cam1.intrinsics, cam2.intrinsics
    key = (cam1.name, cam2.name, scale, i1.camera_matrix.tobytes(), i2.camera_matrix.tobytes(),
           i1.dist_coeffs.tobytes(), i2.dist_coeffs.tobytes(),
           cam1.camera_to_sonar.matrix().tobytes(), cam2.camera_to_sonar.matrix().tobytes())
    with _LOCK:
        hit = _RECT.get(key)
        if hit is not None:
            return hit
    if i1.image_size != i2.image_size:
        raise FusionError(f"stereo: {cam1.name!r} is {i1.image_size} px and {cam2.name!r} is "
                          f"{i2.image_size} px; both cameras must have one size")
    e1, e2 = cam1.camera_to_sonar, cam2.camera_to_sonar
    r = e2.rotation.T @ e1.rotation  # X_c2 = r X_c1 + t
    t = e2.rotation.T @ (e1.translation_m - e2.translation_m)
    if np.linalg.norm(t) < 1e-3:
        raise FusionError(f"stereo: cameras {cam1.name!r} and {cam2.name!r} are at the same "
                          "place (baseline < 1 mm)")
    w, h = i1.image_size
    size = (max(2, round(w * scale)), max(2, round(h * scale)))
    k1, k2 = _scaled_k(i1.camera_matrix, scale), _scaled_k(i2.camera_matrix, scale)
    r1, r2, p1, p2, q, _, _ = cv2.stereoRectify(k1, i1.dist_coeffs, k2, i2.dist_coeffs, size,
                                                r, t.reshape(3, 1), alpha=0,
                                                flags=cv2.CALIB_ZERO_DISPARITY)
    m1 = cv2.initUndistortRectifyMap(k1, i1.dist_coeffs, r1, p1, size, cv2.CV_16SC2)
    m2 = cv2.initUndistortRectifyMap(k2, i2.dist_coeffs, r2, p2, size, cv2.CV_16SC2)
    # rectified-camera-1 pixel -> original camera-1 pixel (for colours / masks)
    hit = (size, k1, np.asarray(r1), np.asarray(p1), np.asarray(q), m1, m2,
           float(abs(p2[0, 3] / p2[0, 0])))
    with _LOCK:
        _RECT[key] = hit
        while len(_RECT) > 4:
            _RECT.popitem(last=False)
    return hit


def stereo_points(image1: NDArray[np.uint8], image2: NDArray[np.uint8],
                  cam1: CameraCalibration, cam2: CameraCalibration, *, scale: float = 0.5,
                  min_range_m: float = 0.5, max_range_m: float = 30.0) -> StereoPoints:
    """Dense stereo points of an image pair, in the sonar frame.

    Parameters
    ----------
    image1, image2 : ndarray (H, W, 3) uint8
        Simultaneous frames of ``cam1`` and ``cam2`` at their calibrated size.
    cam1, cam2 : CameraCalibration
    scale : float
        Matching resolution relative to the images (0.5: half size).
    min_range_m, max_range_m : float
        Range window (from the sonar) of the points kept; sets the disparity search.

    Returns
    -------
    StereoPoints
    """
    for name, img, cam in (("image1", image1, cam1), ("image2", image2, cam2)):
        w, h = cam.intrinsics.image_size
        if np.asarray(img).shape[:2] != (h, w):
            raise FusionError(f"stereo {name} ({cam.name!r}) is {np.asarray(img).shape[1]}x"
                              f"{np.asarray(img).shape[0]} px, the calibration is for {w}x{h}")
    if not 0.1 <= scale <= 1.0:
        raise FusionError(f"stereo scale: expected within 0.1..1, got {scale!r}")
    size, _k1, r1, p1, q, m1, m2, baseline = _rectification(cam1, cam2, scale)
    g1 = cv2.cvtColor(np.ascontiguousarray(image1), cv2.COLOR_RGB2GRAY)
    g2 = cv2.cvtColor(np.ascontiguousarray(image2), cv2.COLOR_RGB2GRAY)
    if scale != 1.0:
        g1 = cv2.resize(g1, size, interpolation=cv2.INTER_AREA)
        g2 = cv2.resize(g2, size, interpolation=cv2.INTER_AREA)
    rect1 = cv2.remap(g1, m1[0], m1[1], cv2.INTER_LINEAR)
    rect2 = cv2.remap(g2, m2[0], m2[1], cv2.INTER_LINEAR)
    f = float(p1[0, 0])
    d_max = f * baseline / max(min_range_m, 0.05)
    d_min = f * baseline / max_range_m
    min_disp = max(0, int(math.floor(d_min / 16.0)) * 16)
    num = int(min(256, max(16, math.ceil((d_max - min_disp) / 16.0) * 16)))
    block = 5
    sgbm = cv2.StereoSGBM.create(minDisparity=min_disp, numDisparities=num, blockSize=block,
                                 P1=8 * block * block, P2=32 * block * block,
                                 disp12MaxDiff=1, uniquenessRatio=5, speckleWindowSize=100,
                                 speckleRange=2, mode=cv2.STEREO_SGBM_MODE_SGBM)
    disp = np.asarray(sgbm.compute(rect1, rect2), dtype=np.float32) / 16.0
    good = disp > min_disp
    pts_r = np.asarray(cv2.reprojectImageTo3D(disp, q), dtype=np.float64)[good]
    vv, uu = np.nonzero(good)
    pts_c = pts_r @ r1  # rectified camera 1 -> camera 1 (x_rect = R1 x_cam)
    pts_s = cam1.camera_to_sonar.apply(pts_c)
    _, rng, _ = point_polar(pts_s)
    keep = (pts_c[:, 2] > 0) & (rng >= min_range_m) & (rng <= max_range_m)
    pix = np.stack([uu, vv], 1).astype(np.float64)[keep] / scale
    return StereoPoints(pts_s[keep], pix, disp[good][keep])


def fit_plane(points: F64, *, threshold_m: float = 0.03, iterations: int = 300,
              seed: int = 0) -> PlaneFit:
    """The dominant plane of a point cloud: RANSAC, then a least-squares fit of its inliers.

    Raises
    ------
    FusionError
        Fewer than 3 points, or no plane holds at least 3 of them.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = p.shape[0]
    if n < 3:
        raise FusionError(f"stereo: {n} valid stereo points, at least 3 are needed for a plane "
                          "(is the scene textured and inside both cameras' views?)")
    rng = np.random.default_rng(seed)
    sub = p if n <= 20000 else p[rng.choice(n, 20000, replace=False)]
    tri = rng.integers(0, sub.shape[0], size=(iterations, 3))
    a, b, c = sub[tri[:, 0]], sub[tri[:, 1]], sub[tri[:, 2]]
    nrm = np.cross(b - a, c - a)
    ln = np.linalg.norm(nrm, axis=1)
    ok = ln > 1e-9
    nrm = nrm[ok] / ln[ok, None]
    off = np.sum(nrm * a[ok], axis=1)
    if nrm.shape[0] == 0:
        raise FusionError("stereo: the stereo points are collinear; no plane fits them")
    counts = np.zeros(nrm.shape[0], dtype=np.int64)
    for i0 in range(0, nrm.shape[0], 50):
        d = np.abs(sub @ nrm[i0:i0 + 50].T - off[i0:i0 + 50])
        counts[i0:i0 + 50] = np.count_nonzero(d < threshold_m, axis=0)
    best = int(np.argmax(counts))
    normal, offset = nrm[best], off[best]
    for _ in range(3):  # least squares on the inliers, twice narrowing
        inl = np.abs(p @ normal - offset) < threshold_m
        if np.count_nonzero(inl) < 3:
            break
        q = p[inl]
        cen = q.mean(axis=0)
        _, _, vt = np.linalg.svd(q - cen, full_matrices=False)
        normal = vt[2] if vt[2] @ normal >= 0 else -vt[2]
        offset = float(normal @ cen)
    inl = np.abs(p @ normal - offset) < threshold_m
    if np.count_nonzero(inl) < 3:
        raise FusionError("stereo: no plane holds 3 stereo points")
    res = p[inl] @ normal - offset
    if offset < 0:  # orient the normal away from the sonar
        normal, offset = -normal, -offset
    return PlaneFit(ScenePlane(normal, offset), int(inl.sum()), n,
                    float(np.sqrt(np.mean(res * res))))


def stereo_plane(image1: NDArray[np.uint8], image2: NDArray[np.uint8],
                 cam1: CameraCalibration, cam2: CameraCalibration, *,
                 half_aperture_rad: float | None = None, min_range_m: float = 0.5,
                 max_range_m: float = 30.0, scale: float = 0.5,
                 threshold_m: float = 0.03) -> PlaneFit:
    """The dominant scene plane the sonar can see, from the stereo pair.

    Points outside the sonar's vertical aperture (when ``half_aperture_rad`` is given) and
    range window are left out before the fit.
    """
    sp = stereo_points(image1, image2, cam1, cam2, scale=scale, min_range_m=min_range_m,
                       max_range_m=max_range_m)
    pts = sp.points
    if half_aperture_rad is not None:
        _, _, el = point_polar(pts)
        pts = pts[np.abs(el) <= half_aperture_rad * 1.5]
    return fit_plane(pts, threshold_m=threshold_m)
