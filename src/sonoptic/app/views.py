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
import functools
import math
import time
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from sonoptic.app.fusion_view import (
    FUSION_METHODS,
    StereoPlaneFitter,
    fuse_on_camera,
    fuse_on_fan,
)
from sonoptic.errors import SonopticError
from sonoptic.fusion import FusionError
from sonoptic.optical import EnhanceParams, enhance
from sonoptic.optical.pipeline import ENHANCE_PRESETS
from sonoptic.sim.scene import Rig
from sonoptic.sonar import fan as fanmod
from sonoptic.sonar.enhance import SONAR_PRESETS, SonarEnhanceParams, enhance_sonar
from sonoptic.sonar.frame import SonarFrame

__all__ = ["CAMERA_PRESET_CONTROLS", "PANES", "SONAR_PRESET_CONTROLS", "ControlError",
           "PaneImages", "ViewSettings", "camera_work_image", "fit_size", "range_normalize",
           "render_panes", "shrink", "sonar_display_frame", "work_size"]

#: The video panes, in page order.
PANES: tuple[str, ...] = ("camera1", "camera2", "sonar", "fused")

FUSION_VIEWS = ("fan", "camera")
#: Display scaling of the sonar: ``"range"`` normalises every range to its background
#: level (:func:`range_normalize`), ``"off"`` shows the sonar's own levels.
SONAR_AUTO_GAIN = ("range", "off")
FUSION_MODES = ("blend", "modulate")


class ControlError(SonopticError, ValueError):
    """A control value the GUI refuses (the message names the key and the value)."""


#: Camera enhancement: the GUI setting names (= :class:`~sonoptic.optical.EnhanceParams`
#: fields) of each preset's main parameters, the sliders the page shows for it.
CAMERA_PRESET_CONTROLS: dict[str, tuple[str, ...]] = {
    "default": ("alpha", "stretch_percent", "gray_world_auto", "gray_world_strength",
                "contrast_gamma",
                "unsharp_sigma", "denoise_sigma", "output_stretch_percent"),
    "article": ("alpha", "beta", "clahe_clip_limit", "unsharp_gamma", "unsharp_sigma"),
}
#: Every camera setting that is an :class:`~sonoptic.optical.EnhanceParams` field.
_CAMERA_FIELDS: tuple[str, ...] = ("alpha", "beta", "stretch_percent", "gray_world_auto",
                                   "gray_world_strength",
                                   "contrast_gamma", "clahe_clip_limit", "unsharp_gamma",
                                   "unsharp_sigma", "denoise_sigma", "output_stretch_percent")

#: Sonar enhancement: GUI setting name -> :class:`~sonoptic.sonar.enhance.SonarEnhanceParams`
#: field.
_SONAR_FIELDS: dict[str, str] = {"median_ksize": "median_ksize", "sonar_gamma": "gamma",
                                 "sonar_smooth_rows": "smooth_rows",
                                 "sonar_smooth_cols": "smooth_cols"}
#: The sliders the page shows for each sonar preset.
SONAR_PRESET_CONTROLS: dict[str, tuple[str, ...]] = {
    "default": ("median_ksize", "sonar_smooth_rows", "sonar_smooth_cols", "sonar_gamma"),
    "article": ("median_ksize", "sonar_gamma"),
}


def _camera_values(name: str) -> dict[str, Any]:
    p = EnhanceParams.preset(name)
    return {k: getattr(p, k) for k in _CAMERA_FIELDS}


def _sonar_values(name: str) -> dict[str, Any]:
    p = SonarEnhanceParams.preset(name)
    return {k: getattr(p, f) for k, f in _SONAR_FIELDS.items()}


