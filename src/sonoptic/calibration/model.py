"""The rig calibration: what calibration produces and fusion consumes.

Frames
------
* Camera: OpenCV (x right, y down, z forward); pixel centres at integer ``(u, v)``.
* Sonar: x right, y forward, z up; bearing ``atan2(x, y)`` (positive to the right),
  range ``|p|``, elevation ``asin(z / |p|)``.
* Camera -> sonar: ``X_sonar = R @ X_camera + t`` (:attr:`Extrinsics.rotation`,
  :attr:`Extrinsics.translation_m`). Its angles (:meth:`Extrinsics.rotation_deg`) are
  those of the camera's *body* frame (x right, y forward, z up: the OpenCV frame through
  :data:`CAMERA_FROM_BODY`) in the sonar frame, composed as the simulator's mounts are,
  ``R_body = Rz(yaw) @ Rx(pitch) @ Ry(roll)``: pitch about x (positive looks up), yaw
  about z (positive turns left), roll about the forward axis. A camera looking exactly
  where the sonar looks has roll = pitch = yaw = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sonoptic.errors import SonopticError

__all__ = [
    "CAMERA_FROM_BODY",
    "CalibrationError",
    "CameraCalibration",
    "CameraIntrinsics",
    "Extrinsics",
    "RigCalibration",
    "SonarCalibration",
    "euler_to_matrix",
    "matrix_to_euler",
]

F64 = NDArray[np.float64]

#: Rotation taking OpenCV camera coordinates (x right, y down, z forward) to body
#: coordinates (x right, y forward, z up) (the same matrix as the simulator's).
CAMERA_FROM_BODY: F64 = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


class CalibrationError(SonopticError, ValueError):
    """Calibration input or a calibration file is unusable; the message names what and where."""


def _rx(a: float) -> F64:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a: float) -> F64:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(a: float) -> F64:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def euler_to_matrix(roll_rad: float, pitch_rad: float, yaw_rad: float) -> F64:
    """Body rotation ``Rz(yaw) @ Rx(pitch) @ Ry(roll)`` (the simulator's mount order)."""
    return _rz(yaw_rad) @ _rx(pitch_rad) @ _ry(roll_rad)


def matrix_to_euler(r_body: ArrayLike) -> tuple[float, float, float]:
    """``(roll, pitch, yaw)`` in radians of a body rotation; inverse of :func:`euler_to_matrix`.

    With ``R = Rz(y) Rx(p) Ry(r)``: ``R[2,1] = sin p``, ``R[2,0] = -cos p sin r``,
    ``R[2,2] = cos p cos r``, ``R[0,1] = -sin y cos p``, ``R[1,1] = cos y cos p``.
    """
    r = np.asarray(r_body, dtype=np.float64)
    pitch = math.asin(max(-1.0, min(1.0, float(r[2, 1]))))
    roll = math.atan2(-float(r[2, 0]), float(r[2, 2]))
    yaw = math.atan2(-float(r[0, 1]), float(r[1, 1]))
    return roll, pitch, yaw


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole + OpenCV distortion (``plumb_bob``: k1, k2, p1, p2, k3), calibrated in water.

    ``camera_matrix`` is K (3 x 3); ``image_size`` is ``(width, height)`` in pixels;
    ``sigma`` holds optional standard deviations (``fx, fy, cx, cy, k1, k2, p1, p2, k3``).
    """

    camera_matrix: F64
    dist_coeffs: F64
    image_size: tuple[int, int]
    sigma: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        k = np.asarray(self.camera_matrix, dtype=np.float64)
        if k.shape != (3, 3) or not np.all(np.isfinite(k)):
            raise CalibrationError(f"camera_matrix: expected a finite 3x3 matrix, got {k!r}")
        d = np.asarray(self.dist_coeffs, dtype=np.float64).reshape(-1)
        if d.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(d)):
            raise CalibrationError(f"dist_coeffs: expected 4, 5, 8, 12 or 14 finite values "
                                   f"(OpenCV), got {d.tolist()!r}")
        w, h = (int(v) for v in self.image_size)
        if w <= 0 or h <= 0:
            raise CalibrationError(f"image_size: expected positive (width, height), "
                                   f"got {self.image_size!r}")
        object.__setattr__(self, "camera_matrix", k)
        object.__setattr__(self, "dist_coeffs", d)
        object.__setattr__(self, "image_size", (w, h))

    @property
    def width(self) -> int:
        return self.image_size[0]

    @property
    def height(self) -> int:
        return self.image_size[1]


@dataclass(frozen=True)
class Extrinsics:
    """A rigid transform ``X_to = rotation @ X_from + translation_m`` (metres).

    ``covariance`` (6 x 6, optional) is over ``(roll, pitch, yaw)`` in radians (the
    angles of :meth:`rotation_deg`) then ``(tx, ty, tz)`` in metres.
    """

    rotation: F64
    translation_m: F64
    covariance: F64 | None = None

    def __post_init__(self) -> None:
        r = np.asarray(self.rotation, dtype=np.float64)
        t = np.asarray(self.translation_m, dtype=np.float64).reshape(-1)
        if r.shape != (3, 3) or not np.all(np.isfinite(r)):
            raise CalibrationError(f"rotation: expected a finite 3x3 matrix, got {r!r}")
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
            raise CalibrationError(f"rotation: not a proper rotation matrix: {r.tolist()!r}")
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise CalibrationError(f"translation_m: expected 3 finite values, got {t!r}")
        object.__setattr__(self, "rotation", r)
        object.__setattr__(self, "translation_m", t)
        if self.covariance is not None:
            c = np.asarray(self.covariance, dtype=np.float64)
            if c.shape != (6, 6) or not np.all(np.isfinite(c)):
                raise CalibrationError(f"covariance: expected a finite 6x6 matrix, got {c!r}")
            object.__setattr__(self, "covariance", c)

    def matrix(self) -> F64:
        """4 x 4 homogeneous form."""
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.translation_m
        return m

    def apply(self, points: ArrayLike) -> F64:
        """Transform points (..., 3)."""
        return np.asarray(points, dtype=np.float64) @ self.rotation.T + self.translation_m

    def inverse(self) -> Extrinsics:
        """The reverse transform (covariance not carried)."""
        r = self.rotation.T
        return Extrinsics(r, -r @ self.translation_m)

    def rotation_deg(self) -> dict[str, float]:
        """``{roll, pitch, yaw}`` in degrees of a camera -> sonar rotation (module notes)."""
        roll, pitch, yaw = matrix_to_euler(self.rotation @ CAMERA_FROM_BODY.T)
        return {"roll": math.degrees(roll), "pitch": math.degrees(pitch),
                "yaw": math.degrees(yaw)}

    @classmethod
    def from_camera_euler(cls, roll_rad: float, pitch_rad: float, yaw_rad: float,
                          translation_m: ArrayLike, covariance: ArrayLike | None = None
                          ) -> Extrinsics:
        """Camera -> sonar transform from the body angles of :meth:`rotation_deg`."""
        r = euler_to_matrix(roll_rad, pitch_rad, yaw_rad) @ CAMERA_FROM_BODY
        cov = None if covariance is None else np.asarray(covariance, dtype=np.float64)
        return cls(r, np.asarray(translation_m, dtype=np.float64), cov)

    def sigma(self) -> dict[str, Any] | None:
        """Standard deviations ``{translation_m: [3], rotation_deg: {roll, pitch, yaw}}``."""
        if self.covariance is None:
            return None
        sd = np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))
        return {"translation_m": sd[3:].tolist(),
                "rotation_deg": {"roll": math.degrees(sd[0]), "pitch": math.degrees(sd[1]),
                                 "yaw": math.degrees(sd[2])}}


@dataclass(frozen=True)
class CameraCalibration:
    """One camera: its intrinsics and its pose in the sonar frame (camera -> sonar).

    ``plane_homographies`` optionally holds the article's Eq. 8 result: per calibration
    view, a 3 x 3 homography mapping camera pixels ``(u, v, 1)`` (column vectors) to sonar
    Cartesian ``(x, y, 1)`` in metres on that view's target plane.
    """

    name: str
    intrinsics: CameraIntrinsics
    camera_to_sonar: Extrinsics
    plane_homographies: dict[str, F64] = field(default_factory=dict)

    def sonar_to_pixels(self, points_sonar: ArrayLike) -> tuple[F64, NDArray[np.bool_]]:
        """Pixel ``(u, v)`` (..., 2) of sonar-frame points and whether each is in front.

        Points behind the camera get NaN.
        """
        import cv2

        p = np.asarray(points_sonar, dtype=np.float64)
        pc = self.camera_to_sonar.inverse().apply(p.reshape(-1, 3))
        front = pc[:, 2] > 1e-6
        uv = np.full((pc.shape[0], 2), np.nan)
        if np.any(front):
            img, _ = cv2.projectPoints(pc[front].reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                                       self.intrinsics.camera_matrix,
                                       self.intrinsics.dist_coeffs)
            uv[front] = np.asarray(img, dtype=np.float64).reshape(-1, 2)
        return uv.reshape(*p.shape[:-1], 2), front.reshape(p.shape[:-1])


@dataclass(frozen=True)
class SonarCalibration:
    """The sonar as calibrated: its name, elevation aperture and the bearing model."""

    name: str = "sonar"
    vertical_aperture_rad: float = math.radians(20.0)
    bearing_model: str = "atan2"  # bearing = atan2(x, y); "asin" for asin(x / r) arrays
    n_beams: int | None = None
    fov_rad: float | None = None

    def __post_init__(self) -> None:
        if not 0.0 < self.vertical_aperture_rad < math.pi:
            raise CalibrationError(f"vertical_aperture_rad: expected within (0, pi), "
                                   f"got {self.vertical_aperture_rad!r}")
        if self.bearing_model not in ("atan2", "asin"):
            raise CalibrationError(f"bearing_model: expected 'atan2' or 'asin', "
                                   f"got {self.bearing_model!r}")


@dataclass(frozen=True)
class RigCalibration:
    """A whole rig: every camera (by name, as in the rig: ``camera1``, ``camera2``) and the sonar.

    ``method`` is ``"nonlinear"`` or ``"article"``; ``residuals`` holds the residual
    statistics; ``rig_name`` identifies the rig the calibration belongs to; ``meta`` holds
    date, software version and anything else the file records.
    """

    cameras: dict[str, CameraCalibration]
    sonar: SonarCalibration = field(default_factory=SonarCalibration)
    method: str = "nonlinear"
    rig_name: str = "rig"
    residuals: dict[str, Any] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)

    def camera(self, name: str) -> CameraCalibration:
        """The calibration of camera ``name``; the error lists the names there are."""
        try:
            return self.cameras[name]
        except KeyError:
            raise CalibrationError(f"no camera {name!r} in the calibration of rig "
                                   f"{self.rig_name!r}; it has {sorted(self.cameras)}") from None
