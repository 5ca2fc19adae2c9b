"""Optical renderer: ray casting of the planar tank scene through an underwater camera.

Every pixel centre is turned into a ray once per camera model (exact inverse of the
OpenCV distortion model, :func:`camera_rays`, cached), so distortion needs no remapping
and the rendered geometry agrees with :func:`~sonoptic.sim.geometry.project_camera`.
The phantom is shaded with analytic anti-aliasing: each pixel's footprint on the
phantom plane (from the ray Jacobian) is box-filtered against the plate edges.

Image formation per channel ``c`` (article Eq. 1 in the revised form of Akkaynak &
Treibitz 2018)::

    I_c = J_c exp(-attenuation_c d)  (*) G(sigma(d))  +  B_c(d)  +  L_c
    J_c = albedo_c (E_ambient,c + sum_lights E_light,c)
    E_ambient,c = ambient_c exp(-downwelling_c depth) (0.5 + 0.5 n_z)
    E_light,c  = power * intensity * cone(psi) max(n . l, 0) exp(-attenuation_c d_l) / d_l^2
    B_c(d) = veiling_c exp(g sin(elevation)) (1 - exp(-backscatter_c d))
    L_c = sum_lights power * intensity * k * cone(ray) backscatter_c / attenuation_c
          (1 - exp(-attenuation_c min(d, 3 m)))

then the lens's natural vignetting ``cos(field angle) ** vignetting``, with ``d`` the
camera-to-surface path, ``(*) G(sigma)`` the forward-scatter blur whose
width grows linearly with ``d`` (blended from a few precomputed Gaussian levels),
``cone(psi) = 2 ** -((1 - cos psi) / (1 - cos half_angle))`` and ``L_c`` the light scattered back
from the lights' own beams. Then exposure, shot + read noise, gamma encoding and
8-bit quantisation. Shadows and inter-reflections are not modelled.

References
----------
.. [1] D. Akkaynak, T. Treibitz, "A Revised Underwater Image Formation Model", CVPR 2018.
.. [2] J. S. Jaffe, "Computer modeling and the design of optimal underwater imaging
   systems", IEEE J. Oceanic Eng. 15(2), 1990.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import NDArray

from sonoptic.sim.geometry import (
    PhantomPlacement,
    Pose,
    camera_pose,
    light_pose,
    project_camera,
)
from sonoptic.sim.scene import Camera, Rig, Sonar, Tank, Water

__all__ = ["CameraRender", "box_coverage", "camera_rays", "render_camera"]

F32 = NDArray[np.float32]


@lru_cache(maxsize=16)
def _rays_cached(key: tuple[float, ...]) -> F32:
    w, h = int(key[0]), int(key[1])
    fx, fy, cx, cy = key[2:6]
    dist = np.array(key[6:], dtype=np.float64)
    k = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pts = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
    n = cv2.undistortPoints(pts, k, dist, None, None, None, crit).reshape(h, w, 2)
    rays = np.empty((h, w, 3), dtype=np.float32)
    rays[..., :2] = n
    rays[..., 2] = 1.0
    rays.setflags(write=False)
    return rays


@lru_cache(maxsize=16)
def _vignette_cached(key: tuple[float, ...], exponent: float) -> F32:
    rays = _rays_cached(key)
    cos_a = 1.0 / np.sqrt(np.einsum("...i,...i->...", rays, rays))
    out = (cos_a**exponent).astype(np.float32)[..., None]
    out.setflags(write=False)
    return out


def vignetting(camera: Camera) -> F32:
    """Per-pixel natural vignetting ``cos(field angle) ** camera.vignetting`` (H, W, 1)."""
    key = (float(camera.width), float(camera.height), camera.fx, camera.fy, camera.cx,
           camera.cy, *camera.distortion)
    return _vignette_cached(key, float(camera.vignetting))


def camera_rays(camera: Camera) -> F32:
    """Per-pixel ray directions ``(H, W, 3)`` in the camera frame, ``z = 1``.

    The exact (iterated to 1e-10 px) inverse of the OpenCV distortion model at every
    pixel centre; cached per camera model and resolution (read-only array).
    """
    key = (float(camera.width), float(camera.height), camera.fx, camera.fy, camera.cx,
           camera.cy, *camera.distortion)
    return _rays_cached(key)


def _plate_materials(pu: F32, pv: F32, ok: NDArray[np.bool_], placement: PhantomPlacement
                     ) -> tuple[F32, F32, F32, NDArray[np.int8]]:
    """Coverage, albedo, transmission and the label table of the phantom's cells seen by
    each pixel, from the pixel's plate coordinates ``pu``, ``pv`` (their footprint from
    the coordinates' gradients; pixels not hitting the plate plane, ``~ok``, cover nothing).
    """
    gu_r, gu_c = np.gradient(pu)
    gv_r, gv_c = np.gradient(pv)
    hu = 0.5 * (np.abs(gu_c) + np.abs(gu_r))
    hv = 0.5 * (np.abs(gv_c) + np.abs(gv_r))
    alb_t, tr_t, lab_t = _material_tables(placement)
    pair_u = _two_cells(pu, hu, placement.breaks_u)
    pair_v = _two_cells(pv, hv, placement.breaks_v)
    if pair_u is not None and pair_v is not None:
        iu0, iu1, wu0, wu1 = pair_u
        iv0, iv1, wv0, wv1 = pair_v
        wu0, wu1 = np.where(ok, wu0, 0.0), np.where(ok, wu1, 0.0)
        cov = (wv0 + wv1) * (wu0 + wu1)
        albedo = np.zeros((*pu.shape, 3), dtype=np.float32)
        trans = np.zeros(pu.shape, dtype=np.float32)
        for iv, wv in ((iv0, wv0), (iv1, wv1)):
            for iu, wu in ((iu0, wu0), (iu1, wu1)):
                wgt = wv * wu
                albedo += wgt[..., None] * alb_t[iv, iu]
                trans += wgt * tr_t[iv, iu]
    else:  # a pixel wider than a cell: exact coverage over every cell
        cu = box_coverage(pu, hu, placement.breaks_u)
        cv = box_coverage(pv, hv, placement.breaks_v)
        cu[:, ~ok] = 0
        cov = cv.sum(0) * cu.sum(0)
        albedo = np.stack([_bilinear_mix(cv, cu, alb_t[..., ch]) for ch in range(3)],
                          axis=-1)
        trans = _bilinear_mix(cv, cu, tr_t)
    return cov, albedo, trans, lab_t


def _two_cells(centre: F32, half: F32, breaks: NDArray[np.floating]
               ) -> tuple[NDArray[np.intp], NDArray[np.intp], F32, F32] | None:
    """Coverage of ``[centre - half, centre + half]`` as at most two neighbouring cells:
    ``(i0, i1, w0, w1)`` (indices clipped, weights 0 outside the cells), or ``None``
    when some interval spans more than two cells."""
    lo, hi = centre - half, centre + half
    k = breaks.size - 1
    b = breaks.astype(np.float32)
    i0 = np.searchsorted(b, lo, side="right") - 1
    i1 = np.searchsorted(b, hi, side="right") - 1
    if np.any(i1 - i0 > 1):
        return None
    inv = 1.0 / np.maximum(hi - lo, np.float32(1e-9))
    c0 = np.clip(i0, 0, k - 1)
    c1 = np.clip(i1, 0, k - 1)
    w0 = np.clip((np.minimum(hi, b[c0 + 1]) - np.maximum(lo, b[c0])) * inv, 0, 1)
    w1 = np.clip((np.minimum(hi, b[c1 + 1]) - np.maximum(lo, b[c1])) * inv, 0, 1)
    w0 = np.where((i0 >= 0) & (i0 < k), w0, 0).astype(np.float32)
    w1 = np.where((i1 != i0) & (i1 >= 0) & (i1 < k), w1, 0).astype(np.float32)
    return c0, c1, w0, w1


def box_coverage(centre: NDArray[np.floating], half: NDArray[np.floating],
                 breaks: NDArray[np.floating]) -> NDArray[np.float32]:
    """Fraction of the interval ``[centre - half, centre + half]`` inside each cell.

    Parameters
    ----------
    centre, half : ndarray
        Interval centres and half widths (same shape ``S``).
    breaks : ndarray, shape (K + 1,)
        Increasing cell edges.

    Returns
    -------
    ndarray, shape (K,) + S
        Coverage of cell ``k`` = ``[breaks[k], breaks[k + 1]]``; zero-width intervals
        give 0/1 point sampling.
    """
    c = centre.astype(np.float32)
    h = np.maximum(half.astype(np.float32), np.float32(1e-9))
    lo, hi = c - h, c + h
    out = np.empty((breaks.size - 1, *c.shape), dtype=np.float32)
    inv = 1.0 / (hi - lo)
    for k in range(breaks.size - 1):
        a, b = np.float32(breaks[k]), np.float32(breaks[k + 1])
        out[k] = np.clip((np.minimum(hi, b) - np.maximum(lo, a)) * inv, 0.0, 1.0)
    return out


@dataclass(frozen=True)
class CameraRender:
    """Result of :func:`render_camera`.

    Attributes
    ----------
    image : ndarray (H, W, 3) uint8
        The RGB camera frame.
    mask : ndarray (H, W) bool
        Ground truth: pixels whose footprint is at least half on the phantom.
    labels : ndarray (H, W) int8
        Ground truth: ``-1`` off the phantom, ``0`` the frame, ``1 + r * cols + c`` the
        plate at row ``r`` (top first), column ``c``.
    distance_m : ndarray (H, W) float32
        Path length from the camera to the surface each pixel sees.
    linear : ndarray (H, W, 3) float32 or None
        The noise-free linear image before exposure clipping (when requested).
    """

    image: NDArray[np.uint8]
    mask: NDArray[np.bool_]
    labels: NDArray[np.int8]
    distance_m: F32
    linear: F32 | None = None


def _box_hit(origin: NDArray[np.float64], dirs: F32, tank: Tank) -> tuple[F32, NDArray[np.int8]]:
    """Distance along ``dirs`` (not normalised) to the tank box and the face hit
    (0 floor, 1 surface, 2 walls)."""
    hw = tank.width_m / 2
    lo = np.array([-hw, 0.0, -tank.depth_m])
    hi = np.array([hw, tank.length_m, 0.0])
    best = np.full(dirs.shape[:-1], np.inf, dtype=np.float32)
    face = np.full(dirs.shape[:-1], 2, dtype=np.int8)
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis in range(3):
            d = dirs[..., axis]
            t_hi = (hi[axis] - origin[axis]) / d
            t_lo = (lo[axis] - origin[axis]) / d
            t = np.where(d > 0, t_hi, t_lo).astype(np.float32)
            t = np.where(np.isfinite(t) & (t > 0), t, np.inf)
            better = t < best
            best = np.where(better, t, best)
            if axis == 2:
                face = np.where(better, np.where(d > 0, 1, 0), face).astype(np.int8)
            else:
                face = np.where(better, 2, face).astype(np.int8)
    return best, face


def _cone(cos_psi: NDArray[np.floating], half_deg: float) -> F32:
    """Light cone falloff ``2 ** -((1 - cos psi) / (1 - cos half))`` (1/2 at the half
    angle, ~Gaussian in psi), zero behind the light."""
    k = np.float32(1.0 / (1.0 - math.cos(math.radians(half_deg))))
    out = np.exp2(-(1.0 - cos_psi) * k)
    return np.where(cos_psi > 0, out, np.float32(0.0)).astype(np.float32)


def _norm(v: F32) -> F32:
    return np.sqrt(np.einsum("...i,...i->...", v, v))


def _irradiance(points: F32, normals: F32, rig: Rig, water: Water) -> F32:
    """Irradiance (..., 3) at world points with unit normals facing the camera."""
    att = np.asarray(water.attenuation_per_m_rgb, dtype=np.float32)
    kd = np.asarray(water.downwelling_per_m_rgb, dtype=np.float32)
    amb = np.asarray(water.ambient_light_rgb, dtype=np.float32)
    depth = np.maximum(-points[..., 2:3], 0.0)
    e = amb * np.exp(-kd * depth) * (0.5 + 0.5 * normals[..., 2:3])
    for i, light in enumerate(rig.lights):
        if not light.on or light.intensity <= 0 or light.power <= 0:
            continue
        lp = light_pose(rig, i)
        axis = lp.rotation[:, 1].astype(np.float32)
        vec = lp.translation.astype(np.float32) - points
        dl = _norm(vec)[..., None]
        ldir = vec / np.maximum(dl, 1e-6)
        cone = _cone(-(ldir @ axis), light.cone_half_angle_deg)[..., None]
        lam = np.maximum(np.sum(ldir * normals, axis=-1, keepdims=True), 0.0)
        e = e + (light.power * light.intensity) * cone * lam * np.exp(-att * dl) / np.maximum(
            dl * dl, 0.01)
    return e.astype(np.float32)


def _veil(veil: F32, dirs: F32, water: Water) -> F32:
    """Veiling light seen along ``dirs``: brighter towards the surface,
    ``veil * exp(gradient * sin(ray elevation))``."""
    sin_el = dirs[..., 2] / _norm(dirs)
    return veil * np.exp(np.float32(water.veiling_gradient) * sin_el)[..., None]


def _light_backscatter(dirs_w: F32, dist: F32, rig: Rig, water: Water, cam_pose: Pose) -> F32:
    """Light scattered back into the camera from the lights' beams (``L_c``)."""
    att = np.asarray(water.attenuation_per_m_rgb, dtype=np.float32)
    bsc = np.asarray(water.backscatter_per_m_rgb, dtype=np.float32)
    out = np.zeros((*dist.shape, 3), dtype=np.float32)
    unit = dirs_w / _norm(dirs_w)[..., None]
    for i, light in enumerate(rig.lights):
        if not light.on or light.intensity <= 0:
            continue
        axis = light_pose(rig, i).rotation[:, 1].astype(np.float32)
        cone = _cone(unit @ axis, light.cone_half_angle_deg)[..., None]
        path = np.minimum(dist, 3.0)[..., None]
        out += (0.001 * light.power * light.intensity) * cone * (bsc / att) * (
            1 - np.exp(-att * path))
    return out


