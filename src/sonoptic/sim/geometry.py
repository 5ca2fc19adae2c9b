"""Geometry of the simulated tank: sensor poses, the phantom in the world, projections.

Frames are described in :mod:`sonoptic.sim.scene`. A :class:`Pose` maps sensor
coordinates to world coordinates, ``p_world = R @ p_sensor + t``; for a camera
:meth:`Pose.opencv_extrinsics` gives OpenCV's ``(rvec, tvec)`` (``X_c = R X_w + t``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property, lru_cache

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from sonoptic.sim.config import SceneConfigError
from sonoptic.sim.scene import Camera, Mount, Phantom, PhantomPose, Rig, Sonar, Tank

__all__ = [
    "CAMERA_FROM_BODY",
    "PhantomPlacement",
    "Pose",
    "beam_widths_rad",
    "bearing_table_rad",
    "camera_matrix",
    "camera_pose",
    "check_pose_in_tank",
    "fractional_beam_index",
    "light_pose",
    "mount_pose",
    "place_phantom",
    "project_camera",
    "project_sonar",
    "range_table_m",
    "rot_x",
    "rot_y",
    "rot_z",
    "sonar_pose",
]

F64 = NDArray[np.float64]

#: Rotation taking OpenCV camera coordinates (x right, y down, z forward) to body
#: coordinates (x right, y forward, z up); its columns are the camera axes.
CAMERA_FROM_BODY: F64 = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def rot_x(a: float) -> F64:
    """Rotation by ``a`` radians about x."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> F64:
    """Rotation by ``a`` radians about y."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> F64:
    """Rotation by ``a`` radians about z."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Pose:
    """A rigid transform sensor -> world: ``p_world = rotation @ p_sensor + translation``."""

    rotation: F64
    translation: F64

    def to_world(self, p: ArrayLike) -> F64:
        """Sensor coordinates (..., 3) to world coordinates."""
        return np.asarray(p, dtype=np.float64) @ self.rotation.T + self.translation

    def to_sensor(self, p: ArrayLike) -> F64:
        """World coordinates (..., 3) to sensor coordinates."""
        return (np.asarray(p, dtype=np.float64) - self.translation) @ self.rotation

    def matrix(self) -> F64:
        """4 x 4 homogeneous sensor-to-world matrix."""
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.translation
        return m

    def opencv_extrinsics(self) -> tuple[F64, F64]:
        """``(rvec, tvec)`` with ``X_sensor = R(rvec) @ X_world + tvec`` (OpenCV)."""
        r = self.rotation.T
        rvec, _ = cv2.Rodrigues(r)
        # cv2 stubs type the result as a generic MatLike; it is float64 for float64 input
        return np.asarray(rvec, dtype=np.float64).reshape(3), -r @ self.translation

    def as_dict(self) -> dict[str, list[float] | list[list[float]]]:
        """JSON-friendly form (``rotation`` rows, ``translation``, OpenCV ``rvec``/``tvec``)."""
        rvec, tvec = self.opencv_extrinsics()
        return {"rotation": self.rotation.tolist(), "translation_m": self.translation.tolist(),
                "rvec": rvec.tolist(), "tvec_m": tvec.tolist()}


def _rig_pose(rig: Rig) -> Pose:
    return Pose(rot_z(math.radians(rig.yaw_deg)), np.asarray(rig.position_m, dtype=np.float64))


def mount_pose(rig: Rig, mount: Mount) -> Pose:
    """World pose of the *body* frame (x right, y forward, z up) of a rig mount."""
    base = _rig_pose(rig)
    r_mount = (rot_z(math.radians(mount.yaw_deg)) @ rot_x(math.radians(mount.tilt_deg))
               @ rot_y(math.radians(mount.roll_deg)))
    return Pose(base.rotation @ r_mount, base.to_world(np.asarray(mount.position_m, float)))


def sonar_pose(rig: Rig) -> Pose:
    """World pose of the sonar frame (x right, y forward, z up)."""
    return mount_pose(rig, rig.sonar.mount)


def camera_pose(rig: Rig, camera: Camera | str) -> Pose:
    """World pose of a camera's OpenCV frame (x right, y down, z forward)."""
    cam = rig.camera(camera) if isinstance(camera, str) else camera
    body = mount_pose(rig, cam.mount)
    return Pose(body.rotation @ CAMERA_FROM_BODY, body.translation)


