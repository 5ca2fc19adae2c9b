"""Geometry of optical -> sonar fusion: elevation arcs, scene planes, camera projection.

A sonar cell ``(bearing, range)`` is not a point but an *arc*: every elevation within
the vertical aperture echoes into the same cell. Fusion has to pick the elevation (or
average over it); the functions here give the 3-D points (sonar frame: x right,
y forward, z up) of an arc and of its crossing with a scene plane, and project sonar
points into a camera with the guard that keeps OpenCV's distortion polynomial from
folding points outside the field of view back into the image.

References
----------
.. [1] "Underwater Optical-Sonar Image Fusion Systems", Sensors 22, 2022, §2.3, Eq. 8.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from sonoptic.calibration.model import CameraCalibration, CameraIntrinsics
from sonoptic.errors import SonopticError

__all__ = [
    "FusionError",
    "ScenePlane",
    "arc_points",
    "plane_elevation",
    "point_polar",
    "project_to_camera",
]

F64 = NDArray[np.float64]


class FusionError(SonopticError, ValueError):
    """Fusion inputs do not fit together (wrong rig, image size, sonar geometry, stream)."""


@dataclass(frozen=True)
class ScenePlane:
    """A plane ``normal . p = offset_m`` in the sonar frame (x right, y forward, z up).

    ``normal`` is normalised on construction.
    """

    normal: F64
    offset_m: float

    def __post_init__(self) -> None:
        n = np.asarray(self.normal, dtype=np.float64).reshape(-1)
        if n.shape != (3,) or not np.all(np.isfinite(n)) or np.linalg.norm(n) < 1e-12:
            raise FusionError(f"plane normal: expected 3 finite values, not all 0, got {n!r}")
        if not math.isfinite(self.offset_m):
            raise FusionError(f"plane offset_m: expected a finite number, got {self.offset_m!r}")
        norm = float(np.linalg.norm(n))
        object.__setattr__(self, "normal", n / norm)
        object.__setattr__(self, "offset_m", float(self.offset_m) / norm)

    @classmethod
    def from_point_normal(cls, point: ArrayLike, normal: ArrayLike) -> ScenePlane:
        """The plane through ``point`` with ``normal`` (both in the sonar frame)."""
        n = np.asarray(normal, dtype=np.float64)
        return cls(n, float(n @ np.asarray(point, dtype=np.float64)))

    def key(self) -> tuple[float, ...]:
        """Hashable identity (rounded to 0.1 mm / 1e-6) for map caches."""
        return (*np.round(self.normal, 6).tolist(), round(self.offset_m, 4))

    def distance(self, points: ArrayLike) -> F64:
        """Signed distance of points (..., 3) to the plane."""
        return np.asarray(points, dtype=np.float64) @ self.normal - self.offset_m


def arc_points(bearing_rad: ArrayLike, range_m: ArrayLike, elevation_rad: ArrayLike, *,
               bearing_model: str = "atan2") -> F64:
    """3-D sonar-frame points of cells ``(bearing, range)`` at ``elevation`` (broadcast).

    ``bearing_model="atan2"``: bearing ``atan2(x, y)``; ``"asin"``: bearing
    ``asin(x / r)`` (arrays that steer in ``sin``). Elevation is ``asin(z / r)`` in both.
    """
    b = np.asarray(bearing_rad, dtype=np.float64)
    r = np.asarray(range_m, dtype=np.float64)
    e = np.asarray(elevation_rad, dtype=np.float64)
    b, r, e = np.broadcast_arrays(b, r, e)
    z = r * np.sin(e)
    if bearing_model == "atan2":
        h = r * np.cos(e)
        return np.stack([h * np.sin(b), h * np.cos(b), z], axis=-1)
    if bearing_model == "asin":
        x = r * np.sin(b)
        y = np.sqrt(np.maximum(r * r - x * x - z * z, 0.0))
        return np.stack([x, y, z], axis=-1)
    raise FusionError(f"bearing_model: expected 'atan2' or 'asin', got {bearing_model!r}")


def point_polar(points: ArrayLike, *, bearing_model: str = "atan2"
                ) -> tuple[F64, F64, F64]:
    """``(bearing, range, elevation)`` of sonar-frame points (..., 3)."""
    p = np.asarray(points, dtype=np.float64)
    r = np.linalg.norm(p, axis=-1)
    rs = np.maximum(r, 1e-12)
    if bearing_model == "asin":
        b = np.arcsin(np.clip(p[..., 0] / rs, -1.0, 1.0))
    elif bearing_model == "atan2":
        b = np.arctan2(p[..., 0], p[..., 1])
    else:
        raise FusionError(f"bearing_model: expected 'atan2' or 'asin', got {bearing_model!r}")
    return b, r, np.arcsin(np.clip(p[..., 2] / rs, -1.0, 1.0))


def plane_elevation(bearing_rad: ArrayLike, range_m: ArrayLike, plane: ScenePlane, *,
                    half_aperture_rad: float, bearing_model: str = "atan2"
                    ) -> tuple[F64, NDArray[np.bool_]]:
    """Elevation where each cell's arc meets ``plane``, and whether it does within the aperture.

    Closed form: on the arc ``n . p(e) = A cos(e) + B sin(e)`` (times ``r``), so the
    crossing solves ``R cos(e - psi) = offset / r``. Of two crossings inside the
    aperture the one nearer the aperture's centre is taken.
    """
    b = np.asarray(bearing_rad, dtype=np.float64)
    r = np.maximum(np.asarray(range_m, dtype=np.float64), 1e-9)
    nx, ny, nz = (float(v) for v in plane.normal)
    if bearing_model == "atan2":
        # p = r (cos e sin b, cos e cos b, sin e)
        a = nx * np.sin(b) + ny * np.cos(b)
        c = np.full_like(a, nz)
        rhs = plane.offset_m / r
    elif bearing_model == "asin":
        # p = (r sin b, r cos b cos e', r cos b sin e'), sin e = cos b sin e'
        a = ny * np.cos(b)
        c = nz * np.cos(b)
        rhs = (plane.offset_m - nx * r * np.sin(b)) / r
    else:
        raise FusionError(f"bearing_model: expected 'atan2' or 'asin', got {bearing_model!r}")
    amp = np.hypot(a, c)
    psi = np.arctan2(c, a)
    with np.errstate(invalid="ignore", divide="ignore"):
        q = rhs / amp
    ok = np.isfinite(q) & (np.abs(q) <= 1.0)
    delta = np.arccos(np.clip(q, -1.0, 1.0))
    best = np.full(b.shape, np.nan)
    found = np.zeros(b.shape, dtype=bool)
    for sgn in (1.0, -1.0):
        e_par = (psi + sgn * delta + math.pi) % (2 * math.pi) - math.pi
        if bearing_model == "asin":
            elev = np.arcsin(np.clip(np.cos(b) * np.sin(e_par), -1, 1))
            # the forward half only (y > 0)
            fwd = np.cos(e_par) > 0
        else:
            elev = e_par
            fwd = np.abs(e_par) < math.pi / 2
        inside = ok & fwd & (np.abs(elev) <= half_aperture_rad + 1e-12)
        better = inside & (~found | (np.abs(elev) < np.abs(best)))
        best = np.where(better, elev, best)
        found |= inside
    return best, found


@lru_cache(maxsize=32)
def _max_normalised_r2(camera_matrix: bytes, dist: bytes, size: tuple[int, int]) -> float:
    """Largest undistorted normalised ``x^2 + y^2`` of the image border (plus 10 %)."""
    k = np.frombuffer(camera_matrix, dtype=np.float64).reshape(3, 3)
    d = np.frombuffer(dist, dtype=np.float64)
    w, h = size
    t = np.linspace(0.0, 1.0, 65)
    zero, one = np.zeros_like(t), np.ones_like(t)
    border = np.concatenate([
        np.stack([t * (w - 1), zero], 1), np.stack([t * (w - 1), one * (h - 1)], 1),
        np.stack([zero, t * (h - 1)], 1), np.stack([one * (w - 1), t * (h - 1)], 1),
    ]).reshape(-1, 1, 2)
    und = np.asarray(cv2.undistortPoints(border, k, d), dtype=np.float64).reshape(-1, 2)
    return float(np.max(np.sum(und * und, axis=1))) * 1.21


def project_to_camera(points_sonar: ArrayLike, camera: CameraCalibration
                      ) -> tuple[F64, NDArray[np.bool_], F64]:
    """Pixel ``(u, v)`` of sonar-frame points, whether the camera sees them, and their depth.

    Returns ``uv`` (..., 2) (NaN where not seen), ``seen`` (in front, within the field of
    view and inside the image) and ``depth_m`` (camera z).
    """
    p = np.asarray(points_sonar, dtype=np.float64)
    shape = p.shape[:-1]
    intr: CameraIntrinsics = camera.intrinsics
    ext = camera.camera_to_sonar
    pc = (p.reshape(-1, 3) - ext.translation_m) @ ext.rotation  # R^T (p - t)
    z = pc[:, 2]
    front = z > 1e-6
    zs = np.where(front, z, 1.0)
    xn, yn = pc[:, 0] / zs, pc[:, 1] / zs
    k = intr.camera_matrix
    rmax = _max_normalised_r2(k.tobytes(), intr.dist_coeffs.tobytes(), intr.image_size)
    front &= xn * xn + yn * yn <= rmax
    uv = np.full((pc.shape[0], 2), np.nan)
    if np.any(front):
        obj = np.stack([xn[front], yn[front], np.ones(int(front.sum()))], 1).reshape(-1, 1, 3)
        img, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), k, intr.dist_coeffs)
        uv[front] = np.asarray(img, dtype=np.float64).reshape(-1, 2)
    w, h = intr.image_size
    seen = front & (uv[:, 0] >= -0.5) & (uv[:, 0] <= w - 0.5) & (uv[:, 1] >= -0.5) & (
        uv[:, 1] <= h - 0.5)
    return uv.reshape(*shape, 2), seen.reshape(shape), z.reshape(shape)