def _blur_levels(img: F32, sigma: F32, *, max_sigma: float) -> F32:
    """Blend Gaussian blurs of ``img`` so each pixel gets about its own ``sigma``."""
    smax = float(min(float(np.max(sigma)), max_sigma))
    if smax < 0.3:
        return img
    levels = [0.0, 0.5]  # at least two levels to blend between
    s = 1.0
    while s < smax * 1.5:
        levels.append(s)
        s *= 2.0
    stack = [img] + [cv2.GaussianBlur(img, (0, 0), sigmaX=lv, sigmaY=lv,
                                      borderType=cv2.BORDER_REFLECT) for lv in levels[1:]]
    lv = np.asarray(levels, dtype=np.float32)
    sg = np.clip(sigma, 0, lv[-1])
    idx = np.clip(np.searchsorted(lv, sg, side="right") - 1, 0, len(lv) - 2)
    lo, hi = lv[idx], lv[idx + 1]
    w = ((sg - lo) / np.maximum(hi - lo, np.float32(1e-6)))[..., None]
    out = np.zeros_like(img)
    for k in range(len(levels) - 1):
        sel = (idx == k)[..., None]
        out += np.where(sel, stack[k] * (1 - w) + stack[k + 1] * w, 0.0)
    return out


@lru_cache(maxsize=8)
def _background(cam: Camera, rig: Rig, tank: Tank, water: Water, scale: int
                ) -> tuple[F32, F32, F32]:
    """Low-resolution background (tank surfaces): direct radiance (blurred), its
    backscatter and distance, each upsampled to full resolution."""
    pose = camera_pose(rig, cam)
    lw, lh = max(2, math.ceil(cam.width / scale)), max(2, math.ceil(cam.height / scale))
    small = cam.scaled(lw, lh)
    rays = camera_rays(small)
    dirs = (rays @ pose.rotation.T.astype(np.float32)).astype(np.float32)
    t, face = _box_hit(pose.translation, dirs, tank)
    norm = np.linalg.norm(dirs, axis=-1)
    dist = np.minimum(t * norm, 1e4).astype(np.float32)
    points = (pose.translation.astype(np.float32) + dirs * t[..., None]).astype(np.float32)
    normals = np.zeros_like(points)
    normals[..., 2] = np.where(face == 0, 1.0, np.where(face == 1, -1.0, 0.0))
    walls = face == 2
    # wall normal points back at the camera horizontally
    horiz = -dirs[..., :2] / np.maximum(np.linalg.norm(dirs[..., :2], axis=-1, keepdims=True),
                                        1e-6)
    normals[..., :2] = np.where(walls[..., None], horiz, 0.0)
    albedo = np.empty_like(points)
    for f, surf in ((0, tank.floor), (1, tank.surface), (2, tank.walls)):
        albedo[face == f] = np.asarray(surf.albedo_rgb, dtype=np.float32)
    e = _irradiance(points, normals, rig, water)
    # the water surface seen from below glows with the (attenuated) daylight
    amb = np.asarray(water.ambient_light_rgb, dtype=np.float32)
    e = np.where((face == 1)[..., None], amb, e)
    att = np.asarray(water.attenuation_per_m_rgb, dtype=np.float32)
    direct = albedo * e * np.exp(-att * dist[..., None])
    sigma = np.float32(small.fx * water.forward_scatter_mrad_per_m * 1e-3) * dist
    direct = _blur_levels(direct.astype(np.float32), sigma.astype(np.float32),
                          max_sigma=small.width / 8)
    bsc = np.asarray(water.backscatter_per_m_rgb, dtype=np.float32)
    veil = np.asarray(water.veiling_light_rgb, dtype=np.float32)
    back = _veil(veil, dirs, water) * (1 - np.exp(-bsc * dist[..., None])) + _light_backscatter(
        dirs, dist, rig, water, pose)
    size = (cam.width, cam.height)
    # cv2 stubs type resize() as a generic MatLike; it keeps the float32 input dtype
    up = [np.asarray(cv2.resize(a.astype(np.float32), size, interpolation=cv2.INTER_LINEAR),
                     dtype=np.float32) for a in (direct, back, dist)]
    for a in up:
        a.setflags(write=False)
    return up[0], up[1], up[2]


