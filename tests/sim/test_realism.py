"""Realism against real data and the article: UIQM/UCIQE of raw camera frames inside the
range of the real photos, article-like sonar CNR raised several-fold by the enhancement."""

from __future__ import annotations

import importlib
from pathlib import Path

import numpy as np
import pytest

from sonoptic.sim.dataset import cnr_rois, simulate_pose
from sonoptic.sim.geometry import place_phantom
from sonoptic.sim.scene import ARTICLE_POSES, Scene
from sonoptic.sim.sonar import render_sonar


def _need(module: str, *names: str) -> object:
    """The module (sonoptic's own: a failed import is a failure, not a skip)."""
    mod = importlib.import_module(module)
    for n in names:
        assert hasattr(mod, n), f"{module}.{n} is missing"
    return mod


@pytest.mark.slow
def test_camera_uiqm_uciqe_inside_real_photo_range(shared_data: Path) -> None:
    metrics = _need("sonoptic.metrics", "uiqm", "uciqe")
    import cv2

    real = []
    for f in sorted((shared_data / "optical" / "images").glob("*.jpg")):
        img = cv2.imread(str(f))[..., ::-1]
        real.append((metrics.uiqm(img).uiqm, metrics.uciqe(img).uciqe))  # type: ignore[attr-defined]
    real_a = np.array(real)
    scene = Scene()
    sim = []
    for i in (0, 10, 24):
        fr = simulate_pose(scene, ARTICLE_POSES[i], index=i)
        for img in fr.images.values():
            sim.append((metrics.uiqm(img).uiqm, metrics.uciqe(img).uciqe))  # type: ignore[attr-defined]
    sim_a = np.array(sim)
    lo, hi = real_a.min(axis=0), real_a.max(axis=0)
    assert np.all(sim_a[:, 0] >= lo[0]) and np.all(sim_a[:, 0] <= hi[0]), (sim_a, lo, hi)
    assert np.all(sim_a[:, 1] >= lo[1]) and np.all(sim_a[:, 1] <= hi[1]), (sim_a, lo, hi)


def test_sonar_cnr_article_like_and_enhancement_raises_it() -> None:
    metrics = _need("sonoptic.metrics", "cnr")
    enhance = _need("sonoptic.sonar.enhance", "enhance_sonar")
    scene = Scene()
    raw, enh = [], []
    for i, pose in enumerate(ARTICLE_POSES[::4]):
        pl = place_phantom(scene.phantom, pose, scene.rig)
        s = render_sonar(scene.rig.sonar, scene.rig, scene.tank, scene.water, pl, rng=i)
        target, background = cnr_rois(s.mask)
        raw.append(metrics.cnr(s.frame, target, background))  # type: ignore[attr-defined]
        e = enhance.enhance_sonar(s.frame)  # type: ignore[attr-defined]
        enh.append(metrics.cnr(e, target, background))  # type: ignore[attr-defined]
    raw_m, enh_m = float(np.mean(raw)), float(np.mean(enh))
    assert 0.2 <= raw_m <= 0.45, raw  # article: 0.33 +- 0.05 (all 28 poses: 0.33)
    assert enh_m >= 2.5 * raw_m, (raw_m, enh_m)  # article: x6 (all 28 poses: x3.0)


def test_cnr_rois_target_on_the_phantom_background_beside_it() -> None:
    mask = np.zeros((300, 400), bool)
    mask[100:200, 150:200] = True
    mask[100:200, 200:260] = np.tri(100, 60, 20, dtype=bool)  # a slanted edge
    t, b = cnr_rois(mask, gap=10, shrink=(2, 4))
    assert t.any() and not (t & ~mask).any()
    assert not t[:102].any() and not t[:, :154].any()  # shrunk by the blur
    assert b.sum() >= 200 and not b[:, 140:].any()  # left side has more room
    assert set(np.nonzero(b.any(axis=1))[0]) <= set(np.nonzero(t.any(axis=1))[0])
    assert b.sum() == pytest.approx(t.sum(), rel=0.1)  # same shape, moved sideways


def test_cnr_rois_clear_errors() -> None:
    with pytest.raises(ValueError, match="mask is empty"):
        cnr_rois(np.zeros((50, 50), bool))
    tiny = np.zeros((300, 400), bool)
    tiny[100:104, 100:110] = True
    with pytest.raises(ValueError, match="target ROI has 0 cells"):
        cnr_rois(tiny)
    wide = np.zeros((300, 400), bool)
    wide[100:200, 5:395] = True
    with pytest.raises(ValueError, match="background ROI has 0 cells"):
        cnr_rois(wide)
    with pytest.raises(ValueError, match="gap"):
        cnr_rois(wide, gap=-1)


def test_reproduce_names_a_pose_outside_the_sonar(tmp_path: Path) -> None:
    rep = _need("sonoptic.reproduce", "reproduce")
    from sonoptic.sim.scene import PhantomPose

    with pytest.raises(ValueError, match=r"poses\[0\].*d12"):
        rep.reproduce(tmp_path, poses=[PhantomPose(distance_m=12.0)],  # type: ignore[attr-defined]
                      camera_size=(64, 36), bar=False)
