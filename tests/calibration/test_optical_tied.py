"""Optical corners in turbid water: the grid lines tied by one homography, and the blur
probe checked against the grid pass's own blur (issue #10)."""

from __future__ import annotations

import numpy as np
import pytest

from sonoptic.calibration import optical_corners as oc
from sonoptic.calibration.optical_corners import detect_optical_corners
from sonoptic.calibration.optical_tied import fit_tied_lines
from sonoptic.sim import PhantomPose, Scene, simulate_pose
from sonoptic.sim.scene import WATER_PRESETS

_H = np.array([[900.0, 40.0, 800.0], [-30.0, 880.0, 500.0], [0.05, -0.08, 1.0]])
_BREAKS = np.linspace(-0.3, 0.3, 7)


def _edge_points(rng: np.random.Generator, *, line_bias: float = 0.0
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Edge points of a 7 x 7 grid of lines seen through ``_H``, scattered across their
    lines by their own standard errors (and a per-line shift ``line_bias`` SD)."""
    lines, pts, line_of, se = [], [], [], []
    for axis in (0, 1):
        for b in _BREAKS:
            li = len(lines)
            lines.append((0.0, 1.0, -b) if axis == 0 else (1.0, 0.0, -b))
            t = np.linspace(-0.3, 0.3, 25)
            uv = (np.column_stack([t, np.full_like(t, b)]) if axis == 0
                  else np.column_stack([np.full_like(t, b), t]))
            x = (_H @ np.column_stack([uv, np.ones_like(t)]).T).T
            x = x[:, :2] / x[:, 2:]
            d = np.gradient(x, axis=0)
            nrm = np.column_stack([-d[:, 1], d[:, 0]]) / np.linalg.norm(d, axis=1)[:, None]
            s = rng.uniform(0.2, 0.6, t.size)
            x = x + (rng.normal(0.0, 1.0, t.size) * s + rng.normal(0.0, line_bias + 1e-12)
                     )[:, None] * nrm
            pts.append(x)
            line_of += [li] * t.size
            se.append(s)
    return (np.array(lines), np.array(line_of), np.concatenate(pts), np.concatenate(se))


def test_tied_lines_recover_the_homography_and_cover_the_corners():
    """One homography through the edge points of 14 lines: the 49 nodes within 0.05 px
    (each line's points scatter by 0.2-0.6 px), a 30 px outlier dropped, and the
    nodes' covariances covering their errors over 20 noise draws."""
    nodes = np.array([(u, v) for u in _BREAKS for v in _BREAKS])
    xt = (_H @ np.column_stack([nodes, np.ones(len(nodes))]).T).T
    xt = xt[:, :2] / xt[:, 2:]
    pulls, rms = [], []
    for seed in range(20):
        lines, line_of, pts, se = _edge_points(np.random.default_rng(seed))
        pts[5] += 30.0
        tl = fit_tied_lines(lines, line_of, pts, se)
        assert tl is not None and not tl.inliers[5] and tl.inliers.sum() == len(pts) - 1
        x, cov = tl.corners(nodes)
        err = x - xt
        rms.append(float(np.sqrt(np.mean(np.sum(err ** 2, axis=1)))))
        pulls.append(np.abs(err) / np.sqrt(np.stack([cov[:, 0, 0], cov[:, 1, 1]], axis=1)))
        xh = (tl.hom @ np.column_stack([nodes, np.ones(len(nodes))]).T).T
        assert np.allclose(xh[:, :2] / xh[:, 2:], x, atol=1e-6)   # ``hom`` is that map
    assert float(np.median(rms)) < 0.1 and max(rms) < 0.2
    assert 0.90 <= float(np.mean(np.concatenate(pulls) <= 2.0)) <= 0.99


def test_tied_lines_estimate_a_per_line_error():
    """Lines shifted by 0.3 px each (SD) on top of the points' scatter: the per-line
    error is seen (``tau_px``), so the nodes' sigmas grow with it."""
    tau = []
    for seed in range(10):
        lines, line_of, pts, se = _edge_points(np.random.default_rng(seed), line_bias=0.3)
        tl = fit_tied_lines(lines, line_of, pts, se)
        assert tl is not None
        tau.append(tl.tau_px)
    assert 0.1 < float(np.median(tau)) < 0.5


def test_tied_lines_need_lines_of_both_directions():
    lines, line_of, pts, se = _edge_points(np.random.default_rng(0))
    one_dir = line_of < 7
    assert fit_tied_lines(lines, line_of[one_dir], pts[one_dir], se[one_dir]) is None
    assert fit_tied_lines(lines, line_of[:10], pts[:10], se[:10]) is None


def test_tied_lines_refuse_too_few_lines_for_the_per_line_error():
    """Six lines (3 + 3) that share a 0.3 px error each: the per-line error cannot be
    told from the homography's 8 parameters, so no tied fit (with tau = 0 it covered
    only half of the nodes within 2 sigma); the full 14 lines give one."""
    lines, line_of, pts, se = _edge_points(np.random.default_rng(3), line_bias=0.3)
    few = np.isin(line_of, [0, 3, 6, 7, 10, 13])
    assert fit_tied_lines(lines, line_of[few], pts[few], se[few]) is None
    assert fit_tied_lines(lines, line_of, pts, se) is not None


def test_tied_lines_drop_a_whole_line_off():
    """One line 3 px off (an edge taken for another, within the points' own clip once
    the per-line error absorbs it): the line is dropped whole and the other nodes stay
    within 0.35 px (0.8 px with the line kept), with a small per-line error."""
    nodes = np.array([(u, v) for u in _BREAKS for v in _BREAKS])
    xt = (_H @ np.column_stack([nodes, np.ones(len(nodes))]).T).T
    xt = xt[:, :2] / xt[:, 2:]
    lines, line_of, pts, se = _edge_points(np.random.default_rng(1))
    bad = line_of == 9
    d = pts[bad][-1] - pts[bad][0]
    pts[bad] += 3.0 * np.array([-d[1], d[0]]) / np.linalg.norm(d)
    tl = fit_tied_lines(lines, line_of, pts, se)
    assert tl is not None and not tl.inliers[bad].any() and tl.inliers[~bad].all()
    x, _cov = tl.corners(nodes)
    assert float(np.max(np.linalg.norm(x - xt, axis=1))) < 0.35 and tl.tau_px < 0.2


def test_tied_lines_refuse_a_degenerate_design():
    """Many points on three lines only (two of one direction, one of the other; the
    per-direction minimum lowered to let them in): each line fixes two of the
    homography's eight parameters, so the design is rank deficient and there is no fit
    (the old threshold, 1e-20 of the largest eigenvalue, took the sign of rounding)."""
    lines, line_of, pts, se = _edge_points(np.random.default_rng(0))
    pick = np.isin(line_of, [1, 5, 9])
    assert fit_tied_lines(lines, line_of[pick], pts[pick], se[pick], min_lines=1) is None


@pytest.mark.parametrize("change, match", [
    (lambda a: (a[0][:, :2], a[1], a[2], a[3]), "lines must have shape"),
    (lambda a: (a[0], a[1], a[2][:, :1], a[3]), "pts must have shape"),
    (lambda a: (a[0], a[1], a[2], a[3][:-1]), "se and line_of"),
    (lambda a: (a[0], a[1] + 99, a[2], a[3]), "line_of must index the 14 lines"),
    (lambda a: (a[0], a[1].astype(float), a[2], a[3]), "integer"),
    (lambda a: (a[0], a[1], np.where(np.arange(len(a[2]))[:, None] == 4, np.nan, a[2]),
                a[3]), "pts must be finite"),
])
def test_tied_lines_reject_bad_input_by_name(change, match):
    args = change(_edge_points(np.random.default_rng(0)))
    with pytest.raises(ValueError, match=match):
        fit_tied_lines(*args)


@pytest.fixture(scope="module")
def turbid_4m() -> dict:
    """Turbid water at 4 m, 1280 x 720, rotated 30 deg (edges blurred over ~12 px)."""
    scene = Scene(water=WATER_PRESETS["turbid"])
    fr = simulate_pose(scene, PhantomPose(depth_m=1.2, distance_m=4.0, rotation_deg=30.0),
                       seed=4, camera_size=(1280, 720), n_elevation_samples=4)
    return {"images": fr.images, "truth": {cam: {
        c["id"]: np.asarray(c["cameras"][cam]["uv"]) for c in fr.truth["corners"]
        if c["optical"] and c["cameras"][cam]["visible"]} for cam in ("camera1", "camera2")}}


def _score(frame: dict, cams: tuple[str, ...] = ("camera1", "camera2")
           ) -> tuple[int, int, float, float]:
    err, pulls, n_vis = [], [], 0
    for cam in cams:
        truth = frame["truth"][cam]
        res = detect_optical_corners(frame["images"][cam])
        n_vis += len(truth)
        for k, cid in enumerate(res.ids):
            assert cid in truth
            e = res.uv[k] - truth[cid]
            err.append(float(np.hypot(*e)))
            pulls.extend((np.abs(e) / res.sigma_px[k]).tolist())
    rms = float(np.sqrt(np.mean(np.square(err)))) if err else float("nan")
    return len(err), n_vis, rms, float(np.mean(np.asarray(pulls) <= 2.0)) if pulls else 0.0


def test_turbid_corners_tied_by_the_view(turbid_4m):
    """The local corners alone (main): 14 of 56 found, 0.66 px RMS (camera1: none, every
    corner's own sigma above ``max_sigma_px``). Tied by the view's homography: 39 at
    0.31 px, their sigmas covering the errors."""
    n_found, n_vis, rms, in2 = _score(turbid_4m)
    assert n_found >= 0.6 * n_vis
    assert rms <= 0.45
    assert in2 >= 0.9


def test_blur_probe_is_checked_against_the_pass(turbid_4m, monkeypatch):
    """A probe that stops short (its single edges given 3 steps from 1.5 px here, as its
    5 steps stop short at 14-18 px of blur) is contradicted by the first pass's own
    edges, so the probe is continued from their blur. Here the continued constant-level
    probe runs on to the 40 px clamp (the lighting gradient in its wide windows); used,
    it gave 18 corners 1.39 px RMS off (0.81 within 2 sigma), so it is refused
    (``_PROBE_RUNON``) and the view keeps what the first pass found (28 at 0.39 px)."""
    real_fit, real_prof = oc._fit_steps, oc._grid_profiles
    probes: list[tuple[float | None, float | None]] = []

    def short_fit(*a, **k):
        if k.get("sigma") is None and k.get("sigma_init") == 1.5:
            k["iters"] = 3
        return real_fit(*a, **k)

    def spy(*a, **k):
        prof = real_prof(*a, **k)
        if k.get("probe"):
            probes.append((k.get("probe_from"), prof.blur))
        return prof

    monkeypatch.setattr(oc, "_fit_steps", short_fit)
    monkeypatch.setattr(oc, "_grid_profiles", spy)
    n_found, n_vis, rms, in2 = _score(turbid_4m)
    continued = [p for p in probes if p[0] is not None]
    assert continued and all(p[0] > oc._PROBE_CHECK * 4.0 for p in continued)
    assert n_found >= 0.4 * n_vis and rms <= 0.45 and in2 >= 0.9