def _material_tables(placement: PhantomPlacement) -> tuple[F32, F32, NDArray[np.int8]]:
    """Per-cell albedo (rows+2, cols+2, 3), transmittance and label of the phantom grid,
    rows ordered bottom to top to match ``breaks_v``."""
    ph = placement.phantom
    codes = placement.cell_codes()[::-1]  # bottom row first
    rows, cols = ph.shape
    alb = np.empty((*codes.shape, 3), dtype=np.float32)
    tr = np.zeros(codes.shape, dtype=np.float32)
    lab = np.zeros(codes.shape, dtype=np.int8)
    for (i, j), ch in np.ndenumerate(codes):
        if ch == "F":
            alb[i, j] = ph.frame_albedo_rgb
        else:
            m = ph.material(ch)
            alb[i, j] = m.albedo_rgb
            tr[i, j] = m.transmittance
            r_top = codes.shape[0] - 1 - i - 1
            lab[i, j] = 1 + r_top * cols + (j - 1)
    return alb, tr, lab


def render_camera(
    camera: Camera,
    rig: Rig,
    tank: Tank,
    water: Water,
    placement: PhantomPlacement | None,
    *,
    rng: np.random.Generator | int | None = None,
    noise: bool = True,
    blur: bool = True,
    background_scale: int = 4,
    keep_linear: bool = False,
    fast: bool = False,
) -> CameraRender:
    """Render one camera frame of the tank scene.

    Parameters
    ----------
    camera : Camera
        The camera (its resolution is the output size; use :meth:`Camera.scaled`).
        Its mount in ``rig`` is ignored in favour of ``camera.mount``.
    rig, tank, water : scene objects
        Lights and rig pose, tank surfaces, water properties.
    placement : PhantomPlacement or None
        The phantom in the world (``None``: empty tank).
    rng : numpy Generator or int or None
        Noise source (an int seeds a new generator; deterministic for a seed).
    noise : bool
        Add shot and read noise.
    blur : bool
        Apply forward-scatter blur.
    background_scale : int
        The smooth tank background is rendered at ``1 / background_scale`` resolution.
    keep_linear : bool
        Also return the noise-free linear image.
    fast : bool
        Live mode: the encoded background is cached per camera, lights and water, only
        the phantom's box is shaded and encoded, and the sensor noise is a fixed 8-bit
        pattern (its standard deviation from the image's mean level) read at a random
        offset; the phantom's box is shaded at half resolution (plate coverage and
        materials) with its smooth terms (irradiance, attenuation, backscatter,
        vignetting) at 1/8 resolution, and upsampled; ``distance_m`` is then the
        background's. Same physics as the full render (noise-free images agree to a
        level or two on the phantom); the full render (``fast=False``, the datasets)
        is unchanged by it.

    Returns
    -------
    CameraRender
    """
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    if fast:
        return _render_camera_live(camera, rig, tank, water, placement, gen=gen, noise=noise,
                                   blur=blur, background_scale=int(background_scale))
    pose = camera_pose(rig, camera)
    h, w = camera.height, camera.width
    bwater = water if blur else _no_blur(water)
    bg_direct, bg_back, bg_dist = _background(camera, rig, tank, bwater, int(background_scale))
    if fast:
        image = _background_u8(camera, rig, tank, bwater, int(background_scale)).copy()
    else:
        direct = bg_direct.copy()
        back = bg_back.copy()
        dist = bg_dist.copy()
    mask = np.zeros((h, w), dtype=bool)
    labels = np.full((h, w), -1, dtype=np.int8)
    box = None if placement is None else _phantom_box(camera, pose, placement, water, blur)
    if placement is not None and box is not None:
        r0, r1, c0, c1 = box
        st = 2 if fast else 1  # live mode shades the phantom box at half resolution
        win = (slice(r0, r1, st), slice(c0, c1, st))
        rays = camera_rays(camera)[win]
        dirs = (rays @ pose.rotation.T.astype(np.float32)).astype(np.float32)
        o = pose.translation.astype(np.float32)
        n = placement.n.astype(np.float32)
        c = placement.centre.astype(np.float32)
        denom = dirs @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((c - o) @ n) / denom
        ok = np.isfinite(t) & (t > 0)
        t = np.where(ok, t, np.float32(1e6)).astype(np.float32)
        p = o + dirs * t[..., None]
        rel = p - c
        pu = rel @ placement.u.astype(np.float32)
        pv = rel @ placement.v.astype(np.float32)
        cov, albedo, trans, lab_t = _plate_materials(pu, pv, ok, placement)
        normal = np.where((denom < 0)[..., None], n, -n).astype(np.float32)
        e = _irradiance(p.astype(np.float32), normal, rig, water)
        d_ph = (t * _norm(dirs)).astype(np.float32)
        att = np.asarray(water.attenuation_per_m_rgb, dtype=np.float32)
        bsc = np.asarray(water.backscatter_per_m_rgb, dtype=np.float32)
        veil = np.asarray(water.veiling_light_rgb, dtype=np.float32)
        d_ph3 = d_ph[..., None]
        see_through = (1 - cov + trans)[..., None]
        ph_direct = albedo * e * np.exp(-att * d_ph3)
        sub_dir = ph_direct + see_through * bg_direct[win]
        ph_back = _veil(veil, dirs, water) * (1 - np.exp(-bsc * d_ph3)) + _light_backscatter(
            dirs, d_ph, rig, water, pose)
        sub_back = (1 - see_through) * ph_back + see_through * bg_back[win]
        on = cov >= 0.5
        sub_dist = np.where(on, d_ph, bg_dist[win])
        if blur and water.forward_scatter_mrad_per_m > 0:
            # the glow around the phantom spreads with the phantom's own distance
            blur_dist = np.where(ok, np.minimum(d_ph, sub_dist), sub_dist)
            sigma = np.float32(camera.fx * water.forward_scatter_mrad_per_m * 1e-3) * blur_dist
            if fast:  # one blur at the phantom's median width
                sg = float(np.median(sigma[on])) / st if on.any() else 0.0
                if sg >= 0.3:
                    sub_dir = cv2.GaussianBlur(sub_dir.astype(np.float32), (0, 0), sg,
                                               borderType=cv2.BORDER_REFLECT)
            else:
                sub_dir = _blur_levels(sub_dir.astype(np.float32), sigma, max_sigma=w / 8)
        if fast:
            enc = _encode((sub_dir + sub_back) * np.float32(camera.exposure)
                          * vignetting(camera)[win], camera.gamma)
            size = (c1 - c0, r1 - r0)
            if st > 1:
                # cv2 stubs: resize() is typed MatLike; it keeps the uint8 dtype
                enc = np.asarray(cv2.resize(enc, size, interpolation=cv2.INTER_LINEAR),
                                 dtype=np.uint8)
                on = cv2.resize(on.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0
            image[r0:r1, c0:c1] = enc
        else:
            direct[r0:r1, c0:c1] = sub_dir
            back[r0:r1, c0:c1] = sub_back
            dist[r0:r1, c0:c1] = sub_dist
        mask[r0:r1, c0:c1] = on
        iv = np.clip(np.searchsorted(placement.breaks_v, pv, side="right") - 1, 0,
                     lab_t.shape[0] - 1)
        iu = np.clip(np.searchsorted(placement.breaks_u, pu, side="right") - 1, 0,
                     lab_t.shape[1] - 1)
        lab = np.where(on if st == 1 else (cov >= 0.5), lab_t[iv, iu], -1).astype(np.int8)
        if st > 1:
            # cv2 stubs: resize() is typed MatLike; nearest keeps the int8 dtype
            lab = np.asarray(cv2.resize(lab, (c1 - c0, r1 - r0),
                                        interpolation=cv2.INTER_NEAREST), dtype=np.int8)
        labels[r0:r1, c0:c1] = lab
    if fast:
        if noise:
            _add_noise_tile(image, camera, rig, tank, bwater, int(background_scale), gen)
        return CameraRender(image, mask, labels, bg_dist, None)
    linear = (direct + back) * (np.float32(camera.exposure) * vignetting(camera))
    out = linear
    if noise:
        var = np.float32(camera.shot_noise) * np.maximum(out, 0) + np.float32(
            camera.read_noise) ** 2
        out = out + np.sqrt(var) * gen.standard_normal(out.shape, dtype=np.float32)
    image = _encode(out, camera.gamma)
    return CameraRender(image, mask, labels, dist.astype(np.float32),
                        linear.astype(np.float32) if keep_linear else None)


@lru_cache(maxsize=8)
def _background_u8(cam: Camera, rig: Rig, tank: Tank, water: Water, scale: int
                   ) -> NDArray[np.uint8]:
    d_ev, b_ev = _background_ev(cam, rig, tank, water, scale)
    out = _encode_live(d_ev + b_ev, cam.gamma)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=8)
