"""Sonar renderer: a multibeam forward-looking sonar ping of the tank scene.

For every beam ``j`` and every elevation sample ``phi_k`` inside the vertical aperture
a ray is cast (bearing ``theta_j``, elevation ``phi_k``, sonar frame x right, y forward,
z up) and intersected analytically with the phantom plane and the tank box. Each hit
carries an echo energy::

    E = sigma(material) cos(incidence) ** n  V(phi) dphi  r ** -2  10 ** (-2 alpha r / 10)
          * r ** tvg  10 ** (2 alpha r / 10)      # time-varied gain

(area scattering with a footprint ``r**2 dtheta dphi`` and two-way spherical spreading
``r**-4``, absorption ``alpha`` dB/m each way; ``V`` the vertical pattern, -3 dB at the
aperture edges, zero outside). The phantom's material is box-filtered over each ray's
footprint (anti-aliased edges). Consecutive elevation samples form segments whose
energy is spread evenly over the range bins between their two ranges (no gaps
however few samples are used). Volume reverberation adds a uniform energy.

Speckle: each (bin, beam) cell gets a circular complex Gaussian amplitude of that
energy; beamforming is the coherent sum over neighbouring beam directions with the
amplitude beam pattern ``sqrt(P)``, ``P(d) = sinc^2(0.886 d / width)`` (main lobe,
-3 dB at +-width/2) with side lobes scaled to ``sidelobe_db`` out to 4 lobe widths
(the leakage to neighbour beams), and the pulse smooths along range. Complex receiver
noise is added at the input of the time-varied gain (so the noise floor rises with range
as the gain does) and the envelope quantised to uint8 (``64`` = an aluminium plate at
normal incidence and 0 dB gain), so in homogeneous regions the amplitude is
Rayleigh-distributed (speckle contrast ``std / mean = 0.52``).

References
----------
.. [1] R. J. Urick, *Principles of Underwater Sound*, 3rd ed., 1983 (sonar equation,
   spreading and absorption).
.. [2] J. W. Goodman, *Speckle Phenomena in Optics*, 2007 (fully developed speckle).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import cv2
import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from sonoptic.sim.geometry import (
    PhantomPlacement,
    Pose,
    beam_widths_rad,
    bearing_table_rad,
    mount_pose,
    range_table_m,
)
from sonoptic.sim.optical import box_coverage
from sonoptic.sim.scene import Mount, Rig, Sonar, Tank, Water
from sonoptic.sonar.frame import SonarFrame

__all__ = ["SONAR_UNIT_LEVEL", "SonarRender", "beam_pattern", "render_sonar"]

#: uint8 value of an echo of unit amplitude (aluminium, normal incidence, 0 dB gain).
SONAR_UNIT_LEVEL = 64.0

F32 = NDArray[np.float32]


def _sim_frame(data: NDArray[np.uint8] | F32, bearings: NDArray[np.float64],
               ranges: NDArray[np.float64], timestamp_ns: int,
               water: Water, sonar: Sonar) -> SonarFrame:
    """The simulated ping as a :class:`SonarFrame` with the sonar's true tables."""
    return SonarFrame(
        intensity=data,
        bearings_rad=bearings,
        ranges_m=ranges,
        timestamp_ns=int(timestamp_ns),
        sound_speed_mps=water.sound_speed_mps,
        frequency_hz=sonar.frequency_hz,
        beam_widths_rad=beam_widths_rad(sonar),
        vertical_aperture_rad=math.radians(sonar.vertical_aperture_deg),
        metadata={"source": "sonoptic.sim", "sensor": sonar.name,
                  "model": "BlueView-M900-2250-like (simulated)",
                  "tilt_deg": sonar.mount.tilt_deg, "gain_db": sonar.gain_db},
    )


def beam_pattern(offset_rad: NDArray[np.floating], width_rad: float | NDArray[np.floating],
                 *, sidelobe_db: float = -25.0) -> NDArray[np.float64]:
    """Horizontal power beam pattern (1 on axis, 0.5 at ``+-width/2``).

    ``sinc^2(0.886 offset / width)`` within the main lobe, side lobes of the same shape
    scaled so the first one peaks at ``sidelobe_db``, zero beyond 4 lobe widths.
    """
    x = 0.886 * np.asarray(offset_rad, dtype=np.float64) / np.asarray(width_rad)
    s = np.sinc(x) ** 2
    side_scale = 10 ** ((sidelobe_db + 13.26) / 10)
    out = np.where(np.abs(x) < 1.0, s, s * side_scale)
    return np.where(np.abs(x) <= 4.0, out, 0.0)


_NO_MOUNT = Mount((0.0, 0.0, 0.0))


