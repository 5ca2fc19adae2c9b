"""The view's lighting field and its lit-step terms on the constant-level edge fits
(issue #10: the harbour rig's focal-length bias)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from sonoptic.calibration import optical_corners as oc
from sonoptic.calibration.model import CalibrationError
from sonoptic.calibration.optical_lighting import fit_light_field
from sonoptic.calibration.phantom import TargetModel
from sonoptic.sim.scene import Phantom

_SIGMA = 6.0          # px, the harbour rig's forward-scatter blur at 5 m
_SCALE = 200.0        # px per metre of the plane (a plate: 70.5 px; every edge on a 1/4 px)
_H = np.array([-0.6, 0.15])  # lighting gradient per metre of the plane (u, v)


def _hom() -> np.ndarray:
    # plane (metres, v up) -> pixels: fronto-parallel, the phantom's centre at (300, 260)
    return np.array([[_SCALE, 0.0, 300.0], [0.0, -_SCALE, 260.0], [0.0, 0.0, 1.0]])


def _lit_phantom(noise: float = 0.0) -> np.ndarray:
    """The phantom lit by ``L = 1 + H . p`` BEFORE a Gaussian blur (the rig's lights and
    the attenuation), with an additive veil ramp after it, linear RGB float32."""
    model = TargetModel(Phantom())
    h, w, sup = 520, 600, 4  # rendered 4x finer, then averaged over each pixel
    up = np.array([[sup, 0.0, 0.5 * (sup - 1)], [0.0, sup, 0.5 * (sup - 1)], [0, 0, 1.0]])
    hi = np.linalg.inv(up @ _hom())
    yy, xx = np.mgrid[0:h * sup, 0:w * sup].astype(np.float64)
    pu = hi[0, 0] * xx + hi[0, 2]
    pv = hi[1, 1] * yy + hi[1, 2]
    j = np.clip(np.searchsorted(model.breaks_u, pu), 0, model.cells.shape[1] - 1)
    i = np.clip(np.searchsorted(-model.breaks_v_top_down, -pv), 0, model.cells.shape[0] - 1)
    ph = model.phantom
    colour = {m.code: m.albedo_rgb for m in ph.materials}
    colour["F"] = ph.frame_albedo_rgb
    colour["~"] = (0.02, 0.12, 0.10)
    colour["A"] = (0.02, 0.10, 0.09)  # the water behind the clear plates
    table = np.array([colour[str(c)] for c in model.cells.ravel()]).reshape(
        *model.cells.shape, 3)
    alb = table[i, j]
    light = (1.0 + _H[0] * pu + _H[1] * pv)[..., None]
    clear = np.isin(model.cells[i, j], ["A", "~"])[..., None]
    direct = (0.6 * np.where(clear, alb, alb * light)).astype(np.float32)  # no clipping
    img = cv2.GaussianBlur(direct, (0, 0), _SIGMA * sup, borderType=cv2.BORDER_REFLECT)
    img = img + (0.03 + 0.01 * pv)[..., None].astype(np.float32)
    img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    if noise:
        img = img + np.random.default_rng(1).normal(0, noise, img.shape).astype(np.float32)
    return np.clip(img, 0, 1).astype(np.float32)


def test_light_field_recovers_the_lighting_gradient():
    """One field per view from the plates' interiors: the opaque plates' level gradient
    is albedo times the light's gradient plus the veil's."""
    model = TargetModel(Phantom())
    field = fit_light_field(model, _lit_phantom(noise=0.005), _hom())
    assert field is not None
    for code in ("R", "G", "B", "F"):
        rho = np.asarray(model.phantom.material(code).albedo_rgb if code != "F"
                         else model.phantom.frame_albedo_rgb)
        want = np.stack([0.6 * rho * _H[0], 0.6 * rho * _H[1] + 0.01])
        np.testing.assert_allclose(field.grad[code], want, atol=0.006)


def _edge_offset(img: np.ndarray, light: bool, u_m: float, v_m: float) -> float:
    """The single-edge fit's offset from the true vertical plate edge at plane (u, v)."""
    model = TargetModel(Phantom())
    hom = _hom()
    x = hom @ np.array([u_m, v_m, 1.0])
    centre = x[None, :2] / x[2]
    normal = np.array([[1.0, 0.0]])
    start = np.zeros((1, 1))
    lo, hi = np.array([-20.0]), np.array([20.0])
    nuis = None
    if light:
        field = fit_light_field(model, img, hom)
        assert field is not None
        nuis = field.nuisance(model, centre, normal, start, _SIGMA, lo, hi)
    off, _se, _snr, _sig = oc._fit_steps(img, centre, normal, lo, hi, start,
                                         sigma_init=_SIGMA, along=20, nuisance=nuis)
    return float(off[0])


def test_lit_step_terms_remove_the_lighting_bias_of_constant_level_fits():
    """A constant-level blurred step fitted to a lit edge (6 px blur, the light changing
    by -60 %/m along the normal, a veil ramp) is biased by its response to the lit-step
    terms (0.22-0.41 px here); with the field's terms with known coefficients taken off
    the profile the edge is where it is (<= 0.001 px). Opaque | opaque edges and those
    with a clear plate (the water behind it, not lit like a plate): rows "RGBA" and
    "ARGB"."""
    img = _lit_phantom()
    model = TargetModel(Phantom())
    bu, bv = model.breaks_u, model.breaks_v_top_down
    for row in (1, 4):
        v_m = 0.5 * (bv[row] + bv[row + 1])
        for u_m in bu[2:5]:
            before = _edge_offset(img, False, u_m, v_m)
            after = _edge_offset(img, True, u_m, v_m)
            assert abs(before) > 0.15, (row, u_m, before)
            assert abs(after) < 0.01, (row, u_m, before, after)


def test_light_field_gives_no_gradient_it_cannot_determine():
    """A view of only the top-right quadrant (red and blue plates, whose green albedos
    0.08 / 0.12 are alike): the frame's and the green plates' gradients would be
    extrapolated far through their albedo (errors as large as the gradient itself), so
    they get none and keep the plain fit; every gradient given is right."""
    model = TargetModel(Phantom())
    img = _lit_phantom(noise=0.005)[0:262, 298:600]
    hom = np.array([[1.0, 0.0, -298.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]) @ _hom()
    field = fit_light_field(model, np.ascontiguousarray(img), hom)
    assert field is not None
    assert {"R", "B"} <= set(field.grad)
    assert "F" not in field.grad and "G" not in field.grad
    for code, gr in field.grad.items():
        if code == "A":
            continue
        rho = np.asarray(model.phantom.material(code).albedo_rgb)
        want = np.stack([0.6 * rho * _H[0], 0.6 * rho * _H[1] + 0.01])
        np.testing.assert_allclose(gr, want, atol=0.03)  # 0.4 for F, G unchecked


def test_light_field_rejects_bad_input():
    model = TargetModel(Phantom())
    with pytest.raises(CalibrationError, match="img"):
        fit_light_field(model, np.zeros((10, 10), np.float32), _hom())
    with pytest.raises(CalibrationError, match="hom"):
        fit_light_field(model, np.zeros((10, 10, 3), np.float32), np.zeros((3, 3)))
