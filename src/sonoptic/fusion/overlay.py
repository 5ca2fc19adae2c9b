"""Sonar -> optical overlay (sonar returns drawn into a camera image, coloured by range)
and coloured 3-D points of the sonar returns (PLY export).

A return in cell ``(bearing, range)`` lies somewhere on its elevation arc. With a scene
plane the point where the arc meets the plane is drawn; without one the whole arc is
drawn (a short vertical streak in the camera image), which shows honestly where the
echo may come from.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from sonoptic.calibration.model import CameraCalibration
from sonoptic.fusion.geometry import (
    FusionError,
    ScenePlane,
    arc_points,
    plane_elevation,
    project_to_camera,
)
from sonoptic.sonar.fan import colorize
from sonoptic.sonar.frame import SonarFrame

__all__ = ["coloured_returns", "return_points", "returns_mask", "sonar_overlay", "write_ply"]

F64 = NDArray[np.float64]


def returns_mask(frame: SonarFrame, *, threshold: float | None = None,
                 z_score: float = 3.0) -> NDArray[np.bool_]:
    """Polar cells counted as returns.

    With ``threshold``: intensity above it. Otherwise the frame is median-filtered
    (5 x 5) and box-smoothed (5 beams x 9 bins), and a cell is a return when it stands
    ``z_score`` robust standard deviations (1.4826 MAD) above the median of its range
    row: the time-varied gain lifts the noise with range, so one global threshold would
    pick the far noise instead of the echoes.
    """
    data = np.asarray(frame.intensity)
    if threshold is not None:
        return np.asarray(data > threshold)
    if not z_score > 0:
        raise FusionError(f"z_score: expected > 0, got {z_score!r}")
    if data.dtype == np.uint8:
        sm = cv2.medianBlur(data, 5).astype(np.float32)
    else:
        sm = cv2.medianBlur(np.clip(data, -1e30, 1e30).astype(np.float32), 5)
    sm = np.asarray(cv2.blur(sm, (5, 9)), dtype=np.float32)
    med = np.median(sm, axis=1, keepdims=True)
    mad = np.median(np.abs(sm - med), axis=1, keepdims=True) * 1.4826 + 1e-6
    return np.asarray((sm - med) / mad > z_score)


def return_points(frame: SonarFrame, *, mask: NDArray[np.bool_] | None = None,
                  plane: ScenePlane | None = None, half_aperture_rad: float | None = None,
                  n_arc: int = 41, bearing_model: str = "atan2"
                  ) -> tuple[F64, NDArray[np.intp]]:
    """3-D points (sonar frame) of the returns, and the flat polar cell index of each.

    With ``plane`` one point per cell whose arc meets it; without, ``n_arc`` points
    along each arc.
    """
    m = returns_mask(frame) if mask is None else np.asarray(mask, dtype=bool)
    if m.shape != frame.shape:
        raise FusionError(f"returns mask shape {m.shape} does not match the frame "
                          f"{frame.shape}")
    half = half_aperture_rad if half_aperture_rad is not None else (
        (frame.vertical_aperture_rad or math.radians(20.0)) / 2)
    rows, cols = np.nonzero(m)
    b = np.asarray(frame.bearings_rad)[cols]
    r = np.asarray(frame.ranges_m)[rows]
    cell = rows * frame.shape[1] + cols
    if plane is not None:
        e, ok = plane_elevation(b, r, plane, half_aperture_rad=half, bearing_model=bearing_model)
        return arc_points(b[ok], r[ok], e[ok], bearing_model=bearing_model), cell[ok]
    phis = np.linspace(-half, half, max(1, int(n_arc)))
    pts = arc_points(b[:, None], r[:, None], phis[None, :], bearing_model=bearing_model)
    return pts.reshape(-1, 3), np.repeat(cell, phis.size)


def _legend(image: NDArray[np.uint8], lo: float, hi: float, colormap: str) -> None:
    h, w = image.shape[:2]
    bar_h, bar_w = int(h * 0.5), max(12, w // 80)
    x0, y0 = w - bar_w - max(70, w // 22), (h - bar_h) // 2
    ramp = np.linspace(255, 0, bar_h).astype(np.uint8)[:, None].repeat(bar_w, 1)
    image[y0:y0 + bar_h, x0:x0 + bar_w] = colorize(ramp, colormap)
    cv2.rectangle(image, (x0 - 1, y0 - 1), (x0 + bar_w, y0 + bar_h), (255, 255, 255), 1)
    font = max(0.4, h / 1800)
    thick = max(1, round(h / 900))
    for k in range(5):
        val = lo + (hi - lo) * k / 4
        y = int(y0 + bar_h - 1 - k * (bar_h - 1) / 4)
        cv2.line(image, (x0 + bar_w, y), (x0 + bar_w + 5, y), (255, 255, 255), thick)
        cv2.putText(image, f"{val:.2f} m", (x0 + bar_w + 8, y + 5), cv2.FONT_HERSHEY_SIMPLEX,
                    font, (255, 255, 255), thick, cv2.LINE_AA)
    cv2.putText(image, "sonar range", (x0 - 20, y0 - 12), cv2.FONT_HERSHEY_SIMPLEX, font,
                (255, 255, 255), thick, cv2.LINE_AA)


def sonar_overlay(camera_image: NDArray[np.uint8], frame: SonarFrame,
                  camera: CameraCalibration, *, plane: ScenePlane | None = None,
                  mask: NDArray[np.bool_] | None = None, colormap: str = "turbo",
                  opacity: float = 0.8, range_limits_m: tuple[float, float] | None = None,
                  legend: bool = True, half_aperture_rad: float | None = None,
                  bearing_model: str = "atan2", dot_px: int = 3) -> NDArray[np.uint8]:
    """Draw the sonar's returns into a camera image, coloured by range, with a legend.

    Parameters
    ----------
    camera_image : ndarray (H, W, 3) uint8
        The camera frame at its calibrated size.
    frame : SonarFrame
        The ping taken with it.
    camera : CameraCalibration
    plane : ScenePlane, optional
        Where the returns lie (else each return's whole elevation arc is drawn).
    mask : bool array (n_ranges, n_beams), optional
        Which cells are returns (default :func:`returns_mask`).
    colormap : str
        A :data:`sonoptic.sonar.fan.COLORMAPS` name.
    opacity : float
        Of the drawn returns over the image.
    range_limits_m : (float, float), optional
        Colour scale (default: the returns' range span).
    legend : bool
        Draw the colour bar with range labels.

    Returns
    -------
    ndarray (H, W, 3) uint8
    """
    img = np.asarray(camera_image)
    w, h = camera.intrinsics.image_size
    if img.shape != (h, w, 3) or img.dtype != np.uint8:
        raise FusionError(f"camera image of {camera.name!r}: expected uint8 {w}x{h} RGB "
                          f"(its calibration), got {img.dtype} {img.shape}")
    if not 0.0 <= opacity <= 1.0:
        raise FusionError(f"opacity: expected within 0..1, got {opacity!r}")
    pts, _ = return_points(frame, mask=mask, plane=plane, half_aperture_rad=half_aperture_rad,
                           bearing_model=bearing_model)
    out = img.copy()
    uv, seen, _ = project_to_camera(pts, camera)
    rng = np.linalg.norm(pts, axis=1)[seen]
    uv = uv[seen]
    if range_limits_m is None:
        lo, hi = ((float(np.percentile(rng, 2)), float(np.percentile(rng, 98))) if rng.size
                  else (0.0, 1.0))
    else:
        lo, hi = (float(v) for v in range_limits_m)
    if not hi > lo:
        hi = lo + 0.1
    if rng.size:
        code = np.clip((rng - lo) / (hi - lo) * 255, 0, 255).astype(np.uint8)
        lut = colorize(np.arange(256, dtype=np.uint8)[None, :], colormap)[0]
        layer = np.zeros_like(out)
        hit = np.zeros((h, w), dtype=np.uint8)
        ui = np.clip(np.rint(uv[:, 0]).astype(np.intp), 0, w - 1)
        vi = np.clip(np.rint(uv[:, 1]).astype(np.intp), 0, h - 1)
        order = np.argsort(-rng)  # near returns drawn last (on top)
        layer[vi[order], ui[order]] = lut[code[order]]
        hit[vi, ui] = 255
        if dot_px > 1:
            kern = np.ones((dot_px, dot_px), np.uint8)
            layer = np.asarray(cv2.dilate(layer, kern), dtype=np.uint8)
            hit = np.asarray(cv2.dilate(hit, kern), dtype=np.uint8)
        mixed = cv2.addWeighted(out, 1.0 - opacity, layer, opacity, 0.0)
        cv2.copyTo(mixed, hit, out)
    if legend:
        _legend(out, lo, hi, colormap)
    return out


def write_ply(path: str | Path, points: NDArray[np.floating], colors: NDArray[np.uint8], *,
              binary: bool = True) -> Path:
    """Write coloured points as a PLY file (``x y z`` float32, ``red green blue`` uchar).

    Raises
    ------
    FusionError
        Shapes that do not match.
    """
    p = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    c = np.asarray(colors)
    if c.shape != p.shape or c.dtype != np.uint8:
        raise FusionError(f"colors: expected uint8 of shape {p.shape}, got {c.dtype} {c.shape}")
    path = Path(path)
    header = ("ply\n"
              f"format {'binary_little_endian' if binary else 'ascii'} 1.0\n"
              "comment sonoptic fused sonar returns (sonar frame: x right, y forward, z up; m)\n"
              f"element vertex {p.shape[0]}\n"
              "property float x\nproperty float y\nproperty float z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n")
    if binary:
        rec = np.empty(p.shape[0], dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                                          ("r", "u1"), ("g", "u1"), ("b", "u1")])
        rec["x"], rec["y"], rec["z"] = p[:, 0], p[:, 1], p[:, 2]
        rec["r"], rec["g"], rec["b"] = c[:, 0], c[:, 1], c[:, 2]
        with open(path, "wb") as fh:
            fh.write(header.encode("ascii"))
            fh.write(rec.tobytes())
    else:
        with open(path, "w", encoding="ascii") as fh:
            fh.write(header)
            for (x, y, z), (r, g, b) in zip(p.tolist(), c.tolist(), strict=True):
                fh.write(f"{x:.4f} {y:.4f} {z:.4f} {r} {g} {b}\n")
    return path


def coloured_returns(frame: SonarFrame, images: dict[str, NDArray[np.uint8]],
                     cameras: list[CameraCalibration], *, plane: ScenePlane | None = None,
                     mask: NDArray[np.bool_] | None = None, half_aperture_rad: float | None = None,
                     bearing_model: str = "atan2") -> tuple[F64, NDArray[np.uint8]]:
    """Sonar returns as 3-D points with the colour of the first camera that sees each
    (grey by echo strength where none does)."""
    pts, cell = return_points(frame, mask=mask, plane=plane,
                              half_aperture_rad=half_aperture_rad, bearing_model=bearing_model)
    inten = np.clip(np.asarray(frame.intensity, dtype=np.float64).reshape(-1)[cell], 0, 255)
    g = inten.astype(np.uint8)
    col = np.stack([g, g, g], axis=1)
    done = np.zeros(pts.shape[0], dtype=bool)
    for cam in cameras:
        img = images[cam.name]
        uv, seen, _ = project_to_camera(pts, cam)
        sel = seen & ~done
        ui = np.clip(np.rint(uv[sel, 0]).astype(np.intp), 0, img.shape[1] - 1)
        vi = np.clip(np.rint(uv[sel, 1]).astype(np.intp), 0, img.shape[0] - 1)
        col[sel] = img[vi, ui]
        done |= sel
    return pts, col