# name -> (kind, lo, hi or choices)
_SPEC: dict[str, tuple[str, Any, Any]] = {
    "enhance_camera": ("bool", None, None),
    "camera_preset": ("choice", None, tuple(sorted(ENHANCE_PRESETS))),
    "alpha": ("float", 0.0, 5.0),
    "beta": ("float", 0.0, 5.0),
    "stretch_percent": ("float", 0.0, 25.0),
    "gray_world_auto": ("bool", None, None),
    "gray_world_strength": ("float", 0.0, 1.0),
    "contrast_gamma": ("float", 0.1, 10.0),
    "clahe_clip_limit": ("float", 0.0, 100.0),
    "unsharp_gamma": ("float", 0.0, 20.0),
    "unsharp_sigma": ("float", 0.0, 100.0),
    "denoise_sigma": ("float", 0.0, 100.0),
    "output_stretch_percent": ("float", 0.0, 25.0),
    "enhance_sonar": ("bool", None, None),
    "sonar_preset": ("choice", None, tuple(sorted(SONAR_PRESETS))),
    "sonar_gamma": ("float", 0.05, 5.0),
    "median_ksize": ("oddint", 1, 15),
    "sonar_smooth_rows": ("oddint", 1, 31),
    "sonar_smooth_cols": ("oddint", 1, 31),
    "colormap": ("choice", None, tuple(sorted(fanmod.COLORMAPS))),
    "sonar_auto_gain": ("choice", None, SONAR_AUTO_GAIN),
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
    "camera_max_width": ("int", 0, 8192),
    "fan_max_height": ("int", 0, 8192),
    "enhance_at_display": ("bool", None, None),
}


