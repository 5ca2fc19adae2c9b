"""Optical corners in turbid water: the frame band's lit model and the lighting bias in
``sigma_px`` (issue #10)."""

from __future__ import annotations

import numpy as np

from sonoptic.calibration import optical_corners as oc
from sonoptic.calibration.optical_corners import detect_optical_corners
from sonoptic.sim import PhantomPose, Scene, simulate_pose
from sonoptic.sim.scene import WATER_PRESETS


def _lit_band_image(noise: float) -> tuple[np.ndarray, float, float]:
    """A frame band (background | frame | plate, 20 px wide) under a lighting gradient
    (+0.3 of the level per 100 px), blurred over 15 px, veiled and noisy."""
    import cv2

    h, w, x0, sep, sigma = 160, 240, 110.3, 20.0, 15.0
    xx = np.arange(w, dtype=np.float64)
    light = 1.0 + 0.003 * (xx - x0)

    def cover(a: float) -> np.ndarray:
        return np.clip(xx + 0.5 - a, 0.0, 1.0)[:, None]

    f1, f2 = cover(x0), cover(x0 + sep)
    albedo = ((1 - f1) * np.array([0.05, 0.25, 0.2]) + (f1 - f2) * np.array([0.5, 0.55, 0.6])
              + f2 * np.array([0.1, 0.5, 0.15]))
    row = (albedo * light[:, None]).astype(np.float32)
    img = np.ascontiguousarray(np.broadcast_to(row[None], (h, w, 3)))
    img = cv2.GaussianBlur(img, (0, 0), sigma, borderType=cv2.BORDER_REFLECT) + 0.1
    img = np.clip(img + np.random.default_rng(0).normal(0, noise, img.shape), 0, 1)
    return img.astype(np.float32), x0, sep


def test_frame_band_fit_models_the_lighting_gradient_in_turbid_blur():
    """The tied frame band under a lighting gradient in 15 px blur: the constant-level
    band model puts its first edge 0.78 px off; with ``ramp`` (a ramp and one lit-slope
    term at the band's middle, as the detector uses from ``_RAMP_ABOVE`` px of blur)
    0.11 px."""
    img, x0, sep = _lit_band_image(0.002)
    ys = np.arange(40.0, 121.0, 10.0)
    centre = np.stack([np.full(ys.size, 110.0), ys], axis=1)
    normal = np.tile([1.0, 0.0], (ys.size, 1))
    lo, hi = np.full(ys.size, -45.0), np.full(ys.size, 45.0 + sep)
    errs = {}
    for ramp in (False, True):
        off, se, snr = oc._fit_band(img, centre, normal, lo, hi, np.full(ys.size, sep),
                                    sigma=15.0, along=3, ramp=ramp)
        assert np.all(np.isfinite(off)) and np.all(snr > 10) and np.all(se < 0.5)
        errs[ramp] = float(np.median(110.0 + off - x0))
    assert abs(errs[True]) < 0.2
    assert abs(errs[False]) > 0.5     # the constant-level model's bias
    assert oc._RAMP_ABOVE <= 15.0


def test_optical_corners_sigma_covers_the_lighting_bias_below_the_lit_model():
    """Turbid water at 3 m, 1280 x 720: the edges are blurred over 8-12 px, below the lit
    profile model, and the constant-level profiles carry the lighting gradient's bias.
    Without it in ``sigma_px`` 87 % of the coordinates were within 2 sigma (0.88 / 0.87);
    with it 97 %. Corners and positions are those of the fit (only ``sigma_px`` grows)."""
    scene = Scene(water=WATER_PRESETS["turbid"])
    fr = simulate_pose(scene, PhantomPose(depth_m=1.2, distance_m=3.0, rotation_deg=30.0),
                       seed=4, camera_size=(1280, 720), n_elevation_samples=4)
    pulls, n_found, n_vis = [], 0, 0
    for cam in ("camera1", "camera2"):
        truth = {c["id"]: np.asarray(c["cameras"][cam]["uv"]) for c in fr.truth["corners"]
                 if c["optical"] and c["cameras"][cam]["visible"]}
        res = detect_optical_corners(fr.images[cam])
        n_vis += len(truth)
        for k, cid in enumerate(res.ids):
            if cid in truth:
                n_found += 1
                pulls.extend((np.abs(res.uv[k] - truth[cid]) / res.sigma_px[k]).tolist())
    assert n_found >= 0.9 * n_vis
    assert np.mean(np.asarray(pulls) <= 2.0) >= 0.93


def test_lighting_bias_only_in_turbid_blur():
    """The bias term is zero below 8 px of blur (the tank and harbour sets reach 7.5 px)
    and wherever the profiles were fitted with the lit model (from ``_RAMP_ABOVE``)."""
    assert oc._lit_bias_px(None, 100.0, ramp=False) == 0.0
    assert oc._lit_bias_px(7.9, 60.0, ramp=False) == 0.0
    assert oc._lit_bias_px(10.0, 100.0, ramp=True) == 0.0
    assert abs(oc._lit_bias_px(10.0, 100.0, ramp=False) - 0.4) < 1e-12
    # the switch is the grid pass's own: profiles fitted without the lit model keep the
    # bias even when the blur measured by that pass reaches the lit model's threshold
    assert oc._lit_bias_px(oc._RAMP_ABOVE, 100.0, ramp=False) > 0.5


def test_lit_passes_keep_a_physical_blur(monkeypatch):
    """Turbid water at 5 m, 1280 x 720 (edges blurred over ~17 px: the lit profile
    model): the lit model's free single-edge blurs ran away to the ``_MAX_BLUR_PX``
    clamp (40 px; main: 17.2 -> 40) and that blur then fixed the frame band's fit and the
    next pass. Every lit pass must now keep a blur within ``_LIT_BLUR_RUNAWAY`` of the one
    it started from, near the physical ``fx * 3 mrad/m * d``."""
    scene = Scene(water=WATER_PRESETS["turbid"])
    fr = simulate_pose(scene, PhantomPose(depth_m=1.2, distance_m=5.0, rotation_deg=15.0),
                       seed=4, camera_size=(1280, 720), n_elevation_samples=4)
    seen: list[tuple[float, float | None]] = []
    real = oc._grid_profiles

    def spy(*a, **k):
        prof = real(*a, **k)
        if k.get("blur_init") is not None and k["blur_init"] >= oc._RAMP_ABOVE:
            seen.append((k["blur_init"], prof.blur))
        return prof

    monkeypatch.setattr(oc, "_grid_profiles", spy)
    detect_optical_corners(fr.images["camera1"])
    assert seen, "no grid pass ran the lit profile model"
    cam = next(c for c in scene.rig.cameras if c.name == "camera1")
    physical = cam.fx * 1280 / cam.width * 3e-3 * 5.0       # ~19 px at the phantom
    for start, got in seen:
        assert got is not None and got <= getattr(oc, "_LIT_BLUR_RUNAWAY", 1.5) * start
        assert 0.6 * physical < got < 1.4 * physical