def _noise_tiles(cam: Camera, rig: Rig, tank: Tank, water: Water, scale: int
                 ) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
    d, b, _ = _background(cam, rig, tank, water, scale)
    lin = (float(np.mean(d)) + float(np.mean(b))) * cam.exposure
    sigma_lin = math.sqrt(cam.shot_noise * lin + cam.read_noise**2)
    slope = 255.0 / cam.gamma * max(lin, 1e-3) ** (1.0 / cam.gamma - 1.0)
    # the level in 8-bit steps, rounded to 1/64 step: a light or servo change that
    # hardly moves the mean level re-uses the tiles
    return _noise_tiles_of(cam.height, cam.width, round(slope * sigma_lin * 64) / 64)


@lru_cache(maxsize=4)
def _unit_noise(height: int, width: int) -> F32:
    gen = np.random.default_rng(0xCA)
    n = gen.standard_normal((height + 64, width + 64, 3), dtype=np.float32)
    n.setflags(write=False)
    return n


@lru_cache(maxsize=8)
def _noise_tiles_of(height: int, width: int, sigma_u8: float
                    ) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
    n = np.rint(_unit_noise(height, width) * np.float32(sigma_u8))
    pos = np.clip(n, 0, 255).astype(np.uint8)
    neg = np.clip(-n, 0, 255).astype(np.uint8)
    return pos, neg


