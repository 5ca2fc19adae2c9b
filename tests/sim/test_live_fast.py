"""The live (``fast``) renderers: the dataset path is unchanged, the live path has the
same noise-free physics."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from numpy.typing import NDArray

from sonoptic.sim.dataset import simulate_pose
from sonoptic.sim.geometry import place_phantom
from sonoptic.sim.live import LiveSimulator
from sonoptic.sim.optical import render_camera
from sonoptic.sim.scene import ARTICLE_POSES, Scene
from sonoptic.sim.sonar import render_sonar


def _h(a: NDArray[np.generic]) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()[:16]


# sha256 prefixes of main's output (commit 73b7a0c, before the live speed-up) for
# simulate_pose(Scene(), ARTICLE_POSES[pose], index=index, seed=5, camera_size=(320, 180))
# with the sonar's then default 24 elevation samples
GOLDEN = {
    (3, 7, True): ("596ce66c8b79e2f2", "fdfb3e9d018e18b2", "4234ad4fea3a3a78",
                   "28971dc9cf0235aa", "16d83a82ddfa63f8", "a260ed1b96837ebd"),
    (0, 0, False): ("dd4675d05cb6c4f1", "fd475411fc14e200", "c79ad373129e6f6e",
                    "dfed976bee91b8ae", "0c7399d8aeeafe67", "0c80995a40cce919"),
}


@pytest.mark.parametrize("key", sorted(GOLDEN))
def test_dataset_render_is_unchanged(key: tuple[int, int, bool]) -> None:
    index, pose, noise = key
    f = simulate_pose(Scene(), ARTICLE_POSES[pose], index=index, seed=5,
                      camera_size=(320, 180), noise=noise, n_elevation_samples=24)
    got = (_h(f.images["camera1"]), _h(f.images["camera2"]), _h(f.sonar.intensity),
           _h(f.camera_masks["camera1"]), _h(f.camera_masks["camera2"]), _h(f.sonar_mask))
    assert got == GOLDEN[key]


@pytest.mark.parametrize("pose", [0, 7, 20])
def test_live_sonar_noise_free_equals_full_render(pose: int) -> None:
    sc = Scene()
    pl = place_phantom(sc.phantom, ARTICLE_POSES[pose], sc.rig)
    kw = {"speckle": False, "noise": False, "quantize": False, "n_elevation_samples": 8}
    full = render_sonar(sc.rig.sonar, sc.rig, sc.tank, sc.water, pl, **kw)
    live = render_sonar(sc.rig.sonar, sc.rig, sc.tank, sc.water, pl, fast=True,
                        **kw)
    scale = float(full.energy.max())
    assert scale > 0
    np.testing.assert_allclose(live.energy, full.energy, rtol=1e-4, atol=1e-6 * scale)
    np.testing.assert_allclose(live.frame.intensity, full.frame.intensity, atol=1e-3)
    assert np.array_equal(live.mask, full.mask)
    assert live.mask.sum() > 1000


def test_live_sonar_follows_tilt_and_empty_tank() -> None:
    sc = Scene()
    pl = place_phantom(sc.phantom, ARTICLE_POSES[7], sc.rig)
    kw = {"speckle": False, "noise": False, "quantize": False, "n_elevation_samples": 8}
    for rig in (sc.rig.with_tilt("all", 10.0), sc.rig):
        for placement in (pl, None):
            full = render_sonar(rig.sonar, rig, sc.tank, sc.water, placement,
                                **kw)
            live = render_sonar(rig.sonar, rig, sc.tank, sc.water, placement, fast=True,
                                **kw)
            np.testing.assert_allclose(live.energy, full.energy, rtol=1e-4,
                                       atol=1e-6 * float(full.energy.max()))
            assert np.array_equal(live.mask, full.mask)


def test_live_sonar_speckle_statistics() -> None:
    sc = Scene()
    pl = place_phantom(sc.phantom, ARTICLE_POSES[7], sc.rig)
    a = render_sonar(sc.rig.sonar, sc.rig, sc.tank, sc.water, pl, rng=1, fast=True,
                     noise=False, quantize=False, n_elevation_samples=8)
    b = render_sonar(sc.rig.sonar, sc.rig, sc.tank, sc.water, pl, rng=2, fast=True,
                     noise=False, quantize=False, n_elevation_samples=8)
    assert not np.array_equal(a.frame.intensity, b.frame.intensity)
    # over the phantom the amplitude / expected amplitude is Rayleigh of unit power
    z = a.frame.intensity[a.mask].astype(np.float64) / np.sqrt(a.energy[a.mask])
    assert 0.8 < float(np.mean(z**2)) < 1.25
    assert 0.42 < float(np.std(z) / np.mean(z)) < 0.62


def test_live_frames_differ_and_mark_the_phantom() -> None:
    with LiveSimulator(camera_size=(320, 180)) as sim:
        f1 = sim.next_frame()
        f2 = sim.next_frame()
    assert f1.sonar.intensity.shape == f2.sonar.intensity.shape
    assert f1.sonar_mask.any() and f2.sonar_mask.any()
    assert not np.array_equal(f1.sonar.intensity, f2.sonar.intensity)


@pytest.mark.parametrize("pose", [0, 7, 20])
def test_live_camera_noise_free_agrees_with_full_render(pose: int) -> None:
    sc = Scene()
    pl = place_phantom(sc.phantom, ARTICLE_POSES[pose], sc.rig)
    cam = sc.rig.cameras[0].scaled(640, 360)
    full = render_camera(cam, sc.rig, sc.tank, sc.water, pl, noise=False)
    live = render_camera(cam, sc.rig, sc.tank, sc.water, pl, noise=False, fast=True)
    d = np.abs(full.image.astype(np.int16) - live.image.astype(np.int16))
    assert full.mask.sum() > 2000
    assert float(d[full.mask].mean()) < 2.0      # the phantom: same shading and colours
    assert float(np.percentile(d, 99)) <= 8      # edges at half resolution
    assert float(d.mean()) < 0.4
    assert float(np.mean(full.mask != live.mask)) < 0.005
    assert float(np.mean(full.labels != live.labels)) < 0.01
    lit = sc.rig.with_lights(on=True, intensity=1.0)
    dark = sc.rig.with_lights(on=False)
    bright = render_camera(cam, lit, sc.tank, sc.water, pl, noise=False, fast=True)
    dim = render_camera(cam, dark, sc.tank, sc.water, pl, noise=False, fast=True)
    assert float(bright.image[bright.mask].mean()) > float(dim.image[dim.mask].mean()) + 5
