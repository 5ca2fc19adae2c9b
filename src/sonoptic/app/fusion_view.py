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
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sonoptic.calibration.model import (
    CameraCalibration,
    CameraIntrinsics,
    Extrinsics,
    RigCalibration,
)
from sonoptic.fusion import ScenePlane, fuse_into_fan, fusion_maps
from sonoptic.fusion.overlay import sonar_overlay
from sonoptic.sim.geometry import camera_matrix, camera_pose, sonar_pose
from sonoptic.sim.scene import Rig
from sonoptic.sonar import fan as fanmod
from sonoptic.sonar.frame import SonarFrame

__all__ = ["CENTRE_PLANE", "FUSION_METHODS", "camera_calibration", "fuse_on_camera",
           "fuse_on_fan"]

#: Elevation choices offered in the GUI.
FUSION_METHODS = ("plane", "arc")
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


def fuse_on_fan(camera_rgb: NDArray[np.uint8], fan_rgb: NDArray[np.uint8],
                geom: fanmod.FanGeometry, source: Rig | RigCalibration, camera: str, *,
                method: str = "plane", mode: str = "blend", opacity: float = 0.6
                ) -> NDArray[np.uint8]:
    """Camera colour on the fan image (``mode``: ``blend`` or ``modulate`` by echo)."""
    h, w = camera_rgb.shape[:2]
    calib = _calibration(source, camera, (w, h))
    maps = fusion_maps(geom, calib, method=method,
                       plane=CENTRE_PLANE if method == "plane" else None,
                       half_aperture_rad=_half_aperture(source), n_arc=8)
    return fuse_into_fan(camera_rgb, fan_rgb, maps, opacity=opacity,
                         mode=mode)  # type: ignore[arg-type]


def fuse_on_camera(camera_rgb: NDArray[np.uint8], frame: SonarFrame,
                   source: Rig | RigCalibration, camera: str, *, colormap: str = "turbo",
                   method: str = "plane", opacity: float = 0.8) -> NDArray[np.uint8]:
    """The sonar's returns drawn on the camera view, coloured by range, with a legend."""
    h, w = camera_rgb.shape[:2]
    calib = _calibration(source, camera, (w, h))
    return sonar_overlay(camera_rgb, frame, calib,
                         plane=CENTRE_PLANE if method == "plane" else None,
                         colormap=colormap, opacity=opacity,
                         half_aperture_rad=_half_aperture(source, frame))