def light_pose(rig: Rig, index: int) -> Pose:
    """World pose of light ``index`` (it shines along its body +y)."""
    return mount_pose(rig, rig.lights[index].mount)


def camera_matrix(camera: Camera) -> F64:
    """The 3 x 3 intrinsic matrix K."""
    return np.array([[camera.fx, 0.0, camera.cx], [0.0, camera.fy, camera.cy], [0, 0, 1.0]])


def _radial_fold_r2(k1: float, k2: float, k3: float) -> float:
    """Smallest ``r**2`` where ``r (1 + k1 r^2 + k2 r^4 + k3 r^6)`` stops increasing
    (``inf`` when it never does)."""
    # d/dr [r + k1 r^3 + k2 r^5 + k3 r^7] = 1 + 3 k1 s + 5 k2 s^2 + 7 k3 s^3, s = r^2
    coeffs = np.trim_zeros(np.array([7.0 * k3, 5.0 * k2, 3.0 * k1, 1.0]), "f")
    roots = np.roots(coeffs)
    real = roots[np.abs(roots.imag) < 1e-12].real
    real = real[real > 0]
    return float(real.min()) if real.size else math.inf


@lru_cache(maxsize=32)
def _max_undistorted_r2(camera: Camera) -> float:
    """Largest ``x**2 + y**2`` (normalised, undistorted) a point of the image can have:
    the radius of the farthest image corner (radial model inverted, plus 5 % for the
    tangential terms), never past the fold of the distortion polynomial."""
    k1, k2, _p1, _p2, k3 = camera.distortion
    fold = _radial_fold_r2(k1, k2, k3)
    corners = np.array([[-0.5, -0.5], [camera.width - 0.5, -0.5],
                        [-0.5, camera.height - 0.5], [camera.width - 0.5, camera.height - 0.5]])
    xd = (corners[:, 0] - camera.cx) / camera.fx
    yd = (corners[:, 1] - camera.cy) / camera.fy
    rd_max = float(np.sqrt(xd * xd + yd * yd).max())
    r_top = math.sqrt(fold) if math.isfinite(fold) else max(1.0, 2.0 * rd_max)
    while True:
        r = np.linspace(0.0, r_top, 8193)
        s = r * r
        rd = r * (1 + k1 * s + k2 * s * s + k3 * s * s * s)
        if math.isfinite(fold) or rd[-1] >= rd_max:
            break
        r_top *= 2.0
    if rd_max >= rd[-1]:
        return fold if math.isfinite(fold) else float(r_top * r_top)
    r_corner = float(np.interp(rd_max, rd, r))
    return min(fold, (1.05 * r_corner) ** 2)


def project_camera(points_w: ArrayLike, camera: Camera, pose: Pose
                   ) -> tuple[F64, NDArray[np.bool_]]:
    """Project world points with the OpenCV pinhole + distortion model.

    Returns
    -------
    uv : ndarray, shape (N, 2)
        Pixel coordinates (column, row), pixel centres at integers.
    visible : ndarray of bool, shape (N,)
        In front of the camera, inside the image and within the field of view (points
        beyond the farthest image corner's ray, where the distortion polynomial can fold
        back into the image, are not visible).
    """
    p = np.atleast_2d(np.asarray(points_w, dtype=np.float64))
    pc = pose.to_sensor(p)
    z = pc[:, 2]
    front = z > 1e-6
    zs = np.where(front, z, 1.0)
    x, y = pc[:, 0] / zs, pc[:, 1] / zs
    k1, k2, p1, p2, k3 = camera.distortion
    r2 = x * x + y * y
    # beyond this radius the polynomial folds back or the point is outside the image
    front &= r2 <= _max_undistorted_r2(camera)
    radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    uv = np.stack([camera.fx * xd + camera.cx, camera.fy * yd + camera.cy], axis=1)
    inside = ((uv[:, 0] >= -0.5) & (uv[:, 0] <= camera.width - 0.5)
              & (uv[:, 1] >= -0.5) & (uv[:, 1] <= camera.height - 0.5))
    return uv, front & inside