def _add_noise_tile(image: NDArray[np.uint8], cam: Camera, rig: Rig, tank: Tank, water: Water,
                    scale: int, gen: np.random.Generator) -> None:
    pos, neg = _noise_tiles(cam, rig, tank, water, scale)
    i, j = (int(v) for v in gen.integers(0, 64, size=2))
    h, w = image.shape[:2]
    cv2.add(image, pos[i:i + h, j:j + w], dst=image)
    cv2.subtract(image, neg[i:i + h, j:j + w], dst=image)


def _bilinear_mix(cv: F32, cu: F32, table: F32) -> F32:
    """``sum_ij cv[i] cu[j] table[i, j]`` per pixel, via one small matrix product."""
    shape = cv.shape[1:]
    tmp = table.T.astype(np.float32) @ cv.reshape(cv.shape[0], -1)
    return np.einsum("jn,jn->n", tmp, cu.reshape(cu.shape[0], -1)).reshape(shape)


@lru_cache(maxsize=4)
def _gamma_lut(gamma: float) -> NDArray[np.uint8]:
    x = np.linspace(0, 1, 4096)
    return np.clip(np.round(255 * x ** (1 / gamma)), 0, 255).astype(np.uint8)


def _encode(linear: F32, gamma: float) -> NDArray[np.uint8]:
    idx = np.clip(linear * 4095 + 0.5, 0, 4095).astype(np.uint16)
    return _gamma_lut(float(gamma))[idx]


