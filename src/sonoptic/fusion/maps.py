"""Optical -> sonar fusion maps: which camera pixel every fan pixel takes its colour from.

:func:`fusion_maps` builds (and caches, per fan geometry + camera calibration + method)
the sampling maps of one camera into one fan image, so that fusing a live frame is one
``cv2.remap`` of the camera image into the fan's covered box plus a masked blend
(:func:`fuse_into_fan`). Methods of choosing the lost elevation:

``"plane"``
    The arc of each fan pixel is cut with a known scene plane (:class:`ScenePlane`).
``"article"``
    The article's Eq. 8: the plane homography of one calibration view maps fan
    Cartesian ``(x, y)`` straight to a camera pixel (no elevation at all, so it holds
    only on that view's target plane).
``"arc"``
    The colour is the average along the whole elevation arc, weighted by the vertical
    beam pattern (``n_arc`` samples; one remap per sample).
``"stereo"``
    The plane is fitted to the stereo depth of two cameras
    (:mod:`sonoptic.fusion.stereo`) frame by frame, then used as ``"plane"``.

Fan pixels no camera sees keep the sonar image as it is.

References
----------
.. [1] "Underwater Optical-Sonar Image Fusion Systems", Sensors 22, 2022, §2.3 (Eq. 8), §3.
"""

from __future__ import annotations

import hashlib
import math
import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, Literal

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from sonoptic.calibration.model import CameraCalibration
from sonoptic.fusion.geometry import (
    FusionError,
    ScenePlane,
    arc_points,
    plane_elevation,
    project_to_camera,
)
from sonoptic.sonar.fan import FanGeometry

__all__ = [
    "METHODS",
    "FusionMaps",
    "camera_in_fan",
    "clear_fusion_cache",
    "fuse_into_fan",
    "fusion_maps",
    "vertical_pattern",
]

Method = Literal["plane", "article", "arc", "stereo"]
#: The elevation choices (see the module notes).
METHODS: tuple[str, ...] = ("stereo", "plane", "arc", "article")
Mode = Literal["blend", "modulate"]

F32 = NDArray[np.float32]


def vertical_pattern(elevation_rad: ArrayLike, half_aperture_rad: float) -> NDArray[np.float64]:
    """Relative vertical beam power: 1 on axis, -3 dB (0.5) at the aperture's edges."""
    e = np.asarray(elevation_rad, dtype=np.float64)
    return np.where(np.abs(e) <= half_aperture_rad, np.exp2(-(e / half_aperture_rad) ** 2), 0.0)


@dataclass(eq=False)
class _Layer:
    """One remap of the camera into the ROI: maps, its weight, where it is valid."""

    map1: NDArray[np.int16]
    map2: NDArray[np.uint16]
    weight: F32 | None  # per-pixel weight (arc method), None = 1
    nearest: NDArray[np.int16]  # nearest-pixel map (masks)