def bearing_table_rad(sonar: Sonar) -> F64:
    """Beam-centre bearings (radians, increasing left to right).

    ``"sine"`` spacing puts the centres at equal steps of ``sin(bearing)`` between
    ``-sin(fov/2)`` and ``sin(fov/2)``; ``"uniform"`` at equal angles.
    """
    half = math.radians(sonar.fov_deg) / 2
    if sonar.beam_spacing == "sine":
        return np.arcsin(np.linspace(-math.sin(half), math.sin(half), sonar.n_beams))
    return np.linspace(-half, half, sonar.n_beams)


def beam_widths_rad(sonar: Sonar) -> F64:
    """-3 dB horizontal width of every beam (broadside width / cos(bearing))."""
    return math.radians(sonar.beam_width_deg) / np.cos(bearing_table_rad(sonar))


def range_table_m(sonar: Sonar) -> F64:
    """Range-bin centres (metres, evenly spaced)."""
    return np.linspace(sonar.range_min_m, sonar.range_max_m, sonar.n_ranges)


def fractional_beam_index(bearing_rad: ArrayLike, sonar: Sonar) -> F64:
    """Bearing -> fractional beam index by linear interpolation of the bearing table
    (NaN outside the fan)."""
    table = bearing_table_rad(sonar)
    b = np.asarray(bearing_rad, dtype=np.float64)
    idx = np.interp(b, table, np.arange(table.size, dtype=np.float64))
    return np.where((b < table[0]) | (b > table[-1]), np.nan, idx)


def project_sonar(points_w: ArrayLike, sonar: Sonar, pose: Pose) -> dict[str, F64]:
    """Project world points into the sonar: bearing, range, elevation and visibility.

    ``r = |p|``, ``bearing = atan2(x, y)``, ``elevation = asin(z / r)`` in the sonar
    frame; visible iff ``|elevation| <= aperture / 2``, the bearing is inside the fan
    and the range inside the range window.

    Returns
    -------
    dict
        ``bearing_rad``, ``range_m``, ``elevation_rad``, ``beam`` (fractional beam
        index), ``bin`` (fractional range-bin index) and ``visible`` (bool).
    """
    p = np.atleast_2d(np.asarray(points_w, dtype=np.float64))
    ps = pose.to_sensor(p)
    r = np.linalg.norm(ps, axis=1)
    bearing = np.arctan2(ps[:, 0], ps[:, 1])
    elev = np.arcsin(np.clip(ps[:, 2] / np.maximum(r, 1e-12), -1, 1))
    ranges = range_table_m(sonar)
    beam = fractional_beam_index(bearing, sonar)
    rbin = (r - ranges[0]) / (ranges[1] - ranges[0])
    visible = ((np.abs(elev) <= math.radians(sonar.vertical_aperture_deg) / 2 + 1e-12)
               & np.isfinite(beam) & (ps[:, 1] > 0) & (rbin >= -0.5) & (rbin <= ranges.size - 0.5))
    return {"bearing_rad": bearing, "range_m": r, "elevation_rad": elev, "beam": beam,
            "bin": rbin, "visible": visible}