@dataclass(frozen=True)
class ViewSettings:
    """Display controls (all validated; see :data:`_SPEC` for ranges).

    The enhancement of the cameras is :func:`sonoptic.optical.enhance` with
    ``EnhanceParams.preset(camera_preset)`` changed by the camera fields here; the sonar
    one is :func:`sonoptic.sonar.enhance.enhance_sonar` with ``sonar_preset`` likewise.
    Setting ``camera_preset`` / ``sonar_preset`` resets those fields to the preset's
    values (other values of the same update are applied after that). Defaults: both
    enhancements on, with the ``default`` presets.
    """

    enhance_camera: bool = True
    camera_preset: str = "default"
    alpha: float = ENHANCE_PRESETS["default"].alpha
    beta: float = ENHANCE_PRESETS["default"].beta
    stretch_percent: float = ENHANCE_PRESETS["default"].stretch_percent
    #: The gray-world strength taken from the image's own contrast (the default preset);
    #: off: ``gray_world_strength`` is used.
    gray_world_auto: bool = ENHANCE_PRESETS["default"].gray_world_auto
    gray_world_strength: float = ENHANCE_PRESETS["default"].gray_world_strength
    contrast_gamma: float = ENHANCE_PRESETS["default"].contrast_gamma
    clahe_clip_limit: float = ENHANCE_PRESETS["default"].clahe_clip_limit
    unsharp_gamma: float = ENHANCE_PRESETS["default"].unsharp_gamma
    unsharp_sigma: float = ENHANCE_PRESETS["default"].unsharp_sigma
    denoise_sigma: float = ENHANCE_PRESETS["default"].denoise_sigma
    output_stretch_percent: float = ENHANCE_PRESETS["default"].output_stretch_percent
    enhance_sonar: bool = True
    sonar_preset: str = "default"
    sonar_gamma: float = SONAR_PRESETS["default"].gamma
    median_ksize: int = SONAR_PRESETS["default"].median_ksize
    sonar_smooth_rows: int = SONAR_PRESETS["default"].smooth_rows
    sonar_smooth_cols: int = SONAR_PRESETS["default"].smooth_cols
    colormap: str = "inferno"
    #: ``"range"``: each range bin divided by its background level (see
    #: :func:`range_normalize`), what an operator of Oculus (Gain Assist) or ARIS
    #: (auto gain) viewers expects; the far-range receiver noise that the TVG raises no
    #: longer outshines the echoes. ``gain_db`` and ``contrast`` apply after it.
    sonar_auto_gain: str = "range"
    gain_db: float = 0.0
    contrast: float = 1.0
    range_m: float = 200.0
    rings: bool = True
    bearing_lines: bool = True
    fusion_view: str = "fan"
    fusion_method: str = "stereo"
    fusion_mode: str = "blend"
    fusion_camera: str = "camera1"
    opacity: float = 0.6
    jpeg_quality: int = 80
    #: Camera panes are shown (and enhanced) at most this wide, in pixels (0: the camera's
    #: own size). The grid shows a pane ~500-900 px wide, so 960 loses nothing visible
    #: and makes the render of a 1280x720 frame set 1.2-1.7x cheaper (bench_gui_render).
    camera_max_width: int = 960
    #: The sonar and fused fans are drawn at most this tall (0: no cap). A fan is drawn
    #: at the size its viewers show it (see ``display`` of :func:`render_panes`), so an
    #: enlarged pane gets a large fan and a grid pane a small one; without a viewer's
    #: size (HTTP API, snapshot) it is the engine's fan height (the camera height).
    fan_max_height: int = 0
    #: Enhance a camera pane at the size it is shown (when its viewers name it), with the
    #: pixel-sized parameters (``unsharp_sigma``, ``denoise_sigma``) scaled by the size
    #: ratio so they cover the same part of the scene as at ``camera_max_width``: the
    #: picture in the pane looks the same (33-35 dB PSNR against enhancing at 960 px
    #: and shrinking) at a quarter of the cost for a 480 px pane. Off: enhance at
    #: ``camera_max_width``, then shrink.
    enhance_at_display: bool = True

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
        base: dict[str, Any] = {}
        if "camera_preset" in clean:  # a preset resets its values, then the others apply
            base.update(_camera_values(clean["camera_preset"]))
        if "sonar_preset" in clean:
            base.update(_sonar_values(clean["sonar_preset"]))
        out = dataclasses.replace(self, **{**base, **clean})
        try:  # the enhancement modules' own validation of the combination
            out.camera_params()
            out.sonar_params()
        except ValueError as exc:
            raise ControlError(f"settings {sorted(values)} refused: {exc}") from None
        return out

    def camera_params(self) -> EnhanceParams:
        """The camera enhancement: the preset changed by this object's camera fields."""
        return _camera_params(self.camera_preset,
                              tuple((k, getattr(self, k)) for k in _CAMERA_FIELDS))

    def sonar_params(self) -> SonarEnhanceParams:
        """The sonar enhancement: the preset changed by this object's sonar fields."""
        return dataclasses.replace(SonarEnhanceParams.preset(self.sonar_preset),
                                   **{f: getattr(self, k) for k, f in _SONAR_FIELDS.items()})

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def enhancement_summary(self) -> dict[str, Any]:
        """What the panes show, for telemetry and snapshot metadata."""
        return {
            "camera": {"enabled": self.enhance_camera, "preset": self.camera_preset,
                       "params": self.camera_params().to_dict()},
            "sonar": {"enabled": self.enhance_sonar, "preset": self.sonar_preset,
                      "params": {k: v for k, v in self.sonar_params().to_dict().items()
                                 if k != "full_scale"}},
        }

    @staticmethod
    def spec() -> dict[str, dict[str, Any]]:
        """The control table for the page (kind, range or choices)."""
        out = {}
        for k, (kind, lo, hi) in _SPEC.items():
            out[k] = ({"kind": kind, "choices": list(hi)} if kind == "choice" else
                      {"kind": kind} if kind == "bool" else {"kind": kind, "min": lo, "max": hi})
        return out

    @staticmethod
    def presets() -> dict[str, Any]:
        """Per preset: the sliders to show and the preset's values (for the page)."""
        return {
            "camera": {n: {"controls": list(CAMERA_PRESET_CONTROLS[n]),
                           "values": _camera_values(n)} for n in CAMERA_PRESET_CONTROLS},
            "sonar": {n: {"controls": list(SONAR_PRESET_CONTROLS[n]),
                          "values": _sonar_values(n)} for n in SONAR_PRESET_CONTROLS},
        }


