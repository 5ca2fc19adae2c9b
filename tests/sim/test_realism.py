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
    try:
        mod = importlib.import_module(module)
    except ImportError as exc:
        pytest.skip(f"{module} not importable yet: {exc}")
    for n in names:
        if not hasattr(mod, n):
            pytest.skip(f"{module}.{n} not available yet")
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
    assert 0.15 <= raw_m <= 0.6, raw  # article: 0.33 +- 0.05
    assert enh_m >= 2.5 * raw_m, (raw_m, enh_m)  # article: x6