# --------------------------------------------------------------------------- phantom
@dataclass(frozen=True)
class PhantomPlacement:
    """The phantom placed in the world.

    Attributes
    ----------
    centre : ndarray (3,)
        World position of the phantom centre.
    axes : ndarray (3, 3)
        Rows ``u`` (right), ``v`` (up) and ``n`` (face normal towards the rig at
        rotation 0) in world coordinates.
    rig_yaw_deg : float
        Heading of the rig the pose was measured from.
    """

    phantom: Phantom
    pose: PhantomPose
    centre: F64
    axes: F64
    rig_yaw_deg: float = 0.0

    @property
    def u(self) -> F64:
        return self.axes[0]

    @property
    def v(self) -> F64:
        return self.axes[1]

    @property
    def n(self) -> F64:
        return self.axes[2]

    def to_world(self, uv: ArrayLike) -> F64:
        """Phantom-plane coordinates (..., 2) in metres to world points."""
        q = np.asarray(uv, dtype=np.float64)
        return self.centre + q[..., :1] * self.u + q[..., 1:2] * self.v

    @cached_property
    def breaks_u(self) -> F64:
        """Edges along u: frame outer edge, plate edges, frame outer edge."""
        return self._breaks(self.phantom.shape[1])

    @cached_property
    def breaks_v(self) -> F64:
        """Edges along v (bottom to top)."""
        return self._breaks(self.phantom.shape[0])

    def _breaks(self, n: int) -> F64:
        half = self.phantom.frame_size_m / 2
        inner = n * self.phantom.plate_size_m / 2
        return np.concatenate([[-half], np.linspace(-inner, inner, n + 1), [half]])

    @cached_property
    def grid_nodes_uv(self) -> F64:
        """Plate-grid nodes ``(rows + 1, cols + 1, 2)`` in (u, v), row 0 at the top."""
        bu = self.breaks_u[1:-1]
        bv = self.breaks_v[1:-1][::-1]
        uu, vv = np.meshgrid(bu, bv)
        return np.stack([uu, vv], axis=-1)

    @cached_property
    def outer_corners_uv(self) -> F64:
        """Frame corners (top-left, top-right, bottom-right, bottom-left) in (u, v)."""
        h = self.phantom.frame_size_m / 2
        return np.array([[-h, h], [h, h], [h, -h], [-h, -h]])

    def cell_codes(self) -> NDArray[np.str_]:
        """Plate codes as a ``(rows + 2, cols + 2)`` array over the cells of
        (:attr:`breaks_v` reversed, :attr:`breaks_u`): the border cells are the frame
        (``"F"``)."""
        rows, cols = self.phantom.shape
        out = np.full((rows + 2, cols + 2), "F", dtype="<U1")
        for r, row in enumerate(self.phantom.layout):
            for c, ch in enumerate(row):
                out[r + 1, c + 1] = ch
        return out


def place_phantom(phantom: Phantom, pose: PhantomPose, rig: Rig) -> PhantomPlacement:
    """World placement of the phantom for ``pose`` (distance measured from the rig)."""
    rx, ry, _ = rig.position_m
    yaw = math.radians(rig.yaw_deg)
    fwd = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    right = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    centre = (np.array([rx, ry, 0.0]) + pose.distance_m * fwd + pose.lateral_m * right
              + np.array([0.0, 0.0, -pose.depth_m]))
    r = rot_z(yaw) @ rot_z(math.radians(pose.rotation_deg)) @ rot_x(-math.radians(pose.tilt_deg))
    # at zero rotation: u = +x, v = +z, n = -y (towards the rig)
    axes = np.stack([r @ np.array([1.0, 0, 0]), r @ np.array([0, 0, 1.0]),
                     r @ np.array([0, -1.0, 0])])
    return PhantomPlacement(phantom, pose, centre, axes, float(rig.yaw_deg))


def check_pose_in_tank(placement: PhantomPlacement, tank: Tank, *, key: str = "pose",
                       margin_m: float = 0.0) -> None:
    """Raise :class:`SceneConfigError` naming ``key`` when the phantom leaves the water."""
    corners = placement.to_world(placement.outer_corners_uv)
    hw = tank.width_m / 2
    # name the pose field that moves the phantom most along each world axis (the rig
    # may be yawed: then distance_m runs partly along x)
    yaw = math.radians(placement.rig_yaw_deg)
    x_key = "lateral_m" if abs(math.cos(yaw)) >= abs(math.sin(yaw)) else "distance_m"
    y_key = "distance_m" if x_key == "lateral_m" else "lateral_m"
    checks = [
        (x_key, corners[:, 0].min() < -hw + margin_m or corners[:, 0].max() > hw - margin_m,
         f"x from {corners[:, 0].min():.3f} to {corners[:, 0].max():.3f} m, tank is "
         f"+-{hw:g} m wide"),
        (y_key, corners[:, 1].min() < margin_m
         or corners[:, 1].max() > tank.length_m - margin_m,
         f"y from {corners[:, 1].min():.3f} to {corners[:, 1].max():.3f} m, tank is "
         f"{tank.length_m:g} m long"),
        ("depth_m", corners[:, 2].max() > -margin_m or corners[:, 2].min() < -tank.depth_m
         + margin_m, f"z from {corners[:, 2].min():.3f} to {corners[:, 2].max():.3f} m, water "
                     f"is {tank.depth_m:g} m deep"),
    ]
    for name, bad, detail in checks:
        if bad:
            raise SceneConfigError(f"{key}.{name}",
                                   f"pose {placement.pose.name!r} puts the phantom outside "
                                   f"the tank ({detail})")
