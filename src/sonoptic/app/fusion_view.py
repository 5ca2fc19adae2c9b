"""Fused panes of the GUI: camera colour on the sonar fan, sonar range on the camera view.

Both use the rig calibration model (:mod:`sonoptic.calibration.model`) built from the
rig the frames were captured with, and a scene plane at the sonar's zero elevation (the
centre of its vertical aperture): a fan pixel is the point ``(x, y, 0)`` of the sonar
frame, seen by the camera at ``CameraCalibration.sonar_to_pixels``; a camera pixel's
ray meets that plane at one (bearing, range). The sampling maps depend only on the
geometry (fan size, camera size, mounts and tilts) and are cached, so a frame costs
one ``cv2.remap`` and one blend.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from sonoptic.calibration.model import CameraCalibration, CameraIntrinsics, Extrinsics
from sonoptic.sim.geometry import camera_matrix, camera_pose, sonar_pose
from sonoptic.sim.scene import Rig
from sonoptic.sonar import fan as fanmod
from sonoptic.sonar.frame import SonarFrame

__all__ = ["camera_calibration", "fuse_on_camera", "fuse_on_fan"]

_CACHE: OrderedDict[tuple[Any, ...], Any] = OrderedDict()
_LOCK = threading.Lock()
_CACHE_SIZE = 8


def _cached(key: tuple[Any, ...], build: Any) -> Any:
    with _LOCK:
        hit = _CACHE.get(key)
        if hit is not None:
            _CACHE.move_to_end(key)
            return hit
    value = build()
    with _LOCK:
        _CACHE[key] = value
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    return value


def camera_calibration(rig: Rig, name: str, size: tuple[int, int]) -> CameraCalibration:
    """The exact calibration of camera ``name`` of a (simulated) rig at image ``size`` (w, h)."""
    cam = rig.camera(name).scaled(*size)
    cp, sp = camera_pose(rig, name), sonar_pose(rig)
    ext = Extrinsics(sp.rotation.T @ cp.rotation, sp.rotation.T @ (cp.translation - sp.translation))
    return CameraCalibration(name, CameraIntrinsics(camera_matrix(cam), np.asarray(cam.distortion),
                                                    (cam.width, cam.height)), ext)


def _rig_key(rig: Rig, name: str) -> tuple[Any, ...]:
    return (rig.camera(name).mount, rig.sonar.mount, rig.position_m, rig.yaw_deg)


def _fan_maps(geom: fanmod.FanGeometry, calib: CameraCalibration, size: tuple[int, int]
              ) -> tuple[NDArray[Any], NDArray[Any], NDArray[np.uint8]]:
    h, w = geom.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    x, y = geom.pixel_to_xy(u, v)
    pts = np.stack([x, y, np.zeros_like(x)], axis=-1)
    uv, front = calib.sonar_to_pixels(pts)
    cw, ch = size
    ok = front & geom.mask & (uv[..., 0] >= 0) & (uv[..., 0] <= cw - 1) & (uv[..., 1] >= 0) \
        & (uv[..., 1] <= ch - 1)
    mx = np.where(ok, uv[..., 0], -10).astype(np.float32)
    my = np.where(ok, uv[..., 1], -10).astype(np.float32)
    m1, m2 = cv2.convertMaps(mx, my, cv2.CV_16SC2)
    return m1, m2, ok.astype(np.uint8)


def fuse_on_fan(camera_rgb: NDArray[np.uint8], fan_rgb: NDArray[np.uint8],
                geom: fanmod.FanGeometry, rig: Rig, camera: str, *, method: str = "blend",
                opacity: float = 0.6, intensity: NDArray[np.uint8] | None = None
                ) -> NDArray[np.uint8]:
    """Camera colour on the fan image (``method``: ``blend`` or ``modulate`` by echo)."""
    ch, cw = camera_rgb.shape[:2]
    key = ("fan", id(geom), geom.shape, camera, (cw, ch), _rig_key(rig, camera))
    m1, m2, ok = _cached(key, lambda: _fan_maps(geom, camera_calibration(rig, camera, (cw, ch)),
                                                (cw, ch)))
    colour = cv2.remap(camera_rgb, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    if method == "modulate" and intensity is not None:
        colour = cv2.multiply(colour, cv2.cvtColor(intensity, cv2.COLOR_GRAY2RGB), scale=1 / 255)
    out = cv2.addWeighted(fan_rgb, 1.0 - opacity, colour, opacity, 0.0)
    keep = fan_rgb.copy()
    cv2.copyTo(out, ok, keep)
    return keep


def _camera_maps(frame: SonarFrame, calib: CameraCalibration, size: tuple[int, int]
                 ) -> tuple[NDArray[Any], NDArray[Any], NDArray[np.uint8], NDArray[np.uint8]]:
    cw, ch = size
    u, v = np.meshgrid(np.arange(cw, dtype=np.float64), np.arange(ch, dtype=np.float64))
    pix = np.stack([u, v], axis=-1).reshape(-1, 1, 2)
    k = calib.intrinsics.camera_matrix
    norm = cv2.undistortPoints(pix, k, calib.intrinsics.dist_coeffs).reshape(-1, 2)
    d_c = np.concatenate([norm, np.ones((norm.shape[0], 1))], axis=1)
    ext = calib.camera_to_sonar
    d_s = d_c @ ext.rotation.T
    o = ext.translation_m
    with np.errstate(divide="ignore", invalid="ignore"):
        s = -o[2] / d_s[:, 2]
    hit = np.isfinite(s) & (s > 0)
    px = o[0] + s * d_s[:, 0]
    py = o[1] + s * d_s[:, 1]
    b = np.arctan2(px, py)
    r = np.hypot(px, py)
    geom = fanmod.fan_geometry(frame.bearings_rad, frame.ranges_m, height=64)
    ok = hit & geom.contains_polar(b, r)
    beam, row = geom.polar_to_index(np.where(ok, b, 0.0), np.where(ok, r, 0.0))
    mx = np.where(ok, beam, -10).astype(np.float32).reshape(ch, cw)
    my = np.where(ok, row, -10).astype(np.float32).reshape(ch, cw)
    m1, m2 = cv2.convertMaps(mx, my, cv2.CV_16SC2)
    rr = np.where(ok, r, np.nan).reshape(ch, cw)
    span = float(frame.ranges_m[-1] - frame.ranges_m[0])
    step = 0.5 if span <= 6 else 1.0 if span <= 15 else 5.0 if span <= 60 else 10.0
    with np.errstate(invalid="ignore"):
        band = np.floor(rr / step)
    edge = np.zeros((ch, cw), bool)
    edge[:, 1:] |= band[:, 1:] != band[:, :-1]
    edge[1:, :] |= band[1:, :] != band[:-1, :]
    edge &= np.isfinite(rr)
    edge[:, 1:] &= np.isfinite(rr[:, :-1])
    edge[1:, :] &= np.isfinite(rr[:-1, :])
    return m1, m2, ok.reshape(ch, cw).astype(np.uint8), edge.astype(np.uint8)


def fuse_on_camera(camera_rgb: NDArray[np.uint8], frame: SonarFrame, rig: Rig, camera: str, *,
                   colormap: str = "inferno", method: str = "blend", opacity: float = 0.6,
                   rings: bool = True) -> NDArray[np.uint8]:
    """Sonar echoes (colormapped) and iso-range lines drawn on the camera view."""
    ch, cw = camera_rgb.shape[:2]
    key = ("cam", frame.bearings_rad.tobytes(), frame.ranges_m.tobytes(), camera, (cw, ch),
           _rig_key(rig, camera))
    m1, m2, ok, edge = _cached(key, lambda: _camera_maps(
        frame, camera_calibration(rig, camera, (cw, ch)), (cw, ch)))
    polar = np.asarray(frame.intensity, dtype=np.uint8)
    sonar_rgb = fanmod.colorize(polar, colormap)
    warped = cv2.remap(sonar_rgb, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    if method == "modulate":
        echo = cv2.remap(polar, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        w = (echo.astype(np.float32) * (opacity / 255.0))[:, :, None]
        out: Any = np.asarray(camera_rgb * (1 - w) + warped * w, dtype=np.uint8)
    else:
        out = cv2.addWeighted(camera_rgb, 1.0 - opacity, warped, opacity, 0.0)
    keep = camera_rgb.copy()
    cv2.copyTo(out, ok, keep)
    if rings:
        keep[edge.astype(bool)] = (170, 220, 255)
    return keep