def _no_blur(water: Water) -> Water:
    import dataclasses

    return dataclasses.replace(water, forward_scatter_mrad_per_m=0.0)


def _phantom_box(camera: Camera, pose: Pose, placement: PhantomPlacement, water: Water,
                 blur: bool) -> tuple[int, int, int, int] | None:
    """Pixel box (row0, row1, col0, col1) around the phantom, or None when unseen."""
    h = placement.phantom.frame_size_m / 2
    s = np.linspace(-h, h, 9)
    c = np.full_like(s, h)
    edge = np.concatenate([np.stack([s, c], 1), np.stack([s, -c], 1), np.stack([c, s], 1),
                           np.stack([-c, s], 1)])
    pts = placement.to_world(edge)
    pc = pose.to_sensor(pts)
    if np.all(pc[:, 2] <= 0):
        return None
    if np.any(pc[:, 2] <= 0.05):
        return 0, camera.height, 0, camera.width
    uv, _ = project_camera(pts, camera, pose)
    dmax = float(np.linalg.norm(pc, axis=1).max())
    margin = 4.0
    if blur:
        margin += 3.5 * camera.fx * water.forward_scatter_mrad_per_m * 1e-3 * dmax
    c0 = int(max(0, math.floor(uv[:, 0].min() - margin)))
    c1 = int(min(camera.width, math.ceil(uv[:, 0].max() + margin) + 1))
    r0 = int(max(0, math.floor(uv[:, 1].min() - margin)))
    r1 = int(min(camera.height, math.ceil(uv[:, 1].max() + margin) + 1))
    if c1 - c0 < 2 or r1 - r0 < 2:
        return None
    return r0, r1, c0, c1