def _unmounted(sonar: Sonar) -> Sonar:
    """The sonar without its mount: the cache key of what does not depend on the pose
    (beam matrices, speckle fields), so a servo move does not rebuild them."""
    return sonar if sonar.mount == _NO_MOUNT else dataclasses.replace(sonar, mount=_NO_MOUNT)


def _beam_matrix(sonar: Sonar) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """Amplitude (sqrt power) and power beamforming matrices (n_beams x n_beams)."""
    return _beam_matrix_cached(_unmounted(sonar))


@lru_cache(maxsize=8)
def _beam_matrix_cached(sonar: Sonar) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    b = bearing_table_rad(sonar)
    widths = beam_widths_rad(sonar)
    dtheta = np.gradient(b)
    n = b.size
    rows, cols, vals = [], [], []
    for j in range(n):
        reach = 4.0 * widths[j] / 0.886
        lo, hi = np.searchsorted(b, [b[j] - reach, b[j] + reach])
        k = np.arange(lo, hi)
        p = beam_pattern(b[k] - b[j], widths[j], sidelobe_db=sonar.sidelobe_db) * dtheta[k]
        p /= p.sum()
        rows.append(np.full(k.size, j))
        cols.append(k)
        vals.append(p)
    r, c, v = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
    power = sp.csr_matrix((v.astype(np.float32), (r, c)), shape=(n, n))
    amp = sp.csr_matrix((np.sqrt(v).astype(np.float32), (r, c)), shape=(n, n))
    return amp, power


