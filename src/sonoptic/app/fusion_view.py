"""Fused panes of the GUI, drawn with :mod:`sonoptic.fusion`.

* colour on the fan: :func:`sonoptic.fusion.fusion_maps` (cached per fan geometry,
  calibration and method) and :func:`sonoptic.fusion.fuse_into_fan`;
* range on the camera: :func:`sonoptic.fusion.overlay.sonar_overlay` (returns coloured
  by range, with a legend).

The calibration is the rig's calibration file when the rig has one, else, on the
simulated rig, the exact calibration of the simulator's geometry at capture time
(:func:`camera_calibration`), so tilting a servo moves the fused colour with it.
The elevation the sonar loses is chosen by ``method``: ``"plane"`` (the sonar's
zero-elevation plane, the centre of its vertical aperture) or ``"arc"`` (the colour
averaged over the whole elevation arc, weighted by the beam pattern).
"""

from __future__ import annotations

import math
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sonoptic.calibration.model import (
    CameraCalibration,
    CameraIntrinsics,
    Extrinsics,
    RigCalibration,
)
from sonoptic.fusion import FusionError, ScenePlane, fuse_into_fan, fusion_maps, stereo_plane
from sonoptic.fusion.overlay import sonar_overlay
from sonoptic.sim.geometry import camera_matrix, camera_pose, sonar_pose
from sonoptic.sim.scene import Rig
from sonoptic.sonar import fan as fanmod
from sonoptic.sonar.frame import SonarFrame

__all__ = ["CENTRE_PLANE", "FUSION_METHODS", "STEREO_PERIOD_S", "camera_calibration",
           "fuse_on_camera", "fuse_on_fan", "StereoPlaneFitter"]

#: Elevation choices offered in the GUI (``"stereo"``: the scene plane fitted to the two
#: cameras' stereo depth, :func:`sonoptic.fusion.stereo_plane`, refitted every
#: :data:`STEREO_PERIOD_S` on a worker thread, see :class:`StereoPlaneFitter`).
FUSION_METHODS = ("plane", "arc", "stereo")
#: Seconds between two stereo plane fits (each ~0.3-0.9 s of CPU at 1280x720).
STEREO_PERIOD_S = 2.0
#: Width in pixels the GUI's stereo fit matches at (the images are scaled down to it,
#: never up): 640 px is 0.5 of a 1280x720 camera.
STEREO_WIDTH_PX = 640
#: The sonar's zero-elevation plane (z = 0 in the sonar frame).
CENTRE_PLANE = ScenePlane(np.array([0.0, 0.0, 1.0]), 0.0)

_CALIB: dict[tuple[Any, ...], CameraCalibration] = {}


def camera_calibration(rig: Rig, name: str, size: tuple[int, int]) -> CameraCalibration:
    """The exact calibration of camera ``name`` of a simulated rig at image ``size`` (w, h)."""
    key = (rig.camera(name).mount, rig.sonar.mount, rig.position_m, rig.yaw_deg, name, size)
    hit = _CALIB.get(key)
    if hit is not None:
        return hit
    cam = rig.camera(name).scaled(*size)
    cp, sp = camera_pose(rig, name), sonar_pose(rig)
    ext = Extrinsics(sp.rotation.T @ cp.rotation, sp.rotation.T @ (cp.translation - sp.translation))
    calib = CameraCalibration(name, CameraIntrinsics(camera_matrix(cam),
                                                     np.asarray(cam.distortion),
                                                     (cam.width, cam.height)), ext)
    if len(_CALIB) > 32:
        _CALIB.clear()
    _CALIB[key] = calib
    return calib


def _calibration(source: Rig | RigCalibration, name: str, size: tuple[int, int]
                 ) -> CameraCalibration:
    if isinstance(source, RigCalibration):
        return source.camera(name)
    return camera_calibration(source, name, size)


def _half_aperture(source: Rig | RigCalibration, frame: SonarFrame | None = None) -> float:
    if isinstance(source, RigCalibration):
        return float(source.sonar.vertical_aperture_rad) / 2
    ap = frame.vertical_aperture_rad if frame is not None else None
    return float(ap) / 2 if ap else math.radians(10.0)


#: A stereo fit with fewer inlier points than this is not taken (too little texture).
STEREO_MIN_INLIERS = 500


def _close(a: ScenePlane, b: ScenePlane) -> bool:
    """Planes within 1 cm and 0.3 degree: the maps would not change visibly."""
    cos = float(np.clip(a.normal @ b.normal, -1.0, 1.0))
    return abs(a.offset_m - b.offset_m) <= 0.01 and math.degrees(math.acos(cos)) <= 0.3


