"""One object that fuses whole rig frames: every camera into the sonar fan.

:class:`Fuser` checks the inputs against the calibration (the rig, the camera names and
image sizes, the sonar's beam table), keeps the fan geometry of the first sonar frame
and refuses a frame whose geometry changed, chooses the elevation by the configured
method and draws each camera into the fan (the first camera of ``cameras`` wins where
two see the same pixel).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sonoptic.calibration.model import RigCalibration
from sonoptic.fusion.geometry import FusionError, ScenePlane
from sonoptic.fusion.maps import METHODS, FusionMaps, fuse_into_fan, fusion_maps
from sonoptic.fusion.stereo import PlaneFit, stereo_plane
from sonoptic.sonar.fan import FanGeometry, fan_geometry, render
from sonoptic.sonar.frame import SonarFrame

__all__ = ["FusedFrame", "Fuser", "check_sonar_geometry"]


@dataclass
class FusedFrame:
    """Result of :meth:`Fuser.fuse`: the fused fan image and how it was made."""

    image: NDArray[np.uint8]
    sonar: NDArray[np.uint8]
    maps: dict[str, FusionMaps]
    plane: ScenePlane | None = None
    plane_fit: PlaneFit | None = None
    notes: list[str] = field(default_factory=list)


def _same_plane(a: ScenePlane, b: ScenePlane, *, offset_m: float = 0.003,
                angle_deg: float = 0.15) -> bool:
    """Planes closer than ``offset_m`` and ``angle_deg`` (maps would not change visibly)."""
    cos = float(a.normal @ b.normal)
    return (abs(a.offset_m - b.offset_m) <= offset_m
            and math.degrees(math.acos(min(1.0, cos))) <= angle_deg)


def check_sonar_geometry(calibration: RigCalibration, frame: SonarFrame, *,
                         source: str = "sonar frame") -> None:
    """Raise :class:`FusionError` when ``frame``'s beams do not match the calibrated sonar."""
    son = calibration.sonar
    b = np.asarray(frame.bearings_rad)
    if son.n_beams is not None and b.size != son.n_beams:
        raise FusionError(f"{source}: {b.size} beams, but the calibration of rig "
                          f"{calibration.rig_name!r} is for a sonar with {son.n_beams} beams "
                          "(another sonar, or its geometry changed)")
    if son.fov_rad is not None and b.size > 1:
        fov = float(abs(b[-1] - b[0]))
        if abs(fov - son.fov_rad) > max(math.radians(0.5), 0.01 * son.fov_rad):
            raise FusionError(f"{source}: field of view {math.degrees(fov):.2f} deg, but the "
                              f"calibration of rig {calibration.rig_name!r} is for "
                              f"{math.degrees(son.fov_rad):.2f} deg")
    ap = frame.vertical_aperture_rad
    if ap is not None and abs(ap - son.vertical_aperture_rad) > math.radians(0.5):
        raise FusionError(f"{source}: vertical aperture {math.degrees(ap):.2f} deg, the "
                          f"calibration says {math.degrees(son.vertical_aperture_rad):.2f} deg")