@lru_cache(maxsize=8)
def _elevations(sonar: Sonar, n_samples: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    half = math.radians(sonar.vertical_aperture_deg) / 2
    phi = np.linspace(-half, half, n_samples)
    weight = np.exp2(-((phi / half) ** 2))  # -3 dB at the aperture edges
    return phi, weight


@dataclass(frozen=True)
class SonarRender:
    """Result of :func:`render_sonar`.

    Attributes
    ----------
    frame : SonarFrame
        The ping (uint8 intensity unless ``quantize=False``, then float32 amplitude in
        uint8 units).
    mask : ndarray (n_ranges, n_beams) bool
        Ground truth: cells whose beam-centre rays meet the phantom (footprint at least
        half on it) at that bin's range, within the vertical aperture.
    energy : ndarray (n_ranges, n_beams) float32
        Noise-free, speckle-free expected intensity after beamforming (uint8 units
        squared / 64**2).
    """

    frame: SonarFrame
    mask: NDArray[np.bool_]
    energy: F32


def _spread_segments(acc: NDArray[np.floating | np.integer], r_a: F32, r_b: F32,
                     w: NDArray[np.float32 | np.int32], beam: NDArray[np.intp],
                     r0: float, dr: float) -> None:
    """Add energy ``w`` of each segment evenly over the bins between ranges r_a, r_b
    (difference array along axis 0 of ``acc``, shape (n_bins + 1, n_beams))."""
    nb = acc.shape[0] - 1
    ia = np.floor((np.minimum(r_a, r_b) - r0) / dr + 0.5)
    ib = np.floor((np.maximum(r_a, r_b) - r0) / dr + 0.5)
    keep = (ib >= 0) & (ia <= nb - 1) & (w > 0) & np.isfinite(ia) & np.isfinite(ib)
    ia, ib, w, beam = ia[keep], ib[keep], w[keep], beam[keep]
    span_total = ib - ia + 1
    ia_c = np.clip(ia, 0, nb - 1).astype(np.intp)
    ib_c = np.clip(ib, 0, nb - 1).astype(np.intp)
    dens = w if acc.dtype.kind == "i" else (w / span_total)
    ncol = acc.shape[1]
    flat = acc.reshape(-1)
    np.add.at(flat, ia_c * ncol + beam, dens.astype(acc.dtype))
    np.add.at(flat, (ib_c + 1) * ncol + beam, -dens.astype(acc.dtype))


def _layer(acc: NDArray[np.floating | np.integer], r: F32, e: NDArray[np.float32 | np.int32],
           valid: NDArray[np.bool_], r0: float, dr: float) -> None:
    """Rasterise one surface layer: arrays (n_elev, n_beams) of range and energy."""
    n_el, n_beams = r.shape
    beam = np.broadcast_to(np.arange(n_beams), (n_el - 1, n_beams))
    seg_ok = valid[:-1] & valid[1:]
    w = 0.5 * (e[:-1] + e[1:])
    _spread_segments(acc, r[:-1][seg_ok], r[1:][seg_ok], w[seg_ok], beam[seg_ok], r0, dr)


def _cumsum_rows(a: NDArray[Any], dtype: type[np.generic]) -> NDArray[Any]:
    """``np.cumsum(a, axis=0, dtype=dtype)`` of a C-ordered 2-D array, row by row.

    NumPy accumulates along axis 0 with a stride of one row per element, which misses
    the cache on every step; adding whole rows is ~4x faster for (1500, 768).
    """
    out = np.array(a, dtype=dtype, order="C")
    for i in range(1, out.shape[0]):
        np.add(out[i], out[i - 1], out=out[i])
    return out


def render_sonar(
    sonar: Sonar,
    rig: Rig,
    tank: Tank,
    water: Water,
    placement: PhantomPlacement | None,
    *,
    rng: np.random.Generator | int | None = None,
    speckle: bool = True,
    noise: bool = True,
    quantize: bool = True,
    tvg: bool = True,
    n_elevation_samples: int | None = None,
    timestamp_ns: int = 0,
    fast: bool = False,
) -> SonarRender:
    """Render one sonar ping of the tank scene.

    Parameters
    ----------
    sonar : Sonar
        The sonar; its own ``mount`` places it on the rig (even when it is not
        ``rig.sonar``); ``rig`` gives the rig pose.
    rig, tank, water : scene objects
    placement : PhantomPlacement or None
        The phantom in the world (``None``: empty tank).
    rng : numpy Generator or int or None
        Randomness for speckle and noise (deterministic for a seed).
    speckle, noise : bool
        Multiplicative Rayleigh speckle; additive complex receiver noise.
    quantize : bool
        Return uint8 intensities (else float32 in the same units).
    tvg : bool
        Apply the time-varied gain (off: echoes fall with range as the physics says).
    n_elevation_samples : int, optional
        Override ``sonar.n_elevation_samples`` (fewer is faster; segments keep the
        range coverage gap-free).
    timestamp_ns : int
        Stamp of the frame.
    fast : bool
        Live mode (same physics, not the same random draws as the dataset path): the
        rays, tank-box hits and the beamformed, pulse-smoothed expected intensity of the
        empty tank are cached per sonar pose; each ping rasterises only the phantom's
        rays (its echo minus the tank echo it hides) in a small window, beamforms and
        smooths that window and adds it (the chain is linear, so the noise-free result
        equals the full render to float32 rounding). Speckle and noise come from fixed,
        pre-beamformed fields (made once per sonar, twice the frame size) read at a
        random offset each ping, multiplying the expected amplitude; same statistics
        and correlation, much less work per ping (neighbouring pings share speckle
        patterns shifted in place).

    Returns
    -------
    SonarRender
    """
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    if fast:
        return _render_sonar_live(sonar, rig, tank, water, placement, gen=gen,
                                  speckle=speckle, noise=noise, quantize=quantize, tvg=tvg,
                                  n_el=int(n_elevation_samples or sonar.n_elevation_samples),
                                  timestamp_ns=timestamp_ns)
    pose = mount_pose(rig, sonar.mount)
    bearings = bearing_table_rad(sonar)
    ranges = range_table_m(sonar)
    r0, dr = float(ranges[0]), float(ranges[1] - ranges[0])
    n_el = int(n_elevation_samples or sonar.n_elevation_samples)
    dirs, vw = _sonar_rays(sonar, pose, n_el)
    o = pose.translation
    alpha = water.absorption_db_per_m

    def gain(r: NDArray[np.floating]) -> NDArray[np.float64]:
        return _gain(r, alpha, tvg, sonar.tvg_exponent)

    nb = ranges.size
    acc = np.zeros((nb + 1, bearings.size), dtype=np.float32)
    geo = np.zeros((nb + 1, bearings.size), dtype=np.int32)

    # --- tank box
    t_box, sig_box, cos_box = _tank_hits(dirs, o, tank)

    cov = np.zeros(dirs.shape[:2], dtype=np.float32)
    if placement is not None:
        t_p, ok, cov, e_ph = _phantom_rays(dirs, o, placement, t_box, vw, gain, dr)
        _layer(acc, t_p, e_ph.astype(np.float32), ok, r0, dr)
        on = ok & (cov >= 0.5)
        _layer(geo, t_p, on.astype(np.int32), on, r0, dr)
        # single rays (segments of one) so isolated hits still mark their bin
        ib = np.floor((t_p[on] - r0) / dr + 0.5).astype(np.intp)
        jj = np.broadcast_to(np.arange(bearings.size), on.shape)[on]
        good = (ib >= 0) & (ib < nb)
        np.add.at(geo, (ib[good], jj[good]), 1)
        np.add.at(geo, (ib[good] + 1, jj[good]), -1)
    box_ok = np.isfinite(t_box)
    e_box = (1.0 - cov) * sig_box * cos_box ** 2 * vw * gain(np.where(box_ok, t_box, 1.0)) / dr
    _layer(acc, np.where(box_ok, t_box, 1e6).astype(np.float32), e_box.astype(np.float32),
           box_ok, r0, dr)

    energy = _cumsum_rows(acc[:-1], np.float64).astype(np.float32)
    np.maximum(energy, 0.0, out=energy)
    # volume reverberation: uniform after the TVG, falling as r**-2 without it
    energy += (water.volume_backscatter * float(np.sum(vw)) * gain(ranges)).astype(
        np.float32)[:, None]
    mask = _cumsum_rows(geo[:-1], np.int32) > 0  # counts of a few rays: int32 is ample

    # receiver noise enters before the TVG: its level rises with the gain (amplitude
    # factor sqrt(r ** tvg * 10 ** (2 alpha r / 10)), 1 without TVG)
    noise_amp = (np.float32(sonar.noise_level) * _tvg_amplitude(sonar, alpha, tvg)
                 )[:, None]
    amp_m, pow_m = _beam_matrix(sonar)
    sig_bins = sonar.range_resolution_bins
    expected = (pow_m @ energy.T).T
    if sig_bins > 0:
        expected = _smooth_range(expected, sig_bins, power=True)
    if speckle:
        z = np.sqrt(energy / 2)
        re = z * gen.standard_normal(z.shape, dtype=np.float32)
        im = z * gen.standard_normal(z.shape, dtype=np.float32)
        re = np.asarray((amp_m @ re.T).T, dtype=np.float32)
        im = np.asarray((amp_m @ im.T).T, dtype=np.float32)
        if sig_bins > 0:
            re = _smooth_range(re, sig_bins, power=False)
            im = _smooth_range(im, sig_bins, power=False)
    else:
        re = np.sqrt(np.maximum(expected, 0)).astype(np.float32)
        im = np.zeros_like(re)
    if noise and sonar.noise_level > 0:
        s = noise_amp / np.float32(math.sqrt(2))
        re = re + s * gen.standard_normal(re.shape, dtype=np.float32)
        im = im + s * gen.standard_normal(im.shape, dtype=np.float32)
    g = np.float32(SONAR_UNIT_LEVEL * 10 ** (sonar.gain_db / 20))
    amp = np.sqrt(re * re + im * im) * g
    data: NDArray[np.uint8] | F32
    if quantize:
        data = np.clip(np.rint(amp), 0, 255).astype(np.uint8)
    else:
        data = amp.astype(np.float32)
    frame = _sim_frame(data, bearings, ranges, timestamp_ns, water, sonar)
    return SonarRender(frame, mask, np.asarray(expected, dtype=np.float32) * g * g)


def _sonar_rays(sonar: Sonar, pose: Pose, n_el: int) -> tuple[F32, NDArray[np.float64]]:
    """Unit ray directions (n_el, n_beams, 3) in the world and the elevation weights
    ``V(phi) dphi`` (n_el, 1)."""
    bearings = bearing_table_rad(sonar)
    phi, vweight = _elevations(sonar, n_el)
    dphi = float(phi[1] - phi[0])
    cphi, sphi = np.cos(phi)[:, None], np.sin(phi)[:, None]
    dirs_s = np.stack(np.broadcast_arrays(cphi * np.sin(bearings)[None, :],
                                          cphi * np.cos(bearings)[None, :], sphi), axis=-1)
    dirs = (dirs_s @ pose.rotation.T).astype(np.float32)  # unit vectors (n_el, n_beams, 3)
    return dirs, (vweight * dphi)[:, None]


def _gain(r: NDArray[np.floating], alpha: float, tvg: bool, tvg_exponent: float
          ) -> NDArray[np.float64]:
    """Two-way spreading and absorption, times the time-varied gain when ``tvg``."""
    loss = r.astype(np.float64) ** -2.0 * 10 ** (-2 * alpha * r / 10)
    if tvg:
        loss = loss * r.astype(np.float64) ** tvg_exponent * 10 ** (2 * alpha * r / 10)
    return loss


def _phantom_rays(dirs: F32, o: NDArray[np.float64], placement: PhantomPlacement,
                  t_box: NDArray[np.float64], vw: NDArray[np.float64],
                  gain: Callable[[NDArray[np.floating]], NDArray[np.float64]], dr: float
                  ) -> tuple[F32, NDArray[np.bool_], F32, NDArray[np.float64]]:
    """Per ray: range to the phantom (1e6 where missed), hit flag, footprint coverage
    and echo energy per range bin."""
    n = placement.n
    denom = dirs @ n.astype(np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_hit = ((placement.centre - o) @ n) / denom
    ok = np.isfinite(t_hit) & (t_hit > 0) & (t_hit < t_box)
    t_p = np.where(ok, t_hit, 1e6).astype(np.float32)
    p = o.astype(np.float32) + dirs * t_p[..., None]
    rel = p - placement.centre.astype(np.float32)
    pu = rel @ placement.u.astype(np.float32)
    pv = rel @ placement.v.astype(np.float32)
    gu_e, gu_b = np.gradient(pu)
    gv_e, gv_b = np.gradient(pv)
    hu = 0.5 * (np.abs(gu_b) + np.abs(gu_e))
    hv = 0.5 * (np.abs(gv_b) + np.abs(gv_e))
    cu = box_coverage(pu, hu, placement.breaks_u)
    cv = box_coverage(pv, hv, placement.breaks_v)
    cu[:, ~ok] = 0
    cos_inc = np.abs(denom).astype(np.float64)
    sig_t, exp_t = _acoustic_tables(placement)
    sig_ph = np.zeros(dirs.shape[:2])
    for i in range(sig_t.shape[0]):
        for j in range(sig_t.shape[1]):
            sig_ph += cv[i] * cu[j] * (sig_t[i, j] * cos_inc ** exp_t[i, j])
    cov = cv.sum(0) * cu.sum(0)
    e_ph = sig_ph * vw * gain(np.where(ok, t_p, 1.0)) / dr
    return t_p, ok, cov, e_ph


def _tank_hits(dirs: F32, o: NDArray[np.float64], tank: Tank
               ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Range to the tank box along each ray, the backscatter and the incidence cosine
    of the face hit (``inf`` / 0 where none)."""
    hw = tank.width_m / 2
    lo = np.array([-hw, 0.0, -tank.depth_m])
    hi = np.array([hw, tank.length_m, 0.0])
    t_box = np.full(dirs.shape[:2], np.inf)
    normal_box = np.zeros(dirs.shape, dtype=np.float32)
    sig_box = np.zeros(dirs.shape[:2])
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis in range(3):
            d = dirs[..., axis].astype(np.float64)
            t = np.where(d > 0, (hi[axis] - o[axis]) / d, (lo[axis] - o[axis]) / d)
            t = np.where(np.isfinite(t) & (t > 0), t, np.inf)
            better = t < t_box
            t_box = np.where(better, t, t_box)
            nvec = np.zeros(3, dtype=np.float32)
            nvec[axis] = 1.0
            normal_box = np.where(better[..., None], nvec, normal_box)
            surf = (tank.walls if axis < 2 else None)
            if axis == 2:
                sig = np.where(d > 0, tank.surface.backscatter, tank.floor.backscatter)
            else:
                sig = np.full(d.shape, surf.backscatter if surf else 0.0)
            sig_box = np.where(better, sig, sig_box)
    cos_box = np.abs(np.sum(dirs * normal_box, axis=-1)).astype(np.float64)
    return t_box, sig_box, cos_box


@lru_cache(maxsize=16)
def _tvg_amplitude(sonar: Sonar, alpha_db_per_m: float, tvg: bool) -> F32:
    """Amplitude gain of the time-varied gain per range bin (ones when ``tvg`` is off)."""
    r = range_table_m(sonar)
    if not tvg:
        return np.ones(r.size, dtype=np.float32)
    return np.sqrt(r**sonar.tvg_exponent * 10 ** (2 * alpha_db_per_m * r / 10)).astype(np.float32)


def _speckle_tiles(sonar: Sonar) -> tuple[NDArray[np.complex64], NDArray[np.complex64]]:
    """Unit-power complex speckle (beamformed, pulse-smoothed) and receiver-noise fields
    of twice the frame size, for :func:`render_sonar` ``fast=True``."""
    return _speckle_tiles_cached(_unmounted(sonar))


@lru_cache(maxsize=4)
def _speckle_tiles_cached(sonar: Sonar) -> tuple[NDArray[np.complex64],
                                                 NDArray[np.complex64]]:
    gen = np.random.default_rng(0x50A)
    nb, nbeam = 2 * sonar.n_ranges, sonar.n_beams
    amp_m, _ = _beam_matrix(sonar)
    parts: list[F32] = []
    for _ in range(2):
        z0 = gen.standard_normal((nb, nbeam), dtype=np.float32) / np.float32(math.sqrt(2))
        z = np.asarray((amp_m @ z0.T).T, dtype=np.float32)
        if sonar.range_resolution_bins > 0:
            z = _smooth_range(z, sonar.range_resolution_bins, power=False)
        parts.append(z)
    speck = (parts[0] + 1j * parts[1]).astype(np.complex64)
    speck = np.concatenate([speck, speck[:, ::-1]], axis=1)
    speck /= np.sqrt(np.mean(np.abs(speck) ** 2))
    shape: tuple[int, ...] = speck.shape
    noise = ((gen.standard_normal(shape, dtype=np.float32)
              + 1j * gen.standard_normal(shape, dtype=np.float32)) / math.sqrt(2)
             ).astype(np.complex64)
    return speck, noise


def _smooth_range(a: F32, sigma_bins: float, *, power: bool) -> F32:
    """Gaussian smoothing along axis 0 (range); ``power`` keeps a uniform field's value
    for intensities, otherwise the kernel is normalised in energy (sum of squares 1)."""
    half = max(1, int(math.ceil(3 * sigma_bins)))
    x = np.arange(-half, half + 1, dtype=np.float64)
    k = np.exp(-0.5 * (x / sigma_bins) ** 2)
    if power:
        k = k**2
        k /= k.sum()
    else:
        k /= math.sqrt(np.sum(k**2))
    # cv2 stubs type filter2D() as a generic MatLike; ddepth=-1 keeps float32
    return np.asarray(cv2.filter2D(np.ascontiguousarray(a, dtype=np.float32), -1,
                                   k.astype(np.float32).reshape(-1, 1),
                                   borderType=cv2.BORDER_REFLECT), dtype=np.float32)


def _acoustic_tables(placement: PhantomPlacement) -> tuple[NDArray[np.float64],
                                                           NDArray[np.float64]]:
    """Backscatter and incidence exponent per cell, rows bottom to top (as breaks_v)."""
    ph = placement.phantom
    codes = placement.cell_codes()[::-1]
    sig = np.empty(codes.shape)
    ex = np.empty(codes.shape)
    for (i, j), ch in np.ndenumerate(codes):
        if ch == "F":
            sig[i, j], ex[i, j] = ph.frame_backscatter, 2.0
        else:
            m = ph.material(ch)
            sig[i, j], ex[i, j] = m.backscatter, m.incidence_exponent
    return sig, ex


# ---------------------------------------------------------------------------- live mode
#
# Everything of a ping that does not depend on the phantom (rays, tank-box hits, the
# beamformed, pulse-smoothed expected intensity of the empty tank, the TVG noise level)
# is cached per sonar pose; a ping then rasterises only the phantom's rays (its echo
# minus the box echo it hides) into a small window, beamforms and smooths that window
# (the chain is linear) and adds it to the cached empty-tank intensity. Speckle and
# noise are fixed fields read at random offsets.


@dataclass(frozen=True)
class _LiveStatic:
    dirs: F32                      # (n_el, n_beams, 3) world ray directions
    origin: NDArray[np.float64]    # sonar position in the world
    vw: NDArray[np.float64]        # (n_el, 1) elevation weights
    t_box: NDArray[np.float64]     # (n_el, n_beams) range to the tank box (inf: none)
    t_box32: F32                   # same, 1e6 where none (as rasterised)
    box_ok: NDArray[np.bool_]
    e_box: NDArray[np.float64]     # (n_el, n_beams) box echo energy per bin, unoccluded
    expected: F32                  # (n_ranges, n_beams) empty-tank expected intensity
    sqrt_expected: F32             # its square root (amplitude)
    energy: F32                    # expected * g**2 (SonarRender.energy of the empty tank)
    pow_band: int                  # half bandwidth (beams) of the power beam matrix


_LIVE_CACHE: dict[tuple[Any, ...], _LiveStatic] = {}
_LIVE_CACHE_SIZE = 4


def _live_static(sonar: Sonar, rig: Rig, tank: Tank, water: Water, n_el: int,
                 tvg: bool) -> _LiveStatic:
    """The phantom-independent part of a live ping (cached per sonar pose)."""
    pose = mount_pose(rig, sonar.mount)
    key = (sonar, tank, water, n_el, tvg, pose.rotation.tobytes(), pose.translation.tobytes())
    hit = _LIVE_CACHE.get(key)
    if hit is not None:
        return hit
    dirs, vw = _sonar_rays(sonar, pose, n_el)
    o = pose.translation
    t_box, sig_box, cos_box = _tank_hits(dirs, o, tank)
    box_ok = np.isfinite(t_box)
    ranges = range_table_m(sonar)
    dr = float(ranges[1] - ranges[0])
    e_box = sig_box * cos_box ** 2 * vw * _gain(np.where(box_ok, t_box, 1.0),
                                                water.absorption_db_per_m, tvg,
                                                sonar.tvg_exponent) / dr
    empty = render_sonar(sonar, rig, tank, water, None, speckle=False, noise=False,
                         quantize=False, tvg=tvg, n_elevation_samples=n_el)
    g2 = np.float32(SONAR_UNIT_LEVEL * 10 ** (sonar.gain_db / 20)) ** 2
    expected = np.maximum(empty.energy / g2, 0).astype(np.float32)
    _, pow_m = _beam_matrix(sonar)
    coo = pow_m.tocoo()
    band = int(np.max(np.abs(coo.row - coo.col))) if coo.nnz else 0
    st = _LiveStatic(dirs, o, vw, t_box, np.where(box_ok, t_box, 1e6).astype(np.float32),
                     box_ok, e_box, expected, np.sqrt(expected), expected * g2, band)
    for a in (st.dirs, st.t_box, st.t_box32, st.box_ok, st.e_box, st.expected,
              st.sqrt_expected, st.energy):
        a.setflags(write=False)
    if len(_LIVE_CACHE) >= _LIVE_CACHE_SIZE:
        _LIVE_CACHE.pop(next(iter(_LIVE_CACHE)))
    _LIVE_CACHE[key] = st
    return st


def _segments(r: F32, e: NDArray[np.floating], valid: NDArray[np.bool_]
              ) -> tuple[F32, F32, NDArray[np.float64], NDArray[np.intp]]:
    """The segments of one surface layer (as :func:`_layer`): ranges, energy, beam."""
    n_el, n_beams = r.shape
    beam = np.broadcast_to(np.arange(n_beams), (n_el - 1, n_beams))
    seg_ok = valid[:-1] & valid[1:]
    w = 0.5 * (e[:-1] + e[1:])
    seg_ok &= w != 0
    return r[:-1][seg_ok], r[1:][seg_ok], w[seg_ok].astype(np.float64), beam[seg_ok]


def _spread_window(r_a: F32, r_b: F32, w: NDArray[np.float64], beam: NDArray[np.intp],
                   r0: float, dr: float, nb: int, *, count: bool = False
                   ) -> tuple[int, int, NDArray[np.float64]] | None:
    """:func:`_spread_segments` + the range cumulative sum, on the smallest window:
    ``(row0, col0, block)`` with ``block`` the per-bin values of rows ``row0..`` and
    beams ``col0..`` (None when nothing lands)."""
    ia = np.floor((np.minimum(r_a, r_b) - r0) / dr + 0.5)
    ib = np.floor((np.maximum(r_a, r_b) - r0) / dr + 0.5)
    keep = (ib >= 0) & (ia <= nb - 1) & np.isfinite(ia) & np.isfinite(ib)
    if not count:
        keep &= w != 0
    if not np.any(keep):
        return None
    ia, ib, w, beam = ia[keep], ib[keep], w[keep], beam[keep]
    ia_c = np.clip(ia, 0, nb - 1).astype(np.intp)
    ib_c = np.clip(ib, 0, nb - 1).astype(np.intp)
    dens = w if count else w / (ib - ia + 1)
    row0, row1 = int(ia_c.min()), int(ib_c.max()) + 1
    col0, col1 = int(beam.min()), int(beam.max()) + 1
    acc = np.zeros((row1 - row0 + 1, col1 - col0), dtype=np.float64)
    np.add.at(acc, (ia_c - row0, beam - col0), dens)
    np.add.at(acc, (ib_c + 1 - row0, beam - col0), -dens)
    return row0, col0, np.cumsum(acc[:-1], axis=0)


def _live_tiles(sonar: Sonar, alpha_db_per_m: float, tvg: bool
                ) -> tuple[F32, F32, F32, F32]:
    """Speckle (real, imaginary; twice the frame size) and receiver noise already
    scaled by the TVG noise level (real, imaginary; two frames stacked in range, so
    it is read at a range offset of 0 or ``n_ranges``) as contiguous float32 planes."""
    return _live_tiles_cached(_unmounted(sonar), float(alpha_db_per_m), bool(tvg))


@lru_cache(maxsize=4)
def _live_tiles_cached(sonar: Sonar, alpha: float, tvg: bool) -> tuple[F32, F32, F32, F32]:
    speck, noise = _speckle_tiles(sonar)
    na = np.float32(sonar.noise_level) * _tvg_amplitude(sonar, alpha, tvg)
    na2 = np.concatenate([na, na])[:, None]
    out = (np.ascontiguousarray(speck.real), np.ascontiguousarray(speck.imag),
           np.ascontiguousarray(noise.real * na2, dtype=np.float32),
           np.ascontiguousarray(noise.imag * na2, dtype=np.float32))
    for a in out:
        a.setflags(write=False)
    return out


def _render_sonar_live(sonar: Sonar, rig: Rig, tank: Tank, water: Water,
                       placement: PhantomPlacement | None, *, gen: np.random.Generator,
                       speckle: bool, noise: bool, quantize: bool, tvg: bool, n_el: int,
                       timestamp_ns: int) -> SonarRender:
    """``render_sonar(..., fast=True)``: the live ping (see the section comment)."""
    st = _live_static(sonar, rig, tank, water, n_el, tvg)
    bearings = bearing_table_rad(sonar)
    ranges = range_table_m(sonar)
    r0, dr = float(ranges[0]), float(ranges[1] - ranges[0])
    nb, nbeam = ranges.size, bearings.size
    g = np.float32(SONAR_UNIT_LEVEL * 10 ** (sonar.gain_db / 20))
    sq = st.sqrt_expected
    energy = st.energy
    mask = np.zeros((nb, nbeam), dtype=bool)
    if placement is not None:
        alpha = water.absorption_db_per_m

        def gain(r: NDArray[np.floating]) -> NDArray[np.float64]:
            return _gain(r, alpha, tvg, sonar.tvg_exponent)

        t_p, ok, cov, e_ph = _phantom_rays(st.dirs, st.origin, placement, st.t_box, st.vw,
                                           gain, dr)
        # the phantom's echo, minus the tank echo it hides (linear in the energy)
        sa, sb, sw, sj = _segments(t_p, e_ph, ok)
        ba, bb, bw, bj = _segments(st.t_box32, -(cov * st.e_box), st.box_ok)
        win = _spread_window(np.concatenate([sa, ba]), np.concatenate([sb, bb]),
                             np.concatenate([sw, bw]), np.concatenate([sj, bj]), r0, dr, nb)
        if win is not None:
            row0, col0, block = win
            _, pow_m = _beam_matrix(sonar)
            c0 = max(0, col0 - st.pow_band)
            c1 = min(nbeam, col0 + block.shape[1] + st.pow_band)
            # a sparse product: a dense one goes through BLAS, whose threads spin for
            # tens of ms on a loaded machine
            sub = pow_m[c0:c1, col0:col0 + block.shape[1]]
            delta = np.ascontiguousarray((sub @ block.T.astype(np.float32)).T,
                                         dtype=np.float32)
            sig_bins = sonar.range_resolution_bins
            if sig_bins > 0:
                half = max(1, int(math.ceil(3 * sig_bins)))
                top, bot = min(half, row0), min(half, nb - row0 - delta.shape[0])
                delta = np.pad(delta, ((top, bot), (0, 0)))
                row0 -= top
                delta = _smooth_range(delta, sig_bins, power=True)
            rows = slice(row0, row0 + delta.shape[0])
            e_win = np.maximum(st.expected[rows, c0:c1] + delta, 0)
            energy = st.energy.copy()
            energy[rows, c0:c1] = e_win * (g * g)
            sq = st.sqrt_expected.copy()
            sq[rows, c0:c1] = np.sqrt(e_win)
        on = ok & (cov >= 0.5)
        ga, gb, gw, gj = _segments(t_p, on.astype(np.float64), on)
        # single rays (segments of one) so isolated hits still mark their bin
        one = t_p[on]
        gwin = _spread_window(np.concatenate([ga, one]), np.concatenate([gb, one]),
                              np.ones(ga.size + one.size),
                              np.concatenate([gj, np.broadcast_to(np.arange(nbeam),
                                                                  on.shape)[on]]),
                              r0, dr, nb, count=True)
        if gwin is not None:
            grow, gcol, gblock = gwin
            mask[grow:grow + gblock.shape[0], gcol:gcol + gblock.shape[1]] = gblock > 0.5
    sr, si, nr, ni = _live_tiles(sonar, water.absorption_db_per_m, tvg)
    if speckle:
        i0 = int(gen.integers(0, sr.shape[0] - nb + 1))
        j0 = int(gen.integers(0, sr.shape[1] - nbeam + 1))
        re = cv2.multiply(sq, sr[i0:i0 + nb, j0:j0 + nbeam])
        im = cv2.multiply(sq, si[i0:i0 + nb, j0:j0 + nbeam])
    else:
        re, im = sq.copy(), np.zeros_like(sq)
    if noise and sonar.noise_level > 0:
        i1 = nb * int(gen.integers(0, 2))
        j1 = int(gen.integers(0, nr.shape[1] - nbeam + 1))
        cv2.add(re, nr[i1:i1 + nb, j1:j1 + nbeam], dst=re)
        cv2.add(im, ni[i1:i1 + nb, j1:j1 + nbeam], dst=im)
    amp = cv2.magnitude(re, im)
    data: NDArray[np.uint8] | F32
    if quantize:
        data = np.asarray(cv2.convertScaleAbs(amp, alpha=float(g)), dtype=np.uint8)
    else:
        data = np.asarray(amp * g, dtype=np.float32)
    frame = _sim_frame(data, bearings, ranges, timestamp_ns, water, sonar)
    return SonarRender(frame, mask, energy)