class StereoPlaneFitter:
    """The scene plane from the stereo pair camera1/camera2, fitted off the frame path.

    :meth:`plane` starts a fit (:func:`sonoptic.fusion.stereo_plane`, matching at
    :data:`STEREO_WIDTH_PX`, ~0.3-0.9 s of CPU at 1280x720) on a worker thread at most
    every :data:`STEREO_PERIOD_S`, so the panes keep their frame rate; the last good
    plane is used meanwhile, and a new plane within 1 cm / 0.3 degrees of it is not
    taken, so the cached fusion maps stay valid while the rig holds still. One fitter
    per rig source (the engine owns it); :meth:`close` stops its thread.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.current: ScenePlane | None = None
        self.error: str | None = None
        self._fit_time = -math.inf
        self._busy = False
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sonoptic-stereo")

    def close(self) -> None:
        self._pool.shutdown(wait=True)

    def _fit(self, i1: NDArray[np.uint8], i2: NDArray[np.uint8],
             source: Rig | RigCalibration) -> None:
        try:
            c1 = _calibration(source, "camera1", (i1.shape[1], i1.shape[0]))
            c2 = _calibration(source, "camera2", (i2.shape[1], i2.shape[0]))
            fit = stereo_plane(i1, i2, c1, c2, half_aperture_rad=_half_aperture(source),
                               scale=min(1.0, max(0.1, STEREO_WIDTH_PX / i1.shape[1])))
            if fit.inliers < STEREO_MIN_INLIERS:
                raise FusionError(f"only {fit.inliers} of {fit.n_points} stereo points on one "
                                  f"plane (< {STEREO_MIN_INLIERS}): too little texture")
            with self._lock:
                if self.current is None or not _close(self.current, fit.plane):
                    self.current = fit.plane
                self.error = None
        except Exception as exc:  # reported in the fused pane, never fatal
            with self._lock:
                self.error = f"stereo plane: {type(exc).__name__}: {exc}"
        finally:
            with self._lock:
                self._busy = False

    def plane(self, images: dict[str, NDArray[np.uint8]], source: Rig | RigCalibration,
              *, now: float) -> ScenePlane:
        """The newest plane (``images``: the raw frames; ``now``: monotonic seconds).

        Raises :class:`~sonoptic.fusion.FusionError` (with the reason) while there is
        no plane yet.
        """
        i1, i2 = images.get("camera1"), images.get("camera2")
        with self._lock:
            due = not self._busy and now - self._fit_time >= STEREO_PERIOD_S
            if due and i1 is not None and i2 is not None:
                self._busy, self._fit_time = True, now
                try:
                    self._pool.submit(self._fit, i1.copy(), i2.copy(), source)
                except RuntimeError:  # closed
                    self._busy = False
            plane, error = self.current, self.error
        if plane is None:
            if i1 is None or i2 is None:
                raise FusionError("stereo needs the images of camera1 and camera2")
            raise FusionError(error or "stereo plane: fitting the first plane ...")
        return plane


def fuse_on_fan(camera_rgb: NDArray[np.uint8], fan_rgb: NDArray[np.uint8],
                geom: fanmod.FanGeometry, source: Rig | RigCalibration, camera: str, *,
                method: str = "plane", mode: str = "blend", opacity: float = 0.6,
                plane: ScenePlane | None = None) -> NDArray[np.uint8]:
    """Camera colour on the fan image (``mode``: ``blend`` or ``modulate`` by echo).

    ``plane``: the scene plane of ``method="stereo"`` (:class:`StereoPlaneFitter`).
    """
    h, w = camera_rgb.shape[:2]
    calib = _calibration(source, camera, (w, h))
    if method == "stereo" and plane is None:
        raise FusionError("fusion method 'stereo' needs the fitted scene plane")
    # a camera that sees no part of the fan is a FusionError naming it (shown in the pane)
    maps = fusion_maps(geom, calib, method=method,
                       plane=CENTRE_PLANE if method == "plane" else plane,
                       half_aperture_rad=_half_aperture(source), n_arc=8)
    return fuse_into_fan(camera_rgb, fan_rgb, maps, opacity=opacity,
                         mode=mode)  # type: ignore[arg-type]


def fuse_on_camera(camera_rgb: NDArray[np.uint8], frame: SonarFrame,
                   source: Rig | RigCalibration, camera: str, *, colormap: str = "turbo",
                   method: str = "plane", opacity: float = 0.8,
                   plane: ScenePlane | None = None) -> NDArray[np.uint8]:
    """The sonar's returns drawn on the camera view, coloured by range, with a legend.

    The returns are placed on the centre plane (``"plane"``), the stereo ``plane``
    (``"stereo"``) or the middle of their elevation arc (``"arc"``).
    """
    h, w = camera_rgb.shape[:2]
    calib = _calibration(source, camera, (w, h))
    return sonar_overlay(camera_rgb, frame, calib,
                         plane=CENTRE_PLANE if method == "plane" else
                         plane if method == "stereo" else None,
                         colormap=colormap, opacity=opacity,
                         half_aperture_rad=_half_aperture(source, frame))