class Fuser:
    """Fuse camera frames into sonar fan images with one calibration.

    Parameters
    ----------
    calibration : RigCalibration
    method : {"stereo", "plane", "arc", "article"}
        Elevation choice (:mod:`sonoptic.fusion.maps`).
    cameras : sequence of str, optional
        Cameras to draw, highest priority first (default: every camera of the calibration).
    plane : ScenePlane, optional
        The scene plane for ``"plane"`` (sonar frame).
    view : str, optional
        Calibration view whose homography ``"article"`` uses (default: the first).
    fan_height, fan_width : int, optional
        Fan image size (default 1000 px tall).
    opacity, mode : see :func:`~sonoptic.fusion.maps.fuse_into_fan`
    colormap : str
        Colormap of the sonar underneath.
    n_arc : int
        Elevation samples of ``"arc"``.
    stereo_scale : float, optional
        Matching resolution of ``"stereo"`` relative to the images (default: matching at
        about 960 px wide, i.e. 0.5 for 1080p, 1 for images up to 960 px).
    stereo_every : int
        Refit the stereo plane every this many frames (1: every frame); in between the
        last plane and its cached maps are used, so a video runs at remap speed.
    """

    def __init__(self, calibration: RigCalibration, *, method: str = "stereo",
                 cameras: Sequence[str] | None = None, plane: ScenePlane | None = None,
                 view: str | None = None, fan_height: int | None = 1000,
                 fan_width: int | None = None, opacity: float = 0.6, mode: str = "blend",
                 colormap: str = "gray", n_arc: int = 16, stereo_scale: float | None = None,
                 stereo_every: int = 1) -> None:
        if int(stereo_every) < 1:
            raise FusionError(f"stereo_every: expected >= 1, got {stereo_every!r}")
        self.stereo_every = int(stereo_every)
        self._count = 0
        self._last_fit: PlaneFit | None = None
        if method not in METHODS:
            raise FusionError(f"method: expected one of {list(METHODS)}, got {method!r}")
        self.calibration = calibration
        self.method = method
        names = list(calibration.cameras) if cameras is None else list(cameras)
        for n in names:
            calibration.camera(n)  # names the cameras there are
        if not names:
            raise FusionError(f"the calibration of rig {calibration.rig_name!r} has no camera")
        if method == "stereo" and len(calibration.cameras) < 2:
            raise FusionError(f"method 'stereo' needs two cameras; the calibration of rig "
                              f"{calibration.rig_name!r} has {sorted(calibration.cameras)}")
        if method == "plane" and plane is None:
            raise FusionError("method 'plane' needs a scene plane (--plane NX,NY,NZ,D)")
        self.cameras = names
        self.plane = plane
        self.view = view
        self.fan_height, self.fan_width = fan_height, fan_width
        self.opacity, self.mode, self.colormap = opacity, mode, colormap
        self.n_arc, self.stereo_scale = n_arc, stereo_scale
        self.geometry: FanGeometry | None = None
        self._last_plane: ScenePlane | None = None
        if method == "article":
            for n in names:
                self.homography(n)

    @property
    def half_aperture_rad(self) -> float:
        return self.calibration.sonar.vertical_aperture_rad / 2

    def homography(self, camera: str) -> NDArray[np.float64]:
        """The Eq. 8 homography ``"article"`` uses for ``camera``."""
        hs = self.calibration.camera(camera).plane_homographies
        if not hs:
            raise FusionError(f"method 'article': camera {camera!r} of rig "
                              f"{self.calibration.rig_name!r} has no plane homographies "
                              "(calibrate with the article's method)")
        key = self.view if self.view is not None else next(iter(hs))
        if key not in hs:
            raise FusionError(f"method 'article': camera {camera!r} has no view {key!r}; "
                              f"views: {list(hs)[:8]}{' ...' if len(hs) > 8 else ''}")
        return np.asarray(hs[key], dtype=np.float64)

    def _geometry(self, frame: SonarFrame) -> FanGeometry:
        geo = fan_geometry(frame.bearings_rad, frame.ranges_m, height=self.fan_height,
                           width=self.fan_width)
        if self.geometry is None:
            self.geometry = geo
        elif geo is not self.geometry:
            raise FusionError(
                f"the sonar geometry changed: {frame.n_beams} beams x {frame.n_ranges} bins, "
                f"{frame.range_min_m:.2f}-{frame.range_max_m:.2f} m, where the first frame had "
                f"{self.geometry.bearings_rad.size} x {self.geometry.ranges_m.size}, "
                f"{self.geometry.ranges_m[0]:.2f}-{self.geometry.ranges_m[-1]:.2f} m")
        return geo

    def check(self, images: Mapping[str, NDArray[Any]], frame: SonarFrame) -> None:
        """Validate one rig frame against the calibration (raises :class:`FusionError`)."""
        check_sonar_geometry(self.calibration, frame)
        need = set(self.cameras) | (set(list(self.calibration.cameras)[:2])
                                    if self.method == "stereo" else set())
        for n in sorted(need):
            if n not in images:
                raise FusionError(f"no image of camera {n!r} (have {sorted(images)})")
            w, h = self.calibration.camera(n).intrinsics.image_size
            img = np.asarray(images[n])
            if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
                raise FusionError(f"camera {n!r}: expected an RGB uint8 image, got "
                                  f"{img.dtype} {img.shape}")
            if img.shape[:2] != (h, w):
                raise FusionError(f"camera {n!r}: the image is {img.shape[1]}x{img.shape[0]} "
                                  f"px but rig {self.calibration.rig_name!r} was calibrated "
                                  f"at {w}x{h} px")

    def maps_for(self, camera: str, geometry: FanGeometry,
                 plane: ScenePlane | None = None) -> FusionMaps:
        """The (cached) maps of ``camera`` for the current method."""
        cal = self.calibration.camera(camera)
        common: dict[str, Any] = {"half_aperture_rad": self.half_aperture_rad,
                                  "bearing_model": self.calibration.sonar.bearing_model}
        if self.method == "article":
            return fusion_maps(geometry, cal, method="article",
                               homography=self.homography(camera), **common)
        if self.method == "arc":
            return fusion_maps(geometry, cal, method="arc", n_arc=self.n_arc, **common)
        pl = plane if plane is not None else self.plane
        return fusion_maps(geometry, cal, method=self.method, plane=pl, **common)

    def fit_stereo(self, images: Mapping[str, NDArray[np.uint8]],
                   frame: SonarFrame) -> PlaneFit:
        """The stereo plane of a rig frame (the first two calibrated cameras)."""
        c1, c2 = list(self.calibration.cameras)[:2]
        width = self.calibration.camera(c1).intrinsics.width
        scale = self.stereo_scale if self.stereo_scale is not None else min(1.0, 960 / width)
        return stereo_plane(images[c1], images[c2], self.calibration.camera(c1),
                            self.calibration.camera(c2), half_aperture_rad=self.half_aperture_rad,
                            min_range_m=float(frame.ranges_m[0]),
                            max_range_m=float(frame.ranges_m[-1]), scale=scale)

    def fuse(self, images: Mapping[str, NDArray[np.uint8]], frame: SonarFrame, *,
             sonar_fan: NDArray[np.uint8] | None = None) -> FusedFrame:
        """Fuse one rig frame.

        Parameters
        ----------
        images : mapping camera name -> RGB uint8 image
        frame : SonarFrame
            The (enhanced, if wanted) sonar ping taken with the images.
        sonar_fan : ndarray, optional
            The fan picture to draw on (default: :func:`~sonoptic.sonar.fan.render` of
            ``frame`` with the fuser's colormap).
        """
        self.check(images, frame)
        geo = self._geometry(frame)
        if sonar_fan is None:
            sonar_fan = render(frame, height=self.fan_height, width=self.fan_width,
                               colormap=self.colormap)
        fit = None
        plane = self.plane
        notes: list[str] = []
        if self.method == "stereo" and (self._last_plane is not None
                                        and self._count % self.stereo_every != 0):
            plane, fit = self._last_plane, self._last_fit
        elif self.method == "stereo":
            try:
                fit = self.fit_stereo(images, frame)
                plane = fit.plane
                last = self._last_plane
                if last is not None and _same_plane(last, plane):
                    plane = last  # unchanged scene: keep the cached maps
                self._last_plane, self._last_fit = plane, fit
            except FusionError as exc:
                if self._last_plane is None:
                    raise
                plane = self._last_plane
                notes.append(f"stereo failed ({exc}); the previous frame's plane is used")
        self._count += 1
        out = sonar_fan.copy() if sonar_fan.ndim == 3 else np.repeat(sonar_fan[..., None], 3, 2)
        maps: dict[str, FusionMaps] = {}
        for name in reversed(self.cameras):
            m = self.maps_for(name, geo, plane)
            maps[name] = m
            fuse_into_fan(np.asarray(images[name]), sonar_fan, m, opacity=self.opacity,
                          mode=self.mode, out=out)  # type: ignore[arg-type]
        return FusedFrame(out, sonar_fan, dict(reversed(list(maps.items()))), plane, fit, notes)