# ---------------------------------------------------------------------------- live mode

_KEY_SONAR = Sonar(name="live-camera-cache-key")

#: Live mode: the phantom's box is shaded at 1/2 resolution (coverage, materials,
#: edges) and its smooth terms (irradiance, attenuation, backscatter, vignetting) at 1/8.
_LIVE_STEP = 2
_LIVE_SMOOTH_STEP = 8  # a multiple of _LIVE_STEP


def _vignette3(cam: Camera) -> F32:
    """:func:`vignetting` repeated over the three channels (H, W, 3), for cv2 (cached
    per camera model, not per mount)."""
    key = (float(cam.width), float(cam.height), cam.fx, cam.fy, cam.cx, cam.cy,
           *cam.distortion)
    return _vignette3_cached(key, float(cam.vignetting))


@lru_cache(maxsize=8)
def _vignette3_cached(key: tuple[float, ...], exponent: float) -> F32:
    out = np.ascontiguousarray(np.repeat(_vignette_cached(key, exponent), 3, axis=2))
    out.setflags(write=False)
    return out


def _encode_live(linear: F32, gamma: float) -> NDArray[np.uint8]:
    """Gamma encoding ``255 * clip(linear, 0, 1) ** (1 / gamma)`` rounded to uint8, with
    OpenCV (multithreaded, no 4096-level table: the live mode's encoder)."""
    # (np.clip: cv2.min/max with a number act on the first channel only)
    x = np.ascontiguousarray(np.clip(linear, 0.0, 1.0), dtype=np.float32)
    # cv2 stubs type these as MatLike; float32 stays float32, convertScaleAbs gives uint8
    x = np.asarray(cv2.pow(x, 1.0 / float(gamma)), dtype=np.float32)
    return np.asarray(cv2.convertScaleAbs(x, alpha=255.0), dtype=np.uint8)


@lru_cache(maxsize=8)
def _background_ev(cam: Camera, rig: Rig, tank: Tank, water: Water, scale: int
                   ) -> tuple[F32, F32]:
    """The background's direct and backscattered radiance times exposure and vignetting
    (what the live mode composes the phantom over)."""
    d, b, _ = _background(cam, rig, tank, water, scale)
    v3 = _vignette3(cam)
    # cv2 stubs: multiply() is typed MatLike; float32 in, float32 out
    out = (np.asarray(cv2.multiply(d, v3, scale=float(cam.exposure)), dtype=np.float32),
           np.asarray(cv2.multiply(b, v3, scale=float(cam.exposure)), dtype=np.float32))
    for a in out:
        a.setflags(write=False)
    return out


