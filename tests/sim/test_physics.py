"""Physics: water, lights, range and noise change the frames the way they should."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sonoptic.sim.dataset import cnr_rois, simulate_pose
from sonoptic.sim.geometry import place_phantom
from sonoptic.sim.optical import render_camera
from sonoptic.sim.scene import ARTICLE_POSES, PhantomPose, Scene, load_water
from sonoptic.sim.sonar import render_sonar

SIZE = (480, 270)
POSE = ARTICLE_POSES[7]  # 5 m, frontal


def _cam(scene: Scene, **kw: object) -> tuple[object, np.ndarray, np.ndarray]:
    cam = scene.rig.cameras[0].scaled(*SIZE)
    pl = place_phantom(scene.phantom, POSE, scene.rig)
    r = render_camera(cam, scene.rig, scene.tank, scene.water, pl, **kw)  # type: ignore[arg-type]
    return r, r.image.astype(np.float64), r.labels


def _plate_means(img: np.ndarray, labels: np.ndarray) -> np.ndarray:
    assert all((labels == k).any() for k in range(1, 17)), "a plate is missing from view"
    return np.array([img[labels == k].mean(axis=0) for k in range(1, 17)])


def test_raw_camera_has_green_blue_cast() -> None:
    _, img, _ = _cam(Scene(), rng=0)
    r, g, b = img.reshape(-1, 3).mean(axis=0)
    assert g > 1.8 * r and b > 1.8 * r


def test_turbid_water_lowers_contrast_and_sharpness() -> None:
    out = {}
    for name in ("clear", "turbid"):
        scene = dataclasses.replace(Scene(), water=load_water(name))
        _, img, lab = _cam(scene, noise=False)
        means = _plate_means(img, lab)
        grad = np.abs(np.diff(img[..., 1], axis=1))[lab[:, 1:] >= 0].mean()
        out[name] = (means.std(axis=0).mean(), grad)
    assert out["turbid"][0] < 0.6 * out["clear"][0]  # plates wash out
    assert out["turbid"][1] < 0.6 * out["clear"][1]  # edges blur


def test_lights_on_brighten_and_redden_the_phantom() -> None:
    off = dataclasses.replace(Scene(), rig=Scene().rig.with_lights(on=False))
    on = dataclasses.replace(Scene(), rig=Scene().rig.with_lights(on=True, intensity=1.0))
    _, img_off, lab = _cam(off, noise=False)
    _, img_on, _ = _cam(on, noise=False)
    sel = lab > 0
    m_off, m_on = img_off[sel].mean(axis=0), img_on[sel].mean(axis=0)
    assert m_on.sum() > m_off.sum() + 15  # clearly brighter
    assert m_on[0] / m_on[1] > m_off[0] / m_off[1]  # short light path brings red back
    far = np.zeros(lab.shape, bool)
    far[:20, :] = True  # water above the phantom: little change
    assert abs(img_on[far].mean() - img_off[far].mean()) < 0.3 * (m_on.sum() - m_off.sum())


def test_camera_deterministic_for_a_seed() -> None:
    a = _cam(Scene(), rng=5)[1]
    b = _cam(Scene(), rng=5)[1]
    c = _cam(Scene(), rng=6)[1]
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def _sonar(scene: Scene, pose: PhantomPose = POSE, **kw: object):  # type: ignore[no-untyped-def]
    pl = place_phantom(scene.phantom, pose, scene.rig)
    return render_sonar(scene.rig.sonar, scene.rig, scene.tank, scene.water, pl, **kw)  # type: ignore[arg-type]


def test_sonar_frame_model() -> None:
    s = _sonar(Scene(), rng=0)
    f = s.frame
    assert f.intensity.dtype == np.uint8 and f.shape == (1500, 768)
    assert f.vertical_aperture_rad == pytest.approx(np.radians(20))
    assert f.beam_widths_rad is not None and f.beam_widths_rad[0] > f.beam_widths_rad[384]
    assert f.sound_speed_mps == Scene().water.sound_speed_mps


def test_background_speckle_is_rayleigh() -> None:
    s = _sonar(Scene(), rng=1, quantize=False)
    amp = s.frame.intensity[100:400, 50:700].astype(np.float64)  # 1.1-2.9 m: water only
    amp /= np.sqrt(np.mean(amp**2, axis=1, keepdims=True))  # the noise floor rises with range
    cv = amp.std() / amp.mean()
    assert cv == pytest.approx(np.sqrt(4 / np.pi - 1), abs=0.03)  # 0.523
    # Rayleigh: P(A > a) = exp(-a^2 / <A^2>) at the median
    med = np.median(amp)
    assert np.exp(-(med**2) / np.mean(amp**2)) == pytest.approx(0.5, abs=0.02)


def test_phantom_speckle_is_multiplicative() -> None:
    s = _sonar(Scene(), rng=2, quantize=False, noise=False)
    sel = s.mask & (s.energy > 0.5 * np.percentile(s.energy[s.mask], 90))
    ratio = s.frame.intensity[sel].astype(np.float64) ** 2 / s.energy[sel]
    assert ratio.mean() == pytest.approx(1.0, abs=0.1)  # exponential intensity, mean 1
    assert ratio.std() == pytest.approx(1.0, abs=0.15)


def test_tvg_off_far_echo_weaker_by_spreading() -> None:
    levels = {}
    for d in (4.5, 6.0):
        pose = PhantomPose(depth_m=2.0, distance_m=d)
        s = _sonar(Scene(), pose, speckle=False, noise=False, tvg=False, quantize=False)
        levels[d] = s.energy[s.mask].sum()
        s2 = _sonar(Scene(), pose, speckle=False, noise=False, quantize=False)
        levels[("tvg", d)] = s2.energy[s2.mask].sum()
    ratio_off = levels[6.0] / levels[4.5]
    ratio_on = levels[("tvg", 6.0)] / levels[("tvg", 4.5)]
    r_near, r_far = np.hypot(4.5, 1.5), np.hypot(6.0, 1.5)  # slant ranges to the centre
    spreading = (r_near / r_far) ** 2 * 10 ** (-2 * 1.1 * (r_far - r_near) / 10)
    assert ratio_off < 0.5 * ratio_on
    assert ratio_off / ratio_on == pytest.approx(spreading, rel=0.15)


def test_turbid_water_raises_sonar_reverberation() -> None:
    a = _sonar(Scene(), rng=3).frame.intensity[100:400].mean()
    turbid = dataclasses.replace(Scene(), water=load_water("turbid"))
    b = _sonar(turbid, rng=3).frame.intensity[100:400].mean()
    assert b > a


def test_acrylic_echoes_weaker_than_aluminium() -> None:
    scene = Scene()
    s = _sonar(scene, speckle=False, noise=False, quantize=False)
    metal = dataclasses.replace(scene, phantom=dataclasses.replace(scene.phantom,
                                                                   layout=("RRRR",) * 4))
    m = _sonar(metal, speckle=False, noise=False, quantize=False)
    assert s.energy[s.mask].sum() < 0.8 * m.energy[m.mask].sum()


def test_simulate_pose_truth_consistent() -> None:
    scene = Scene()
    fr = simulate_pose(scene, ARTICLE_POSES[0], camera_size=(320, 180), seed=1)
    assert set(fr.images) == {"camera1", "camera2"}
    assert fr.images["camera1"].shape == (180, 320, 3)
    c = fr.truth["corners"]
    assert len(c) == 29 and all(k["cameras"]["camera1"]["visible"] for k in c)
    assert all(k["sonar_polar"]["visible"] for k in c if k["kind"] == "grid")
    m = fr.sonar_mask
    t, b = cnr_rois(m)
    assert t.sum() >= 200 and b.sum() >= 200
    assert not (t & ~m).any()  # the target ROI lies on the phantom
    # the background keeps clear of the phantom by more than the beam blur
    cols_m = np.nonzero(m.any(axis=0))[0]
    cols_b = np.nonzero(b.any(axis=0))[0]
    assert cols_b.min() > cols_m.max() + 4 or cols_b.max() < cols_m.min() - 4
    rows_t, rows_b = np.nonzero(t.any(axis=1))[0], np.nonzero(b.any(axis=1))[0]
    assert rows_b.min() >= rows_t.min() and rows_b.max() <= rows_t.max()  # same ranges


@pytest.mark.parametrize("smax", [0.25, 0.31, 0.32, 0.333, 0.34, 0.6, 1.7, 5.0])
def test_blur_levels_keeps_a_flat_image(smax: float) -> None:
    from sonoptic.sim.optical import _blur_levels

    img = np.ones((12, 12, 3), np.float32)
    sigma = np.linspace(0, smax, 144, dtype=np.float32).reshape(12, 12)
    out = _blur_levels(img, sigma, max_sigma=100.0)
    np.testing.assert_allclose(out, 1.0, atol=1e-5)


def test_small_renders_keep_the_direct_light() -> None:
    # every small size blurs by a fraction of a pixel: brightness must not depend on it
    scene = Scene()
    pl = place_phantom(scene.phantom, ARTICLE_POSES[21], scene.rig)
    means = []
    for w in range(96, 161, 8):
        cam = scene.rig.cameras[0].scaled(w, round(w * 9 / 16))
        r = render_camera(cam, scene.rig, scene.tank, scene.water, pl, noise=False)
        means.append(r.image[..., 1].astype(np.float64).mean())
    assert max(means) - min(means) < 1.5, means


def test_receiver_noise_rises_with_the_tvg() -> None:
    water = dataclasses.replace(Scene().water, volume_backscatter=0.0)
    scene = dataclasses.replace(Scene(), water=water)
    rms = {}
    for tvg in (True, False):
        s = render_sonar(scene.rig.sonar, scene.rig, scene.tank, scene.water, None, rng=4,
                         speckle=False, quantize=False, tvg=tvg, n_elevation_samples=4)
        a = s.frame.intensity.astype(np.float64)
        r = s.frame.ranges_m
        near, far = (r > 1.5) & (r < 2.5), (r > 7.5) & (r < 8.5)
        rms[tvg] = np.sqrt(np.mean(a[far] ** 2)) / np.sqrt(np.mean(a[near] ** 2))
    alpha = water.absorption_db_per_m
    expected = (8.0 / 2.0) * 10 ** (alpha * (8.0 - 2.0) / 10)  # sqrt(r^2 10^(2 alpha r / 10))
    assert rms[True] == pytest.approx(expected, rel=0.1)
    assert rms[False] == pytest.approx(1.0, rel=0.05)