@functools.lru_cache(maxsize=16)
def _camera_params(preset: str, values: tuple[tuple[str, Any], ...]) -> EnhanceParams:
    return EnhanceParams.preset(preset).replace(**dict(values))


@dataclass
class PaneImages:
    """RGB images by pane name plus the fan geometry (for the measuring tool).

    ``images`` are at the size they are shown (see ``display`` of :func:`render_panes`);
    ``work`` holds the camera panes at their working size (``camera_max_width``), before
    the last shrink to the display, for size-independent quality figures. ``timings``:
    milliseconds per stage of this render (see :func:`render_panes`).
    """

    images: dict[str, NDArray[np.uint8]]
    fan_geometry: fanmod.FanGeometry | None
    sonar_polar: NDArray[Any] | None  # displayed polar intensity (for CNR)
    errors: dict[str, str] = dataclasses.field(default_factory=dict)  # pane -> why missing
    notes: dict[str, str] = dataclasses.field(default_factory=dict)  # pane -> shown caveat
    work: dict[str, NDArray[np.uint8]] = dataclasses.field(default_factory=dict)
    timings: dict[str, float] = dataclasses.field(default_factory=dict)


#: Display boxes are rounded up to a multiple of this many pixels (1: used as given).
#: The page sends the exact size in device pixels, so the browser draws every frame 1:1
#: (no resampling: sharper, and cheaper for a software-rendering browser); a resize
#: rebuilds the fan geometry and fusion maps once.
DISPLAY_STEP_PX = 1


#: Largest side of a fan drawn for a viewer's box, in pixels.
MAX_FAN_PX = 2160


def fit_size(size: tuple[int, int], box: tuple[int, int] | None) -> tuple[int, int]:
    """``size`` (w, h) scaled down to fit inside ``box`` (w, h), keeping its aspect.

    Never scales up; ``box`` None (or a zero side) leaves that side free.
    """
    w, h = size
    if box is None:
        return w, h
    bw, bh = box
    f = min(1.0, bw / w if bw > 0 else 1.0, bh / h if bh > 0 else 1.0)
    return max(1, round(w * f)), max(1, round(h * f))