def _render_camera_live(camera: Camera, rig: Rig, tank: Tank, water: Water,
                        placement: PhantomPlacement | None, *, gen: np.random.Generator,
                        noise: bool, blur: bool, background_scale: int) -> CameraRender:
    """``render_camera(..., fast=True)`` (see its ``fast`` parameter)."""
    # the caches below are keyed by the rig: keep only what this camera's image depends
    # on (rig pose, lights), so tilting another sensor does not rebuild them
    rig = dataclasses.replace(rig, cameras=(camera,), sonar=_KEY_SONAR)
    pose = camera_pose(rig, camera)
    h, w = camera.height, camera.width
    bwater = water if blur else _no_blur(water)
    scale = int(background_scale)
    _, _, bg_dist = _background(camera, rig, tank, bwater, scale)
    image = _background_u8(camera, rig, tank, bwater, scale).copy()
    mask = np.zeros((h, w), dtype=bool)
    labels = np.full((h, w), -1, dtype=np.int8)
    box = None if placement is None else _phantom_box(camera, pose, placement, water, blur)
    if placement is not None and box is not None:
        r0, r1, c0, c1 = box
        st = _LIVE_STEP
        win = (slice(r0, r1, st), slice(c0, c1, st))
        rot = pose.rotation.T.astype(np.float32)
        o = pose.translation.astype(np.float32)
        n = placement.n.astype(np.float32)
        c = placement.centre.astype(np.float32)
        k_plane = np.float32((c - o) @ n)
        # sharp terms at 1/2 resolution: the plane coordinates and the cell coverage
        dirs = camera_rays(camera)[win] @ rot
        denom = dirs @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = k_plane / denom
        ok = np.isfinite(t) & (t > 0)
        t = np.where(ok, t, np.float32(1e6)).astype(np.float32)
        pu = np.float32((o - c) @ placement.u) + t * (dirs @ placement.u.astype(np.float32))
        pv = np.float32((o - c) @ placement.v) + t * (dirs @ placement.v.astype(np.float32))
        cov, albedo, trans, lab_t = _plate_materials(pu, pv, ok, placement)
        hs, ws = pu.shape
        # smooth terms at 1/8 resolution, upsampled to the 1/2-resolution grid
        # (the 1/8 grid starts where the 1/2 grid does: its rays are every 4th of those)
        sw = (slice(r0, r1, _LIVE_SMOOTH_STEP), slice(c0, c1, _LIVE_SMOOTH_STEP))
        sub = (slice(None, None, _LIVE_SMOOTH_STEP // st),) * 2
        dirs_s, den_s, t_s = dirs[sub], denom[sub], t[sub]
        p_s = o + dirs_s * t_s[..., None]
        normal = np.where((den_s < 0)[..., None], n, -n).astype(np.float32)
        d_s = (t_s * _norm(dirs_s)).astype(np.float32)
        att = np.asarray(water.attenuation_per_m_rgb, dtype=np.float32)
        bsc = np.asarray(water.backscatter_per_m_rgb, dtype=np.float32)
        veil = np.asarray(water.veiling_light_rgb, dtype=np.float32)
        ev = np.float32(camera.exposure) * vignetting(camera)[sw]
        shade = (_irradiance(p_s.astype(np.float32), normal, rig, water)
                 * np.exp(-att * d_s[..., None]) * ev)
        ph_back = (_veil(veil, dirs_s, water) * (1 - np.exp(-bsc * d_s[..., None]))
                   + _light_backscatter(dirs_s, d_s, rig, water, pose)) * ev

        def up(a: F32) -> F32:
            # cv2 stubs: resize() is typed MatLike; it keeps the float32 dtype
            return np.asarray(cv2.resize(np.ascontiguousarray(a, dtype=np.float32), (ws, hs),
                                         interpolation=cv2.INTER_LINEAR), dtype=np.float32)

        bgd, bgb = _background_ev(camera, rig, tank, bwater, scale)
        see = (1 - cov + trans)[..., None]
        sub_dir = albedo * up(shade) + see * bgd[win]
        on = cov >= 0.5
        if blur and water.forward_scatter_mrad_per_m > 0 and on.any():
            # one blur at the phantom's median width (its distance from the 1/8 grid)
            d_med = float(np.median(d_s[d_s < 1e5])) if np.any(d_s < 1e5) else 0.0
            sg = camera.fx * water.forward_scatter_mrad_per_m * 1e-3 * d_med / st
            if sg >= 0.3:
                sub_dir = cv2.GaussianBlur(sub_dir, (0, 0), sg, borderType=cv2.BORDER_REFLECT)
        lin = sub_dir + (1 - see) * up(ph_back) + see * bgb[win]
        enc = _encode_live(lin, camera.gamma)
        size = (c1 - c0, r1 - r0)
        # cv2 stubs: resize() is typed MatLike; it keeps the uint8 / int8 dtypes
        image[r0:r1, c0:c1] = np.asarray(cv2.resize(enc, size, interpolation=cv2.INTER_LINEAR),
                                         dtype=np.uint8)
        mask[r0:r1, c0:c1] = cv2.resize(on.astype(np.uint8), size,
                                        interpolation=cv2.INTER_NEAREST) > 0
        iv_l = np.clip(np.searchsorted(placement.breaks_v, pv, side="right") - 1, 0,
                       lab_t.shape[0] - 1)
        iu_l = np.clip(np.searchsorted(placement.breaks_u, pu, side="right") - 1, 0,
                       lab_t.shape[1] - 1)
        lab = np.where(on, lab_t[iv_l, iu_l], -1).astype(np.int8)
        labels[r0:r1, c0:c1] = np.asarray(cv2.resize(lab, size,
                                                     interpolation=cv2.INTER_NEAREST),
                                          dtype=np.int8)
    if noise:
        _add_noise_tile(image, camera, rig, tank, bwater, scale, gen)
    return CameraRender(image, mask, labels, bg_dist, None)
