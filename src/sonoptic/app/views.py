"""The GUI's panes: camera 1, camera 2, the sonar fan and the fused view, from one frame set.

:class:`ViewSettings` holds every display control (enhancement on/off and its main
parameters, sonar range/gain/contrast/colormap, rings and bearing lines, fusion view,
method and opacity), validated field by field (:meth:`ViewSettings.updated` names the bad
key and value). :func:`render_panes` turns a :class:`~sonoptic.app.source.FrameSet` into
RGB images, one per pane; the fan geometry and the fusion maps are cached, so a frame is
a few LUT / remap / blend calls.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from sonoptic.app.fusion_view import FUSION_METHODS, fuse_on_camera, fuse_on_fan
from sonoptic.errors import SonopticError
from sonoptic.optical import enhance
from sonoptic.sonar import fan as fanmod
from sonoptic.sonar.enhance import enhance_sonar
from sonoptic.sonar.frame import SonarFrame

__all__ = ["PANES", "ControlError", "PaneImages", "ViewSettings", "render_panes",
           "sonar_display_frame"]

#: The video panes, in page order.
PANES: tuple[str, ...] = ("camera1", "camera2", "sonar", "fused")

FUSION_VIEWS = ("fan", "camera")
FUSION_MODES = ("blend", "modulate")


class ControlError(SonopticError, ValueError):
    """A control value the GUI refuses (the message names the key and the value)."""


# name -> (kind, lo, hi or choices)
_SPEC: dict[str, tuple[str, Any, Any]] = {
    "enhance_camera": ("bool", None, None),
    "alpha": ("float", 0.0, 5.0),
    "beta": ("float", 0.0, 5.0),
    "clahe_clip_limit": ("float", 0.0, 100.0),
    "unsharp_gamma": ("float", 0.0, 20.0),
    "enhance_sonar": ("bool", None, None),
    "sonar_gamma": ("float", 0.05, 5.0),
    "median_ksize": ("oddint", 1, 15),
    "colormap": ("choice", None, tuple(sorted(fanmod.COLORMAPS))),
    "gain_db": ("float", -20.0, 20.0),
    "contrast": ("float", 0.2, 5.0),
    "range_m": ("float", 0.5, 200.0),
    "rings": ("bool", None, None),
    "bearing_lines": ("bool", None, None),
    "fusion_view": ("choice", None, FUSION_VIEWS),
    "fusion_method": ("choice", None, FUSION_METHODS),
    "fusion_mode": ("choice", None, FUSION_MODES),
    "fusion_camera": ("choice", None, ("camera1", "camera2")),
    "opacity": ("float", 0.0, 1.0),
    "jpeg_quality": ("int", 30, 95),
}


@dataclass(frozen=True)
class ViewSettings:
    """Display controls (all validated; see :data:`_SPEC` for ranges)."""

    enhance_camera: bool = False
    alpha: float = 1.8
    beta: float = 1.3
    clahe_clip_limit: float = 20.0
    unsharp_gamma: float = 3.0
    enhance_sonar: bool = False
    sonar_gamma: float = 0.2
    median_ksize: int = 5
    colormap: str = "inferno"
    gain_db: float = 0.0
    contrast: float = 1.0
    range_m: float = 200.0
    rings: bool = True
    bearing_lines: bool = True
    fusion_view: str = "fan"
    fusion_method: str = "plane"
    fusion_mode: str = "blend"
    fusion_camera: str = "camera1"
    opacity: float = 0.6
    jpeg_quality: int = 80

    def updated(self, values: dict[str, Any]) -> ViewSettings:
        """A copy with ``values`` applied; every key and value is checked first."""
        if not isinstance(values, dict):
            raise ControlError(f"settings must be an object of name: value, got {values!r}")
        clean: dict[str, Any] = {}
        for key, val in values.items():
            if key not in _SPEC:
                raise ControlError(f"unknown setting {key!r}; known: {sorted(_SPEC)}")
            kind, lo, hi = _SPEC[key]
            if kind == "bool":
                if not isinstance(val, bool):
                    raise ControlError(f"setting {key!r} must be true or false, got {val!r}")
            elif kind == "choice":
                if val not in hi:
                    raise ControlError(f"setting {key!r} must be one of {list(hi)}, got {val!r}")
            else:
                if isinstance(val, bool) or not isinstance(val, int | float):
                    raise ControlError(f"setting {key!r} must be a number, got {val!r}")
                if not (math.isfinite(val) and lo <= val <= hi):
                    raise ControlError(f"setting {key!r} must be within {lo}..{hi}, got {val!r}")
                if kind in ("int", "oddint"):
                    if int(val) != val or (kind == "oddint" and int(val) % 2 == 0):
                        what = "an odd integer" if kind == "oddint" else "an integer"
                        raise ControlError(f"setting {key!r} must be {what}, got {val!r}")
                    val = int(val)
                else:
                    val = float(val)
            clean[key] = val
        return dataclasses.replace(self, **clean)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @staticmethod
    def spec() -> dict[str, dict[str, Any]]:
        """The control table for the page (kind, range or choices)."""
        out = {}
        for k, (kind, lo, hi) in _SPEC.items():
            out[k] = ({"kind": kind, "choices": list(hi)} if kind == "choice" else
                      {"kind": kind} if kind == "bool" else {"kind": kind, "min": lo, "max": hi})
        return out


@dataclass
class PaneImages:
    """RGB images by pane name plus the fan geometry (for the measuring tool)."""

    images: dict[str, NDArray[np.uint8]]
    fan_geometry: fanmod.FanGeometry | None
    sonar_polar: NDArray[Any] | None  # displayed polar intensity (for CNR)
    errors: dict[str, str] = dataclasses.field(default_factory=dict)  # pane -> why missing


_LUT_CACHE: dict[tuple[float, float], NDArray[np.uint8]] = {}


def _gain_lut(gain_db: float, contrast: float) -> NDArray[np.uint8]:
    key = (round(gain_db, 3), round(contrast, 3))
    lut = _LUT_CACHE.get(key)
    if lut is None:
        x = np.arange(256, dtype=np.float64) / 255.0
        y = np.clip(x * 10 ** (gain_db / 20.0), 0, 1) ** (1.0 / contrast)
        lut = np.round(y * 255).astype(np.uint8)
        if len(_LUT_CACHE) > 64:
            _LUT_CACHE.clear()
        _LUT_CACHE[key] = lut
    return lut


def sonar_display_frame(frame: SonarFrame, s: ViewSettings) -> SonarFrame:
    """The ping as displayed: cut to the range, enhanced if asked, in uint8 with gain."""
    f = frame
    if s.range_m < f.range_max_m:
        n = int(np.searchsorted(f.ranges_m, s.range_m, side="right"))
        if n >= 2:
            f = f.replace(intensity=f.intensity[:n], ranges_m=f.ranges_m[:n])
    if s.enhance_sonar:
        f = enhance_sonar(f, median_ksize=s.median_ksize, gamma=s.sonar_gamma)
    data = f.intensity
    if data.dtype != np.uint8:
        lo, hi = fanmod.display_range(data)
        data = fanmod.to_uint8(data, vmin=lo, vmax=hi)
    if s.gain_db != 0.0 or s.contrast != 1.0:
        data = cv2.LUT(np.ascontiguousarray(data), _gain_lut(s.gain_db, s.contrast))
    return f.replace(intensity=np.ascontiguousarray(data))


def render_panes(fs: Any, s: ViewSettings, *, fan_height: int) -> PaneImages:
    """Render every pane of frame set ``fs`` under settings ``s``.

    Missing sensors give no image for their pane (the page shows "no signal").
    """
    images: dict[str, NDArray[np.uint8]] = {}
    errors: dict[str, str] = {}
    for name in ("camera1", "camera2"):
        img = fs.images.get(name)
        if img is None:
            continue
        if s.enhance_camera:
            img = enhance(img, alpha=s.alpha, beta=s.beta, clahe_clip_limit=s.clahe_clip_limit,
                          unsharp_gamma=s.unsharp_gamma)
        images[name] = img
    geom = None
    polar = None
    if fs.sonar is not None:
        disp = sonar_display_frame(fs.sonar, s)
        polar = disp.intensity
        geom = fanmod.fan_geometry(disp.bearings_rad, disp.ranges_m, height=fan_height)
        fan8 = geom.warp(polar)
        rgb = fanmod.colorize(fan8, s.colormap)
        geom.set_outside(rgb, (12, 16, 22))
        base = rgb.copy() if s.rings or s.bearing_lines else rgb
        if s.rings or s.bearing_lines:
            fanmod.draw_overlay(rgb, geom, rings=s.rings, bearing_lines=s.bearing_lines,
                                color=(170, 220, 255))
        images["sonar"] = rgb
        cam = images.get(s.fusion_camera)
        calib = fs.calibration if fs.calibration is not None else fs.rig
        if cam is None:
            errors["fused"] = f"no image from {s.fusion_camera}"
        elif calib is None:
            errors["fused"] = "no calibration: give the rig a calibration file"
        else:
            try:
                if s.fusion_view == "fan":
                    fused = fuse_on_fan(cam, base, geom, calib, s.fusion_camera,
                                        method=s.fusion_method, mode=s.fusion_mode,
                                        opacity=s.opacity)
                    if s.rings or s.bearing_lines:
                        fanmod.draw_overlay(fused, geom, rings=s.rings,
                                            bearing_lines=s.bearing_lines,
                                            color=(170, 220, 255))
                else:
                    fused = fuse_on_camera(cam, disp, calib, s.fusion_camera,
                                           colormap="turbo", method=s.fusion_method,
                                           opacity=s.opacity)
                images["fused"] = fused
            except Exception as exc:  # one pane failing must not stop the others
                errors["fused"] = f"fusion failed: {type(exc).__name__}: {exc}"
    return PaneImages(images, geom, polar, errors)