def shrink(img: NDArray[np.uint8], size: tuple[int, int]) -> NDArray[np.uint8]:
    """``img`` scaled down to ``size`` (w, h), anti-aliased and fast.

    Halving steps (2x2 box average, or :func:`cv2.pyrDown` for odd sizes) while the
    image is at least twice the target, then bilinear for the rest (a ratio in
    (0.5, 1]); ~0.3-1 ms for 1280x720 where ``INTER_AREA`` at a non-integer ratio takes
    ~12 ms.
    Returns ``img`` itself when it is not larger than ``size``.
    """
    w, h = size
    if img.shape[1] <= w and img.shape[0] <= h:
        return img
    out = img
    while out.shape[1] >= 2 * w and out.shape[0] >= 2 * h:
        hh, ww = out.shape[:2]
        if hh % 2 == 0 and ww % 2 == 0:  # 2x2 box average: OpenCV's fast integer path
            out = np.asarray(cv2.resize(out, (ww // 2, hh // 2), interpolation=cv2.INTER_AREA),
                             dtype=np.uint8)
        else:
            out = np.asarray(cv2.pyrDown(out), dtype=np.uint8)
    if out.shape[1] != w or out.shape[0] != h:
        out = np.asarray(cv2.resize(out, (w, h), interpolation=cv2.INTER_LINEAR),
                         dtype=np.uint8)
    return out


def work_size(size: tuple[int, int], s: ViewSettings) -> tuple[int, int]:
    """The working size (w, h) of a camera image of ``size`` under ``camera_max_width``."""
    w0, h0 = size
    if 0 < s.camera_max_width < w0:
        return s.camera_max_width, max(1, round(h0 * s.camera_max_width / w0))
    return w0, h0


def camera_work_image(img: NDArray[np.uint8], s: ViewSettings) -> NDArray[np.uint8]:
    """A raw camera frame as its pane shows it at the working size (shrunk, enhanced)."""
    out = shrink(img, work_size((img.shape[1], img.shape[0]), s))
    return enhance(out, s.camera_params()) if s.enhance_camera else out


def _scaled_params(s: ViewSettings, ratio: float) -> EnhanceParams:
    """The camera enhancement for an image ``ratio`` times the working width."""
    p = s.camera_params()
    if ratio >= 1.0:
        return p
    return _camera_params_scaled(p, round(ratio, 4))


@functools.lru_cache(maxsize=16)
def _camera_params_scaled(p: EnhanceParams, ratio: float) -> EnhanceParams:
    return p.replace(unsharp_sigma=p.unsharp_sigma * ratio, denoise_sigma=p.denoise_sigma * ratio)


def _snap(box: tuple[int, int] | None) -> tuple[int, int] | None:
    if box is None:
        return None
    s = DISPLAY_STEP_PX
    return tuple(max(s, -(-int(v) // s) * s) for v in box)  # type: ignore[return-value]


#: Rings and labels, light blue over a black outline.
_OVERLAY_STYLE: dict[str, Any] = {"color": (170, 220, 255), "label_outline": (0, 0, 0)}
#: OpenCV font scale of the ring and bearing labels in the fan image. The fans are drawn
#: at the size they are shown, so this is also their size on screen (~13 px tall).
LABEL_FONT_SCALE = 0.55


def _overlay(image: NDArray[np.uint8], geom: fanmod.FanGeometry, s: ViewSettings) -> None:
    """Rings and bearing lines with labels of :data:`LABEL_FONT_SCALE` at any fan size."""
    # draw_overlay's font is max(0.35, h / 1800) * label_scale
    scale = LABEL_FONT_SCALE / max(0.35, geom.shape[0] / 1800)
    fanmod.draw_overlay(image, geom, rings=s.rings, bearing_lines=s.bearing_lines,
                        label_scale=min(20.0, scale), **_OVERLAY_STYLE)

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


#: :func:`range_normalize`: intensities this fraction of their range's background level
#: are black, and echoes this many times the background are white (the background shows
#: at ~1/4 of full scale: its texture visible, echoes 2-3x above it bright).
RANGE_NORM_BLACK = 0.3
RANGE_NORM_WHITE = 3.0


def range_normalize(data: NDArray[np.uint8], *, black: float = RANGE_NORM_BLACK,
                    white: float = RANGE_NORM_WHITE) -> NDArray[np.uint8]:
    """Polar uint8 sonar data ``(n_ranges, n_beams)`` normalised per range, for display.

    The background level of each range is the median over the beams (every 8th beam,
    every 2nd range, smoothed over 1/40 of the range bins, at least a quarter of the
    median level so the empty water near the sonar stays dark); the display is
    ``(I / level - black) / (white - black)`` clipped to [0, 1]. The time-varied gain
    makes receiver noise grow with range until it fills the far half of the fan;
    divided by its own level every range shows as the same dark background, and
    echoes stand out by their ratio to it (a "gain assist" / range-normalised display,
    as in Oculus ViewPoint and sidescan viewers). ~2.5 ms for 1500 x 768.

    References
    ----------
    .. [1] Blueprint Subsea, "Oculus ViewPoint" manual (Gain Assist).
    .. [2] P. Blondel, "The Handbook of Sidescan Sonar", Springer 2009 (range
       normalisation of the displayed intensity).
    """
    if data.ndim != 2 or data.dtype != np.uint8:
        raise ValueError(f"range_normalize needs 2-D uint8 polar data, got {data.dtype} "
                         f"{data.shape}")
    if not 0 <= black < white:
        raise ValueError(f"need 0 <= black < white, got black={black!r}, white={white!r}")
    sub = data[::2, ::8]
    level = np.median(sub, axis=1).astype(np.float32).reshape(-1, 1)
    k = max(3, sub.shape[0] // 40)
    level = np.asarray(cv2.blur(level, (1, k)), dtype=np.float32).ravel()
    level = np.repeat(level, 2)[: data.shape[0]]
    level = np.maximum(level, max(1.0, 0.25 * float(np.median(level))))
    scale = (255.0 / ((white - black) * level)).astype(np.float32)
    out = data * scale[:, None]
    out -= np.float32(black * 255.0 / (white - black))
    np.maximum(out, 0, out=out)
    return np.asarray(cv2.convertScaleAbs(out), dtype=np.uint8)


def sonar_display_frame(frame: SonarFrame, s: ViewSettings) -> SonarFrame:
    """The ping as displayed: cut to the range, enhanced if asked, in uint8, scaled per
    range (``sonar_auto_gain``), with gain and contrast."""
    f = frame
    if s.range_m < f.range_max_m:
        n = int(np.searchsorted(f.ranges_m, s.range_m, side="right"))
        if n >= 2:
            f = f.replace(intensity=f.intensity[:n], ranges_m=f.ranges_m[:n])
    if s.enhance_sonar:
        f = enhance_sonar(f, params=s.sonar_params())
    data = f.intensity
    if data.dtype != np.uint8:
        lo, hi = fanmod.display_range(data)
        data = fanmod.to_uint8(data, vmin=lo, vmax=hi)
    if s.sonar_auto_gain == "range" and data.ndim == 2 and data.shape[0] >= 4:
        data = range_normalize(np.ascontiguousarray(data))
    if s.gain_db != 0.0 or s.contrast != 1.0:
        data = cv2.LUT(np.ascontiguousarray(data), _gain_lut(s.gain_db, s.contrast))
    return f.replace(intensity=np.ascontiguousarray(data))


def render_panes(fs: Any, s: ViewSettings, *, fan_height: int,
                 stereo: StereoPlaneFitter | None = None,
                 panes: Any = None,
                 display: dict[str, tuple[int, int] | None] | None = None,
                 executor: Executor | None = None) -> PaneImages:
    """Render the panes of frame set ``fs`` under settings ``s``.

    Parameters
    ----------
    fs : FrameSet
        The sensor data.
    s : ViewSettings
        The display controls.
    fan_height : int
        Tallest fan image in pixels (also capped by ``s.fan_max_height``).
    stereo : StereoPlaneFitter, optional
        Fits the scene plane of the ``"stereo"`` fusion method; without it (or while it
        has no plane) the fused pane uses the centre plane and says why in ``notes``.
    panes : iterable of str, optional
        The panes to deliver (default all); work only the others need is still done
        (the fused pane needs its camera and the fan), nothing else.
    display : dict of pane to (w, h) or None, optional
        The box each pane is shown in, in device pixels (None or absent: no limit).
        Camera panes are enhanced at their working size (``camera_max_width``) and then
        shrunk to the box; the sonar and fused fans are drawn at the box size (rounded up
        to :data:`DISPLAY_STEP_PX`), so what is sent is what the browser shows, at the
        browser's own pixel count.
    executor : concurrent.futures.Executor, optional
        Runs the cameras and the sonar chain at once (2 workers are enough: the calling
        thread takes one camera); without it, one after the other. On the 2-core
        machine this measured no faster (19.7 vs 18.9 ms median for 467x347 panes): the
        enhancements already split their rows over two threads.

    Missing sensors give no image for their pane (the page shows "no signal").
    ``timings`` of the result: ms of ``camera_resize``, ``camera_enhance``,
    ``sonar_prepare`` (range cut, enhancement, gain), ``fan`` (warp, colormap, outside),
    ``overlay``, ``fusion``, ``display_resize`` (summed over the threads: with an
    ``executor`` they overlap).
    """
    want = set(PANES if panes is None else panes)
    display = display or {}
    images: dict[str, NDArray[np.uint8]] = {}
    work: dict[str, NDArray[np.uint8]] = {}
    errors: dict[str, str] = {}
    notes: dict[str, str] = {}
    tm = dict.fromkeys(("camera_resize", "camera_enhance", "sonar_prepare", "fan", "overlay",
                        "fusion", "display_resize"), 0.0)
    clock = time.perf_counter

    def lap(t_m: dict[str, float], key: str, t0: float) -> float:
        t1 = clock()
        t_m[key] = t_m.get(key, 0.0) + (t1 - t0) * 1e3
        return t1

    full_size: dict[str, tuple[int, int]] = {}
    fan_wanted = bool(want & {"sonar", "fused"})

    def camera_job(name: str, img: NDArray[np.uint8]) -> tuple[Any, ...]:
        """(name, shown image or None, working-size image or None, for fusion, timings)"""
        t_m: dict[str, float] = {}
        h0, w0 = img.shape[:2]
        for_fusion = "fused" in want and name == s.fusion_camera
        wsize = work_size((w0, h0), s)
        # the boxes this image is shown in (the camera pane, the fused pane's camera)
        boxes = [display.get(p) for p in (name, "fused") if p in want
                 and (p == name or for_fusion)]
        size = wsize
        if s.enhance_at_display and boxes and all(b is not None for b in boxes):
            box = _snap((max(b[0] for b in boxes if b), max(b[1] for b in boxes if b)))
            size = fit_size(wsize, box)
        t0 = clock()
        img = shrink(img, size)
        t0 = lap(t_m, "camera_resize", t0)
        if s.enhance_camera:
            img = enhance(img, _scaled_params(s, size[0] / wsize[0]))
        t0 = lap(t_m, "camera_enhance", t0)
        shown = None
        if name in want:
            shown = shrink(img, fit_size((img.shape[1], img.shape[0]), _snap(display.get(name))))
            lap(t_m, "display_resize", t0)
        return name, shown, img if size == wsize else None, img, t_m

    def sonar_job() -> tuple[Any, ...]:
        """(display frame, fan geometry, fan RGB with overlay, fan RGB without, timings)"""
        t_m: dict[str, float] = {}
        t0 = clock()
        disp = sonar_display_frame(fs.sonar, s)
        t0 = lap(t_m, "sonar_prepare", t0)
        height = fan_height
        fan_boxes = [b for p in ("sonar", "fused") if p in want
                     and (b := _snap(display.get(p))) is not None]
        width = None
        if fan_boxes and len(fan_boxes) == len(want & {"sonar", "fused"}):
            # the size it is shown at (the polar data has ~1500 range bins to fill it)
            height = min(MAX_FAN_PX, max(b[1] for b in fan_boxes))
            width = min(MAX_FAN_PX, max(b[0] for b in fan_boxes))
        if s.fan_max_height > 0:
            height = min(height, s.fan_max_height)
        g = fanmod.fan_geometry(disp.bearings_rad, disp.ranges_m, height=height, width=width)
        rgb = fanmod.colorize(g.warp(disp.intensity), s.colormap)
        g.set_outside(rgb, (12, 16, 22))
        base = rgb.copy() if (s.rings or s.bearing_lines) and "fused" in want else rgb
        t0 = lap(t_m, "fan", t0)
        if s.rings or s.bearing_lines:
            _overlay(rgb, g, s)
        lap(t_m, "overlay", t0)
        return disp, g, rgb, base, t_m

    jobs: list[tuple[str, NDArray[np.uint8]]] = []
    for name in ("camera1", "camera2"):
        img = fs.images.get(name)
        if img is None:
            continue
        full_size[name] = (img.shape[1], img.shape[0])
        if name in want or ("fused" in want and name == s.fusion_camera):
            jobs.append((name, img))
    do_sonar = fs.sonar is not None and fan_wanted
    if executor is not None and len(jobs) + do_sonar > 1:
        # the cameras and the sonar on threads at once (OpenCV releases the GIL)
        son_f = executor.submit(sonar_job) if do_sonar else None
        cam_f = [executor.submit(camera_job, n, i) for n, i in jobs[1:]]
        cam_r = [camera_job(*jobs[0])] if jobs else []
        cam_r += [f.result() for f in cam_f]
        son_r = None if son_f is None else son_f.result()
    else:
        cam_r = [camera_job(n, i) for n, i in jobs]
        son_r = sonar_job() if do_sonar else None
    for name, shown, at_work, for_fused, t_m in cam_r:
        if shown is not None:
            images[name] = shown
        if at_work is not None:
            work[name] = at_work
        work["_fusion_" + name] = for_fused
        for k, v in t_m.items():
            tm[k] += v
    geom = None
    polar = None
    if son_r is not None:
        disp, geom, rgb, base, t_m = son_r
        polar = disp.intensity
        for k, v in t_m.items():
            tm[k] += v
        if "sonar" in want:
            images["sonar"] = rgb
        if "fused" in want:
            _render_fused(fs, s, geom, base, disp, work, full_size, images, errors, notes,
                          stereo, tm, display)
    for k in [k for k in work if k.startswith("_fusion_")]:
        del work[k]
    return PaneImages(images, geom, polar, errors, notes, work, tm)


def _render_fused(fs: Any, s: ViewSettings, geom: fanmod.FanGeometry,
                  base: NDArray[np.uint8], disp: SonarFrame,
                  work: dict[str, NDArray[np.uint8]], full_size: dict[str, tuple[int, int]],
                  images: dict[str, NDArray[np.uint8]], errors: dict[str, str],
                  notes: dict[str, str], stereo: StereoPlaneFitter | None,
                  tm: dict[str, float], display: dict[str, tuple[int, int] | None]) -> None:
    """The fused pane (into ``images["fused"]``, or why not into ``errors``)."""
    t0 = time.perf_counter()
    cam = work.pop("_fusion_" + s.fusion_camera, None)
    calib = fs.calibration if fs.calibration is not None else fs.rig
    if (cam is not None and cam.shape[1::-1] != full_size[s.fusion_camera]
            and not isinstance(calib, Rig)):
        # a calibration file is for the calibrated (full) camera size; the simulated
        # rig's exact calibration is made for any size (fusion_view.camera_calibration)
        cam = np.asarray(cv2.resize(cam, full_size[s.fusion_camera],
                                    interpolation=cv2.INTER_LINEAR), dtype=np.uint8)
    if cam is None:
        errors["fused"] = f"no image from {s.fusion_camera}"
    elif calib is None:
        errors["fused"] = "no calibration: give the rig a calibration file"
    else:
        try:
            plane = None
            method = s.fusion_method
            if method == "stereo":  # raw frames: what the calibration is for
                try:
                    if stereo is None:
                        raise FusionError("no stereo fitter")
                    plane = stereo.plane(fs.images, calib, now=time.monotonic())
                    notes["fused"] = (f"stereo plane {plane.offset_m:.2f} m")
                except FusionError as exc:  # no plane (yet): the centre plane meanwhile
                    method = "plane"
                    notes["fused"] = f"centre plane ({exc})"
            if s.fusion_view == "fan":
                fused = fuse_on_fan(cam, base, geom, calib, s.fusion_camera,
                                    method=method, mode=s.fusion_mode,
                                    opacity=s.opacity, plane=plane)
                if s.rings or s.bearing_lines:
                    _overlay(fused, geom, s)
            else:
                fused = fuse_on_camera(cam, disp, calib, s.fusion_camera,
                                       colormap="turbo", method=method,
                                       opacity=s.opacity, plane=plane)
                t1 = time.perf_counter()
                tm["fusion"] += (t1 - t0) * 1e3
                t0 = t1
                fused = shrink(fused, fit_size((fused.shape[1], fused.shape[0]),
                                               _snap(display.get("fused"))))
                tm["display_resize"] += (time.perf_counter() - t0) * 1e3
                t0 = time.perf_counter()
            images["fused"] = fused
        except Exception as exc:  # one pane failing must not stop the others
            errors["fused"] = f"fusion failed: {type(exc).__name__}: {exc}"
    tm["fusion"] += (time.perf_counter() - t0) * 1e3
