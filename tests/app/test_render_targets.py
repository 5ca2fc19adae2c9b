"""Panes rendered only when watched, at the size they are shown; the sonar's range-normalised
display; the per-stage timings."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import pytest

from sonoptic.app.engine import Engine
from sonoptic.app.source import FrameSet, RigSource
from sonoptic.app.views import (
    DISPLAY_STEP_PX,
    ViewSettings,
    camera_work_image,
    fit_size,
    range_normalize,
    render_panes,
    shrink,
)
from tests.app.conftest import TOKEN, RunningServer


@pytest.fixture(scope="module")
def frame_set() -> FrameSet:
    from sonoptic.sim.live import LiveSimulator

    with LiveSimulator(camera_size=(640, 360), seed=5) as sim:
        lf = sim.frame_at(2.0)
    return FrameSet(1, lf.timestamp_ns, 0, lf.images, lf.sonar, lf.sonar_mask, lf.rig)


def _wait(cond: Any, what: str, timeout: float = 30.0) -> Any:
    deadline = time.monotonic() + timeout
    while not (got := cond()):
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)
    return got


def test_fit_size_and_shrink() -> None:
    assert fit_size((1280, 720), (480, 480)) == (480, 270)
    assert fit_size((1280, 720), (2000, 2000)) == (1280, 720)  # never up
    assert fit_size((1280, 720), None) == (1280, 720)
    img = np.random.default_rng(0).integers(0, 256, (720, 1280, 3), dtype=np.uint8)
    for size in ((480, 270), (640, 360), (960, 540), (333, 187)):
        out = shrink(img, size)
        assert out.shape == (size[1], size[0], 3) and out.dtype == np.uint8
        # anti-aliased: the noise averages out towards the mean
        assert out.std() < img.std()
    assert shrink(img, (1280, 720)) is img


def test_only_the_asked_panes_are_rendered(frame_set: FrameSet) -> None:
    s = ViewSettings()
    only = render_panes(frame_set, s, fan_height=360, panes=["sonar"])
    assert sorted(only.images) == ["sonar"]
    assert only.timings["camera_enhance"] == 0.0 and only.timings["fusion"] == 0.0
    cams = render_panes(frame_set, s, fan_height=360, panes=["camera2"])
    assert sorted(cams.images) == ["camera2"] and cams.fan_geometry is None
    # the fused pane needs its camera and the fan, and delivers only itself
    fused = render_panes(frame_set, s.updated({"fusion_method": "plane"}), fan_height=360,
                         panes=["fused"])
    assert sorted(fused.images) == ["fused"] and fused.timings["camera_enhance"] > 0
    every = render_panes(frame_set, s, fan_height=360)
    assert sorted(every.images) == ["camera1", "camera2", "fused", "sonar"]
    assert set(every.timings) == {"camera_resize", "camera_enhance", "sonar_prepare", "fan",
                                  "overlay", "fusion", "display_resize"}


def test_panes_come_at_the_size_they_are_shown(frame_set: FrameSet) -> None:
    s = ViewSettings().updated({"fusion_method": "plane"})
    box = (300, 200)
    snapped = tuple(-(-v // DISPLAY_STEP_PX) * DISPLAY_STEP_PX for v in box)
    out = render_panes(frame_set, s, fan_height=360,
                       display=dict.fromkeys(("camera1", "camera2", "sonar", "fused"), box))
    cam = out.images["camera1"]
    w, h = fit_size((640, 360), (snapped[0], snapped[1]))
    assert cam.shape[:2] == (h, w) and w == snapped[0]  # 640x360 fitted into the box
    for p in ("sonar", "fused"):
        h, w = out.images[p].shape[:2]
        assert w <= snapped[0] and h <= snapped[1] and max(w - snapped[0], h - snapped[1]) > -3
    assert out.fan_geometry is not None and out.fan_geometry.shape == out.images["sonar"].shape[:2]
    # a pane without a box is at its working size
    full = render_panes(frame_set, s, fan_height=360, display={"camera1": None})
    assert full.images["camera1"].shape[:2] == (360, 640)
    assert full.work["camera1"] is full.images["camera1"]


def test_enhancing_at_the_display_size_looks_like_enhancing_then_shrinking(
        frame_set: FrameSet) -> None:
    s = ViewSettings()
    box = {"camera1": (320, 180)}
    at_display = render_panes(frame_set, s, fan_height=360, panes=["camera1"],
                              display=box).images["camera1"].astype(np.float32)
    ref = shrink(camera_work_image(frame_set.images["camera1"], s), (320, 180))
    assert at_display.shape == ref.shape
    err = float(np.abs(at_display - ref).mean())
    assert err < 8.0, err  # the same picture (a few grey levels)
    raw = shrink(frame_set.images["camera1"], (320, 180)).astype(np.float32)
    assert float(np.abs(raw - ref).mean()) > 3 * err  # ... and really enhanced
    off = render_panes(frame_set, s.updated({"enhance_at_display": False}), fan_height=360,
                       panes=["camera1"], display=box).images["camera1"]
    assert np.array_equal(off, ref)


def test_range_normalize_flattens_the_background_and_keeps_echoes() -> None:
    rng = np.random.default_rng(1)
    n, b = 800, 256
    level = 2.0 * np.exp(np.linspace(0, 4, n))[:, None]  # noise rising ~55x with range
    data = rng.rayleigh(1.0, (n, b)) * level / 1.25
    data[400:410, 100:120] *= 5  # an echo at mid range
    u8 = np.clip(data, 0, 255).astype(np.uint8)
    out = range_normalize(u8[:600])  # (before the far rows saturate)
    near, far = np.median(out[150:250]), np.median(out[500:590])
    assert abs(float(near) - float(far)) < 12  # one background level near and far
    assert np.median(out[400:410, 100:120]) > 3 * np.median(out[380:399])
    with pytest.raises(ValueError, match="uint8"):
        range_normalize(u8.astype(np.float32))
    with pytest.raises(ValueError, match="black"):
        range_normalize(u8, black=5.0, white=2.0)


def test_range_normalised_display_raises_the_phantoms_contrast(frame_set: FrameSet) -> None:
    from sonoptic.metrics import cnr
    from sonoptic.sim.dataset import cnr_rois

    assert frame_set.sonar_mask is not None
    t, bg = cnr_rois(frame_set.sonar_mask)
    auto = render_panes(frame_set, ViewSettings(), fan_height=360, panes=["sonar"])
    off = render_panes(frame_set, ViewSettings().updated({"sonar_auto_gain": "off"}),
                       fan_height=360, panes=["sonar"])
    assert auto.sonar_polar is not None and off.sonar_polar is not None
    assert cnr(auto.sonar_polar, t, bg) > 1.3 * cnr(off.sonar_polar, t, bg)
    # the far half no longer outshines the echo area
    far = auto.sonar_polar[-300:].mean()
    assert far < 0.6 * off.sonar_polar[-300:].mean()
    # the user's gain still acts on top
    brighter = render_panes(frame_set, ViewSettings().updated({"gain_db": 6.0}),
                            fan_height=360, panes=["sonar"])
    assert brighter.sonar_polar is not None
    assert brighter.sonar_polar.mean() > 1.5 * auto.sonar_polar.mean()
    with pytest.raises(ValueError, match="sonar_auto_gain"):
        ViewSettings().updated({"sonar_auto_gain": "maybe"})


@pytest.fixture()
def engine(tmp_path: Any) -> Iterator[Engine]:
    eng = Engine(RigSource(camera_size=(320, 180), fps=10), tmp_path, fan_height=180,
                 metrics_period_s=0.5)
    eng.start()
    try:
        _wait(lambda: all(eng.hub.latest(p) is not None for p in
                          ("camera1", "camera2", "sonar", "fused")), "first frames")
        yield eng
    finally:
        eng.close()


def test_engine_renders_only_watched_panes_at_their_size(engine: Engine) -> None:
    hub = engine.hub
    assert engine.status()["panes"]["camera1"]["watched"]  # nobody streams: all panes
    with hub.watch("sonar", (160, 96)):
        _wait(lambda: engine.watched == ("sonar",), "only the sonar watched")
        seq_cam = hub.latest("camera1").seq  # type: ignore[union-attr]
        seq_son = hub.latest("sonar").seq  # type: ignore[union-attr]
        _wait(lambda: hub.latest("sonar").seq > seq_son + 3, "new sonar frames")  # type: ignore[union-attr]
        assert hub.latest("camera1").seq == seq_cam  # type: ignore[union-attr]
        h, w = hub.latest("sonar").rgb.shape[:2]  # type: ignore[union-attr]
        assert w <= 160 and h <= 96
        st = engine.status()
        assert st["panes"]["sonar"]["watched"] and not st["panes"]["camera1"]["watched"]
        assert st["fan"]["height"] == h  # the measuring tool's geometry is the shown one
        assert st["stage_ms"]["camera_enhance"] == 0.0 and st["stage_ms"]["total"] > 0
        with hub.watch("sonar", None):  # a viewer that names no size: full size
            _wait(lambda: hub.latest("sonar").rgb.shape[0] == 180, "full-size sonar")  # type: ignore[union-attr]
        # a snapshot still holds every pane, at full size
        snap = engine.command({"cmd": "snapshot", "name": "watched_snap"})
        assert snap["ok"] and len(snap["files"]) == 5
    _wait(lambda: set(engine.watched) == {"camera1", "camera2", "sonar", "fused"},
          "every pane again")
    _wait(lambda: hub.latest("camera1").seq > seq_cam, "camera frames again")  # type: ignore[union-attr]


def test_streams_are_counted_and_name_their_size(gui_server: RunningServer) -> None:
    hub = gui_server.engine.hub
    with httpx.Client(base_url=gui_server.url, timeout=10) as c:
        bad = c.get("/stream/sonar", params={"token": TOKEN, "w": "wide", "h": "100"})
        assert bad.status_code == 400 and "'w'" in bad.text
        bad = c.get("/stream/sonar", params={"token": TOKEN, "w": "5", "h": "100"})
        assert bad.status_code == 400 and "16.." in bad.text
        with c.stream("GET", "/stream/camera2", params={"token": TOKEN, "w": "128",
                                                         "h": "96"}) as r:
            assert r.status_code == 200
            parts = r.iter_bytes()  # (kept: a dropped iterator closes the response)
            next(parts)
            assert (128, 96) in hub.viewers().get("camera2", [])
            _wait(lambda: hub.latest("camera2").rgb.shape[1] <= 128, "a small camera2 frame")  # type: ignore[union-attr]
    _wait(lambda: (128, 96) not in hub.viewers().get("camera2", []), "the viewer gone")


def test_parallel_render_gives_the_same_panes(frame_set: FrameSet) -> None:
    from concurrent.futures import ThreadPoolExecutor

    s = ViewSettings().updated({"fusion_method": "plane"})
    box = dict.fromkeys(("camera1", "camera2", "sonar", "fused"), (320, 240))
    serial = render_panes(frame_set, s, fan_height=360, display=box)
    with ThreadPoolExecutor(max_workers=2) as ex:
        parallel = render_panes(frame_set, s, fan_height=360, display=box, executor=ex)
    assert sorted(parallel.images) == sorted(serial.images)
    for p, img in serial.images.items():
        assert np.array_equal(parallel.images[p], img), p
