"""The footprint refinement is a continuous function of its inputs: plate poses 1e-7 m
apart give the same correction (to far below a millimetre), its stages do not depend on
their integer windows, and the power-relative weights of the re-centred fits."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from sonoptic.calibration import sonar_corners as _sc
from sonoptic.calibration import sonar_direct as sd
from sonoptic.calibration.sonar_direct import fit_footprint_correction
from sonoptic.sim import Phantom, PhantomPose, Scene, simulate_pose

from .conftest import truth_plate_pose

FREE = (False, False, True, True, True, True)


def _start() -> tuple[list, list]:
    """12 pings (200 elevation samples) and plate poses 2 cm high and 0.1 deg off in
    yaw, as a first solve gives them."""
    scene = Scene()
    poses = [PhantomPose(depth_m=2.0 + 0.2 * (i % 2), distance_m=4.5 + 0.5 * (i // 4),
                         rotation_deg=(-30.0, -15.0, 15.0, 30.0)[i % 4]) for i in range(12)]
    sims = [simulate_pose(scene, p, index=i, seed=3, camera_size=(160, 90))
            for i, p in enumerate(poses)]
    q = np.asarray(cv2.Rodrigues(np.array([0.0, 0.0, math.radians(0.1)]))[0])
    plates = [(q @ r, q @ t + np.array([0.0, 0.0, 0.02])) for r, t in map(truth_plate_pose, sims)]
    return [s.sonar for s in sims], plates


@pytest.fixture(scope="module")
def start():
    return _start()


def test_refinement_is_continuous_in_the_plate_poses(start):
    """Plate poses 1e-7 m apart (float rounding of the solve) give the same re-centred
    correction to < 0.3 mm and 0.003 deg (measured 0.15 mm in tz, 0.0002 deg: the
    model's float32 arithmetic leaves a noise of ~1e-3 noise variances on the cost, and
    on these 12 pings' flat valley that places the first fit's minimum to ~0.5 mm;
    0.01-0.05 mm on the 28 pings of article seeds 0 and 6). Before,
    each fit's integer windows, its forward differences over 0.1 mm of a float32 model
    (speckle weights moved by up to 4 %) and its loose stop (ftol 1e-7) put these
    starts 1.29 mm / 0.014 deg apart (1.5 / 3.1 mm in tx / tz and 0.012 deg on the 28
    pings of article seed 0)."""
    frames, plates = start
    rng = np.random.default_rng(7)
    moved = [(r, t + rng.normal(0.0, 1e-7, 3)) for r, t in plates]
    a = fit_footprint_correction(frames, plates, phantom=Phantom(), free=FREE, recentre=3)
    b = fit_footprint_correction(frames, moved, phantom=Phantom(), free=FREE, recentre=3)
    assert np.all(np.abs(a.params[3:] - b.params[3:]) < 3e-4), (a.params, b.params)
    assert abs(math.degrees(a.params[2] - b.params[2])) < 3e-3, (a.params, b.params)


def test_stage_does_not_depend_on_its_window(start):
    """The stage's cells lie on the frame's fixed lattice and weigh 0 outside the
    footprint's smooth taper, so a window larger by whole cells gives the same
    residuals; and a pose 1e-7 m away gives a cost 1e-7 m away (no window edge jumps)."""
    frames, plates = start
    model = _sc._as_model(Phantom())
    size_m = float(model.breaks_u[-1] - model.breaks_u[0])
    r, t = plates[5]
    st = sd._pose_stage(frames[5], model, r, t, None, size_m)
    assert st is not None and st.taper is not None
    i0, i1, j0, j1 = st.win
    sr, sb = st.step
    ping = _sc._prepare(frames[5], None)
    _b, bg = _sc._rough_blobs(ping, size_m, 1)
    big = _sc._stage(ping, model, bg, (i0 - 3 * sr, i1 + 4 * sr, j0 - 2 * sb, j1 + 5 * sb),
                     sr, sb, 0.01, 2)
    big.__class__ = sd._PoseStage
    assert isinstance(big, sd._PoseStage)
    tb = np.zeros((big.nr, big.nb))
    tb[3:3 + st.nr, 2:2 + st.nb] = st.taper.reshape(st.nr, st.nb)
    big.set_taper(tb)
    big.set_relative(np.ones(big.nr * big.nb))
    st.set_relative(np.ones(st.nr * st.nb))
    deltas = np.zeros((3, 6))
    deltas[:, 5] = [-0.01, 0.0, 0.01]
    rows = sd._rows(r, t, deltas)
    ca = np.sum(st.resid_rows(rows) ** 2, axis=1)
    cb = np.sum(big.resid_rows(rows) ** 2, axis=1)
    np.testing.assert_allclose(ca, cb, rtol=1e-6)
    # a 1e-7 m move of the pose: the same window and cells, a cost within 1e-6
    st2 = sd._pose_stage(frames[5], model, r, t + 1e-7, None, size_m)
    assert st2 is not None and st2.win == st.win
    e1 = sd._pose_stage(frames[5], model, r, t, None, size_m)
    assert e1 is not None
    c1 = float(np.sum(e1.resid_rows(sd._rows(r, t, np.zeros((1, 6)))) ** 2))
    c2 = float(np.sum(st2.resid_rows(sd._rows(r, t, np.zeros((1, 6)))) ** 2))
    assert abs(c1 - c2) < 1e-6 * c1, (c1, c2)


def test_relative_weights_shrink_the_honest_sigma(start):
    """The re-centred fits weigh each residual by the model's predicted power (the
    amplitude residual's variance grows with it): the speckle-correlated sandwich --
    the honest sigma, whatever the weights -- of the translation and the yaw is
    smaller than with the constant weights (measured on these 12 pings, x2 inflated:
    tz 2.29 -> 2.11 cm, tx 1.96 -> 1.60 cm, yaw 0.236 -> 0.199 deg; on the 28 pings of
    article seed 0 at the true plate poses, not inflated: tz 0.99 -> 0.93 cm, yaw
    0.073 -> 0.066 deg)."""
    frames, plates = start
    rel = fit_footprint_correction(frames, plates, phantom=Phantom(), free=FREE, recentre=1)
    const = fit_footprint_correction(frames, plates, phantom=Phantom(), free=FREE,
                                     recentre=1, relative=False)
    s_rel = np.sqrt(np.diag(rel.sandwich(FREE)))
    s_const = np.sqrt(np.diag(const.sandwich(FREE)))
    assert s_rel[3] < 0.97 * s_const[3], (s_rel, s_const)
    assert s_rel[0] < s_const[0], (s_rel, s_const)


def test_relative_weights_are_unbiased_on_clean_pings():
    """Noise-free pings (no speckle, no receiver noise) at the true plate poses: the
    re-centred fit with the power-relative weights stays near the truth (measured tz
    +0.36 cm, tx -0.07 cm, yaw -0.008 deg on these 12 pings; constant weights +0.04 cm).
    Without the weights' power floor
    (:data:`~sonoptic.calibration.sonar_direct._POWER_FLOOR`) the empty cells' weights
    grow without bound and the model's mismatch there pulls tz +2.2 cm off here
    (+3.5 cm on the 28 article poses)."""
    scene = Scene()
    poses = [PhantomPose(depth_m=2.0 + 0.2 * (i % 2), distance_m=4.5 + 0.5 * (i // 4),
                         rotation_deg=(-30.0, -15.0, 15.0, 30.0)[i % 4]) for i in range(12)]
    sims = [simulate_pose(scene, p, index=i, seed=3, camera_size=(160, 90), noise=False)
            for i, p in enumerate(poses)]
    corr = fit_footprint_correction([s.sonar for s in sims], [truth_plate_pose(s) for s in sims],
                                    phantom=Phantom(), free=FREE, recentre=3)
    assert np.all(np.abs(corr.params[3:]) < 0.006), corr.params
    assert abs(math.degrees(corr.params[2])) < 0.06, corr.params