@dataclass(eq=False)
class FusionMaps:
    """Cached sampling of one camera into one fan image (build with :func:`fusion_maps`).

    Attributes
    ----------
    geometry : FanGeometry
        The fan image the maps fill.
    camera : str
        Camera name.
    method : str
        One of :data:`METHODS` (``"stereo"`` maps are ``"plane"`` maps of a fitted plane).
    roi : (row0, row1, col0, col1)
        Box of the fan image holding every covered pixel.
    valid : ndarray (row1-row0, col1-col0) uint8
        255 where the camera sees the fan pixel's point, else 0.
    map_u, map_v : ndarray float32, ROI-shaped
        Camera pixel of each covered fan pixel (NaN elsewhere; the arc method keeps the
        centre-elevation sample).
    elevation_rad : ndarray float32, ROI-shaped
        The chosen elevation (NaN where none / the article method).
    image_size : (width, height)
        The camera image size the maps expect.
    """

    geometry: FanGeometry
    camera: str
    method: str
    roi: tuple[int, int, int, int]
    valid: NDArray[np.uint8]
    map_u: F32
    map_v: F32
    elevation_rad: F32
    image_size: tuple[int, int]
    layers: list[_Layer] = field(default_factory=list, repr=False)
    inv_weight: F32 | None = field(default=None, repr=False)
    plane: ScenePlane | None = None

    @property
    def coverage(self) -> float:
        """Fraction of the fan's pixels the camera colours."""
        return float(np.count_nonzero(self.valid)) / max(1, int(self.geometry.mask.sum()))

    def full_valid(self) -> NDArray[np.bool_]:
        """Boolean mask of covered pixels over the whole fan image."""
        out = np.zeros(self.geometry.shape, dtype=bool)
        r0, r1, c0, c1 = self.roi
        out[r0:r1, c0:c1] = self.valid > 0
        return out

    def sample_mask(self, camera_mask: NDArray[np.bool_]) -> NDArray[np.bool_]:
        """A camera-image boolean mask carried into the fan (nearest pixel), whole fan shape.

        For the ``"arc"`` method a fan pixel is set when *any* of its arc samples falls
        on the mask (its colour is then partly that region's).
        """
        m = np.asarray(camera_mask, dtype=bool)
        w, h = self.image_size
        if m.shape != (h, w):
            raise FusionError(f"camera mask shape {m.shape} does not match the calibrated "
                              f"image size {w}x{h} of {self.camera!r}")
        m8 = m.astype(np.uint8)
        r0, r1, c0, c1 = self.roi
        out = np.zeros(self.geometry.shape, dtype=bool)
        hit = np.zeros((r1 - r0, c1 - c0), dtype=bool)
        for layer in self.layers:
            s = cv2.remap(m8, layer.nearest, None, cv2.INTER_NEAREST,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            hit |= np.asarray(s) > 0
        out[r0:r1, c0:c1] = hit & (self.valid > 0)
        return out


def _nearest_map(u: F32, v: F32) -> NDArray[np.int16]:
    m1, _ = cv2.convertMaps(u, v, cv2.CV_16SC2, nninterpolation=True)
    return np.asarray(m1, dtype=np.int16)


def _layer(u: F32, v: F32, weight: F32 | None) -> _Layer:
    m1, m2 = cv2.convertMaps(u, v, cv2.CV_16SC2)
    return _Layer(np.asarray(m1, dtype=np.int16), np.asarray(m2, dtype=np.uint16), weight,
                  _nearest_map(u, v))


_POLAR: OrderedDict[int, tuple[FanGeometry, NDArray[np.intp], NDArray[np.float64],
                               NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]
             ] = OrderedDict()


def _fan_polar(geometry: FanGeometry) -> tuple[NDArray[np.intp], NDArray[np.float64],
                                               NDArray[np.float64], NDArray[np.float64],
                                               NDArray[np.float64]]:
    """Flat indices of the fan's inside pixels and their x, y, bearing, range (cached)."""
    with _LOCK:
        hit = _POLAR.get(id(geometry))
        if hit is not None and hit[0] is geometry:
            return hit[1:]
    h, w = geometry.shape
    idx = np.flatnonzero(geometry.mask)
    vv, uu = np.divmod(idx, w)
    x, y = geometry.pixel_to_xy(uu, vv)
    b = np.arctan2(x, y)
    r = np.hypot(x, y)
    with _LOCK:
        _POLAR[id(geometry)] = (geometry, idx, x, y, b, r)
        while len(_POLAR) > 4:
            _POLAR.popitem(last=False)
    return idx, x, y, b, r


def _crop(valid: NDArray[np.bool_]) -> tuple[int, int, int, int]:
    rows = np.flatnonzero(valid.any(axis=1))
    cols = np.flatnonzero(valid.any(axis=0))
    if rows.size == 0:
        return 0, 0, 0, 0
    return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1


def _build(geometry: FanGeometry, camera: CameraCalibration, method: str, *,
           plane: ScenePlane | None, homography: NDArray[np.float64] | None,
           half_aperture_rad: float, bearing_model: str, n_arc: int) -> FusionMaps:
    idx, x, y, b, r = _fan_polar(geometry)
    w, h = camera.intrinsics.image_size
    # per sample: flat fan indices it covers, camera u, v there, and weight (or None)
    samples: list[tuple[NDArray[np.intp], NDArray[np.float64], NDArray[np.float64],
                        float | None]] = []
    elev_idx: NDArray[np.intp] = np.zeros(0, dtype=np.intp)
    elev_val: NDArray[np.float64] = np.zeros(0)
    if method in ("plane", "stereo"):
        if plane is None:
            raise FusionError(f"method {method!r} needs a scene plane")
        e, found = plane_elevation(b, r, plane, half_aperture_rad=half_aperture_rad,
                                   bearing_model=bearing_model)
        sel = np.flatnonzero(found)
        pts = arc_points(b[sel], r[sel], e[sel], bearing_model=bearing_model)
        uv, seen, _ = project_to_camera(pts, camera)
        sel, uv = sel[seen], uv[seen]
        samples.append((idx[sel], uv[:, 0], uv[:, 1], None))
        elev_idx, elev_val = idx[sel], e[sel]
    elif method == "article":
        if homography is None:
            raise FusionError("method 'article' needs a plane homography (pixel -> sonar x, y)")
        try:
            hinv = np.linalg.inv(homography)
        except np.linalg.LinAlgError:
            raise FusionError(f"the plane homography is singular: {homography.tolist()!r}"
                              ) from None
        q = np.stack([x, y, np.ones_like(x)], axis=-1) @ hinv.T
        with np.errstate(invalid="ignore", divide="ignore"):
            u, v = q[:, 0] / q[:, 2], q[:, 1] / q[:, 2]
        ok = (np.isfinite(u) & np.isfinite(v) & (u >= -0.5) & (u <= w - 0.5) & (v >= -0.5)
              & (v <= h - 0.5))
        samples.append((idx[ok], u[ok], v[ok], None))
    elif method == "arc":
        if n_arc < 2:
            raise FusionError(f"n_arc: expected >= 2 elevation samples, got {n_arc!r}")
        phis = np.linspace(-half_aperture_rad, half_aperture_rad, int(n_arc))
        wts = vertical_pattern(phis, half_aperture_rad * (1 + 1e-9))
        for phi, wt in zip(phis, wts, strict=True):
            pts = arc_points(b, r, np.full_like(b, phi), bearing_model=bearing_model)
            uv, seen, _ = project_to_camera(pts, camera)
            samples.append((idx[seen], uv[seen, 0], uv[seen, 1], float(wt)))
    else:
        raise FusionError(f"method: expected one of {list(METHODS)}, got {method!r}")
    gh, gw = geometry.shape
    ok_full = np.zeros(gh * gw, dtype=bool)
    for s_idx, _, _, _ in samples:
        ok_full[s_idx] = True
    ok2 = ok_full.reshape(gh, gw)
    r0, r1, c0, c1 = _crop(ok2)
    if r1 == r0:
        raise FusionError(f"{camera.name} sees no part of the fan with method {method!r}"
                          + (f" (plane {plane.normal.round(3).tolist()} . p = "
                             f"{plane.offset_m:.3f} m)" if plane is not None else "")
                          + ": nothing to colour")
    rh, rw = r1 - r0, c1 - c0

    def roi_flat(flat: NDArray[np.intp]) -> NDArray[np.intp]:
        rr, cc = np.divmod(flat, gw)
        return (rr - r0) * rw + (cc - c0)

    layers: list[_Layer] = []
    wsum = np.zeros(rh * rw, dtype=np.float64)
    centre: tuple[NDArray[np.float32], NDArray[np.float32]] | None = None
    for k, (s_idx, su, sv, wt) in enumerate(samples):
        loc = roi_flat(s_idx)
        uu = np.full(rh * rw, -10.0, dtype=np.float32)
        vv = np.full(rh * rw, -10.0, dtype=np.float32)
        uu[loc], vv[loc] = su, sv
        wk = None
        if wt is not None:
            wk_flat = np.zeros(rh * rw, dtype=np.float32)
            wk_flat[loc] = wt
            wsum += wk_flat
            wk = wk_flat.reshape(rh, rw)
        uu2, vv2 = uu.reshape(rh, rw), vv.reshape(rh, rw)
        layers.append(_layer(uu2, vv2, wk))
        if k == len(samples) // 2:
            centre = (np.where(uu2 > -10, uu2, np.nan).astype(np.float32),
                      np.where(vv2 > -10, vv2, np.nan).astype(np.float32))
    assert centre is not None
    elev = np.full(rh * rw, np.nan, dtype=np.float32)
    if elev_idx.size:
        elev[roi_flat(elev_idx)] = elev_val
    inv_w = None
    if method == "arc":
        inv_w = np.where(wsum > 0, 1.0 / np.maximum(wsum, 1e-12), 0.0).astype(
            np.float32).reshape(rh, rw)
    valid = (ok2[r0:r1, c0:c1].astype(np.uint8) * np.uint8(255))
    return FusionMaps(geometry, camera.name, method, (r0, r1, c0, c1), valid, centre[0],
                      centre[1], elev.reshape(rh, rw), (w, h), layers, inv_w, plane)


_CACHE: OrderedDict[tuple[Any, ...], FusionMaps] = OrderedDict()
_CACHE_SIZE = 12
_LOCK = threading.Lock()


def clear_fusion_cache() -> None:
    """Forget every cached fusion map."""
    with _LOCK:
        _CACHE.clear()


def _digest(*arrays: Any) -> str:
    h = hashlib.sha1()
    for a in arrays:
        h.update(np.ascontiguousarray(np.asarray(a, dtype=np.float64)).tobytes())
    return h.hexdigest()


def fusion_maps(
    geometry: FanGeometry,
    camera: CameraCalibration,
    *,
    method: str = "plane",
    plane: ScenePlane | None = None,
    homography: ArrayLike | None = None,
    half_aperture_rad: float = math.radians(10.0),
    bearing_model: str = "atan2",
    n_arc: int = 16,
) -> FusionMaps:
    """The (cached) maps of ``camera`` into the fan image ``geometry``.

    Parameters
    ----------
    geometry : FanGeometry
        From :func:`sonoptic.sonar.fan.fan_geometry` (the sonar frame's true tables).
    camera : CameraCalibration
        Intrinsics and camera -> sonar transform.
    method : {"plane", "stereo", "article", "arc"}
        Elevation choice (module notes); ``"stereo"`` needs the fitted ``plane``.
    plane : ScenePlane, optional
        Scene plane in the sonar frame (``"plane"``, ``"stereo"``).
    homography : (3, 3) array, optional
        Article Eq. 8 homography, camera pixel -> sonar ``(x, y)`` metres (``"article"``).
    half_aperture_rad : float
        Half the sonar's vertical aperture: elevations beyond it never echo.
    bearing_model : {"atan2", "asin"}
        How the sonar's bearings are defined.
    n_arc : int
        Elevation samples of the ``"arc"`` method.

    Returns
    -------
    FusionMaps
        Shared between calls with equal arguments; do not modify.

    References
    ----------
    .. [1] "Underwater Optical-Sonar Image Fusion Systems", Sensors 22, 2022, Eq. 8.
    """
    if not 0 < half_aperture_rad < math.pi / 2:
        raise FusionError(f"half_aperture_rad: expected within (0, pi/2), "
                          f"got {half_aperture_rad!r}")
    ext = camera.camera_to_sonar
    intr = camera.intrinsics
    key = (id(geometry), geometry.shape, _digest(geometry.bearings_rad, geometry.ranges_m),
           camera.name, _digest(intr.camera_matrix, intr.dist_coeffs, ext.rotation,
                                ext.translation_m), intr.image_size, method,
           None if plane is None else plane.key(),
           None if homography is None else _digest(homography),
           round(half_aperture_rad, 9), bearing_model, int(n_arc) if method == "arc" else 0)
    with _LOCK:
        maps = _CACHE.get(key)
        if maps is not None and maps.geometry is geometry:
            _CACHE.move_to_end(key)
            return maps
    hm = None if homography is None else np.asarray(homography, dtype=np.float64)
    maps = _build(geometry, camera, method, plane=plane, homography=hm,
                  half_aperture_rad=half_aperture_rad, bearing_model=bearing_model,
                  n_arc=n_arc)
    with _LOCK:
        _CACHE[key] = maps
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    return maps


def _check_camera_image(image: NDArray[Any], maps: FusionMaps) -> NDArray[np.uint8]:
    img = np.asarray(image)
    w, h = maps.image_size
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise FusionError(f"camera image of {maps.camera!r}: expected RGB uint8 (H, W, 3), got "
                          f"{img.dtype} {img.shape}")
    if img.shape[:2] != (h, w):
        raise FusionError(f"camera image of {maps.camera!r} is {img.shape[1]}x{img.shape[0]} "
                          f"px but the calibration is for {w}x{h} px")
    return img


def camera_in_fan(camera_image: NDArray[np.uint8], maps: FusionMaps) -> NDArray[np.uint8]:
    """The camera's colours resampled into the ROI of the fan (0 where not covered)."""
    img = _check_camera_image(camera_image, maps)
    r0, r1, c0, c1 = maps.roi
    if len(maps.layers) == 1:
        lay = maps.layers[0]
        return np.asarray(cv2.remap(img, lay.map1, lay.map2, cv2.INTER_LINEAR,
                                    borderMode=cv2.BORDER_CONSTANT, borderValue=0),
                          dtype=np.uint8)
    acc = np.zeros((r1 - r0, c1 - c0, 3), dtype=np.float32)
    for lay in maps.layers:
        s = cv2.remap(img, lay.map1, lay.map2, cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        assert lay.weight is not None
        acc += np.asarray(s, dtype=np.float32) * lay.weight[..., None]
    assert maps.inv_weight is not None
    acc *= maps.inv_weight[..., None]
    return np.clip(acc + 0.5, 0, 255).astype(np.uint8)


def fuse_into_fan(
    camera_image: NDArray[np.uint8],
    sonar_fan: NDArray[np.uint8],
    maps: FusionMaps,
    *,
    opacity: float = 0.6,
    mode: Mode = "blend",
    out: NDArray[np.uint8] | None = None,
) -> NDArray[np.uint8]:
    """Colour the fan image with the camera's colours where the camera sees.

    Parameters
    ----------
    camera_image : ndarray (H, W, 3) uint8
        RGB frame of the camera the maps were built for, at its calibrated size.
    sonar_fan : ndarray uint8, (h, w, 3) or (h, w)
        The sonar fan image of ``maps.geometry`` (RGB, or grey).
    maps : FusionMaps
        From :func:`fusion_maps`.
    opacity : float
        0 keeps the sonar, 1 shows the camera colour alone (``"blend"``) or the camera
        colour scaled by the echo (``"modulate"``).
    mode : {"blend", "modulate"}
        ``"blend"``: ``(1 - a) sonar + a camera``. ``"modulate"``: the camera colour
        times the echo strength, so colour shows where the sonar sees something.
    out : ndarray, optional
        Output buffer of the fan's RGB shape, already holding the picture to draw on
        (e.g. ``sonar_fan`` itself, or the result of another camera): only the pixels
        this camera covers are written. Default: a copy of ``sonar_fan``.

    Returns
    -------
    ndarray (h, w, 3) uint8
        Pixels no camera sees are the sonar image unchanged.
    """
    if not 0.0 <= opacity <= 1.0:
        raise FusionError(f"opacity: expected within 0..1, got {opacity!r}")
    if mode not in ("blend", "modulate"):
        raise FusionError(f"mode: expected 'blend' or 'modulate', got {mode!r}")
    son = np.asarray(sonar_fan)
    gh, gw = maps.geometry.shape
    if son.dtype != np.uint8 or son.shape[:2] != (gh, gw) or son.ndim not in (2, 3):
        raise FusionError(f"sonar fan image: expected uint8 of {gw}x{gh} px (the fan the maps "
                          f"were built for), got {son.dtype} {son.shape}: the sonar geometry "
                          "or the fan size changed")
    if son.ndim == 2:
        son = np.asarray(cv2.cvtColor(son, cv2.COLOR_GRAY2RGB), dtype=np.uint8)
    if out is None:
        out = son.copy()
    elif out.shape != (gh, gw, 3) or out.dtype != np.uint8:
        raise FusionError(f"out: expected uint8 {(gh, gw, 3)}, got {out.dtype} {out.shape}")
    r0, r1, c0, c1 = maps.roi
    if r1 <= r0 or c1 <= c0:
        return out
    cam = camera_in_fan(camera_image, maps)
    dst = out[r0:r1, c0:c1]
    base = son[r0:r1, c0:c1]
    if mode == "modulate":
        grey = cv2.cvtColor(np.ascontiguousarray(base), cv2.COLOR_RGB2GRAY)
        grey3 = cv2.cvtColor(grey, cv2.COLOR_GRAY2RGB)
        cam = np.asarray(cv2.multiply(cam, grey3, scale=1.0 / 255.0), dtype=np.uint8)
    mixed = cv2.addWeighted(np.ascontiguousarray(base), 1.0 - opacity, cam, opacity, 0.0)
    cv2.copyTo(mixed, maps.valid, dst)
    return out
