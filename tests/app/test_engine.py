"""The GUI engine without a browser: commands, devices, recording, snapshot, status."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

from sonoptic.app.engine import Engine, read_stamp, stamp_code
from sonoptic.app.source import RigSource
from sonoptic.app.views import PANES, ControlError, ViewSettings


@pytest.fixture(scope="module")
def engine(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Engine]:
    out = tmp_path_factory.mktemp("engine_out")
    eng = Engine(RigSource(camera_size=(320, 180), fps=10), out, fan_height=180,
                 metrics_period_s=0.5)
    eng.start()
    try:
        _wait(lambda: all(eng.hub.latest(p) is not None for p in PANES), "first frames")
        yield eng
    finally:
        eng.close()


def _wait(cond, what: str, timeout: float = 30.0) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def _fresh(engine: Engine, pane: str) -> np.ndarray:
    """The RGB of a pane frame captured after this call."""
    t0 = time.time_ns()

    def new() -> bool:
        fr = engine.hub.latest(pane)
        return fr is not None and fr.capture_wall_ns > t0

    _wait(new, f"a new {pane} frame")
    return engine.hub.latest(pane).rgb  # type: ignore[union-attr]


def _ok(engine: Engine, msg: dict) -> dict:  # type: ignore[type-arg]
    reply = engine.command(msg)
    assert reply["ok"], reply
    return reply


def _settled(engine: Engine) -> None:
    """Wait until the devices' outputs reached their targets (lights, servos)."""
    def done() -> bool:
        dev = engine.status()["devices"]
        tilts = engine.source.rig.device_states()
        return all(abs(li["output"] - (li["intensity"] if li["on"] else 0)) < 1e-6
                   for li in dev["lights"]) and all(
            abs(s.value - s.target) < 0.05 for s in tilts.values() if s.kind == "tilt")
    _wait(done, "devices to settle", timeout=10)


def test_lights_switch_and_dim_the_simulated_lights(engine: Engine) -> None:
    # the raw camera (the enhancement's auto-levels would hide the light's level)
    _ok(engine, {"cmd": "settings", "values": {"enhance_camera": False}})
    _ok(engine, {"cmd": "lights", "on": True, "intensity": 0.1})
    _settled(engine)
    dark = float(_fresh(engine, "camera1").mean())
    st = engine.status()["devices"]["lights"]
    assert all(li["intensity"] == pytest.approx(0.1) and li["on"] for li in st)
    _ok(engine, {"cmd": "lights", "intensity": 1.0})
    _settled(engine)
    bright = float(_fresh(engine, "camera1").mean())
    assert bright > dark + 3, (dark, bright)
    _ok(engine, {"cmd": "lights", "on": False})
    assert not engine.status()["devices"]["lights"][0]["on"]
    _ok(engine, {"cmd": "settings", "values": {"enhance_camera": True}})
    _ok(engine, {"cmd": "lights", "on": True, "intensity": 0.7})


def test_tilt_moves_the_servo_and_the_view(engine: Engine) -> None:
    before = _fresh(engine, "camera1").astype(np.float32)
    _ok(engine, {"cmd": "tilt", "sensor": "camera1", "deg": 10})
    _settled(engine)
    assert engine.status()["devices"]["tilt_deg"]["camera1"] == pytest.approx(10.0, abs=0.05)
    after = _fresh(engine, "camera1").astype(np.float32)
    assert float(np.abs(after - before).mean()) > 5
    _ok(engine, {"cmd": "tilt", "sensor": "camera1", "deg": -17})


@pytest.mark.parametrize("msg, words", [
    ({"cmd": "tilt", "sensor": "camera1", "deg": 60}, "-45..45"),
    ({"cmd": "tilt", "sensor": "camera9", "deg": 0}, "camera9"),
    ({"cmd": "tilt", "sensor": "camera1", "deg": "up"}, "'deg'"),
    ({"cmd": "lights", "intensity": 1.5}, "0..1"),
    ({"cmd": "lights", "on": "yes"}, "'on'"),
    ({"cmd": "settings", "values": {"opacity": 2}}, "'opacity'"),
    ({"cmd": "settings", "values": {"colormap": "rainbow"}}, "'colormap'"),
    ({"cmd": "settings", "values": {"nope": 1}}, "'nope'"),
    ({"cmd": "record", "action": "start", "name": "../escape"}, "bad file name"),
    ({"cmd": "marker", "label": "x"}, "no recording"),
    ({"cmd": "replay", "action": "play"}, "--recording"),
    ({"cmd": "fly"}, "unknown command"),
    (["not", "an", "object"], "JSON object"),
])
def test_bad_commands_are_refused_with_the_reason(engine: Engine, msg: object,
                                                   words: str) -> None:
    reply = engine.command(msg)
    assert not reply["ok"] and words in reply["error"]
    assert engine.hub.latest("camera1") is not None  # still serving


def test_settings_change_the_panes(engine: Engine) -> None:
    raw = _fresh(engine, "sonar").astype(np.float32)
    _ok(engine, {"cmd": "settings", "values": {"colormap": "gray", "rings": False,
                                                "bearing_lines": False}})
    grey = _fresh(engine, "sonar")
    inside = grey[100:170, 140:190]  # around the apex, inside the fan
    assert np.array_equal(inside[..., 0], inside[..., 1])
    assert float(np.abs(grey.astype(np.float32) - raw).mean()) > 5
    _ok(engine, {"cmd": "settings", "values": {"enhance_camera": True}})
    assert engine.status()["settings"]["enhance_camera"] is True
    _fresh(engine, "camera1")
    _ok(engine, {"cmd": "settings", "values": {"fusion_view": "camera", "opacity": 0.8}})
    fused = _fresh(engine, "fused")
    assert fused.shape == (180, 320, 3)
    _ok(engine, {"cmd": "settings", "values": ViewSettings().to_dict()})


def test_view_settings_validation() -> None:
    s = ViewSettings().updated({"median_ksize": 7, "gain_db": 6})
    assert s.median_ksize == 7 and s.gain_db == 6.0
    with pytest.raises(ControlError, match="odd"):
        ViewSettings().updated({"median_ksize": 4})
    with pytest.raises(ControlError, match="true or false"):
        ViewSettings().updated({"rings": 1})


def test_enhancement_presets_defaults_and_reset() -> None:
    from sonoptic.optical import EnhanceParams
    from sonoptic.sonar.enhance import SonarEnhanceParams

    s = ViewSettings()
    assert s.enhance_camera and s.enhance_sonar
    assert s.camera_preset == "default" and s.sonar_preset == "default"
    assert s.camera_params() == EnhanceParams.preset("default")
    assert s.sonar_params() == SonarEnhanceParams.preset("default")
    a = s.updated({"clahe_clip_limit": 5.0}).updated({"camera_preset": "article"})
    assert a.camera_params() == EnhanceParams.preset("article")  # reset, not 5.0
    assert (a.alpha, a.beta, a.clahe_clip_limit) == (1.8, 1.3, 20.0)
    b = a.updated({"camera_preset": "default", "denoise_sigma": 2.0})  # preset, then value
    assert b.camera_params() == EnhanceParams.preset("default").replace(denoise_sigma=2.0)
    c = s.updated({"sonar_preset": "article"})
    assert c.sonar_params() == SonarEnhanceParams.preset("article")
    assert (c.sonar_gamma, c.sonar_smooth_rows) == (0.2, 1)
    summary = c.enhancement_summary()
    assert summary["sonar"]["preset"] == "article" and summary["sonar"]["params"]["gamma"] == 0.2
    assert summary["camera"]["preset"] == "default"
    presets = ViewSettings.presets()
    assert "clahe_clip_limit" in presets["camera"]["article"]["controls"]
    assert "clahe_clip_limit" not in presets["camera"]["default"]["controls"]
    assert presets["camera"]["default"]["values"]["contrast_gamma"] == 1.2
    assert "sonar_smooth_rows" in presets["sonar"]["default"]["controls"]
    # the default preset's gray world follows the image unless "auto" is switched off
    assert s.gray_world_auto and "gray_world_auto" in presets["camera"]["default"]["controls"]
    fixed = s.updated({"gray_world_auto": False, "gray_world_strength": 0.8})
    assert fixed.camera_params() == EnhanceParams.preset("default").replace(
        gray_world_auto=False, gray_world_strength=0.8)
    assert not s.updated({"camera_preset": "article"}).gray_world_auto
    for bad, match in (({"camera_preset": "fancy"}, "camera_preset.*one of"),
                       ({"sonar_preset": 2}, "sonar_preset"),
                       ({"contrast_gamma": 0.0}, "contrast_gamma.*0.1..10"),
                       ({"sonar_smooth_rows": 4}, "odd"),
                       ({"gray_world_strength": 1.5}, "gray_world_strength"),
                       ({"camera_preset": "article", "alpha": "x"}, "alpha")):
        with pytest.raises(ControlError, match=match):
            s.updated(bad)


def test_switching_the_preset_changes_the_panes_and_is_reported(engine: Engine) -> None:
    # the sonar's own levels: the range-normalised display would divide gamma's
    # brightening out again
    _ok(engine, {"cmd": "settings", "values": {"sonar_auto_gain": "off"}})
    default = _fresh(engine, "camera1").astype(np.float32)
    sonar_default = _fresh(engine, "sonar").astype(np.float32)
    _ok(engine, {"cmd": "settings", "values": {"camera_preset": "article",
                                                "sonar_preset": "article"}})
    st = engine.status()
    assert st["enhancement"]["camera"]["preset"] == "article"
    assert st["enhancement"]["camera"]["params"]["contrast"] == "clahe"
    assert st["enhancement"]["sonar"]["params"]["gamma"] == 0.2
    assert st["presets"]["sonar"]["article"]["controls"] == ["median_ksize", "sonar_gamma"]
    article = _fresh(engine, "camera1").astype(np.float32)
    sonar_article = _fresh(engine, "sonar").astype(np.float32)
    assert float(np.abs(article - default).mean()) > 3
    # gamma 0.2 brightens the water, gamma 1.5 darkens it
    assert float(sonar_article.mean()) > float(sonar_default.mean()) + 3
    reply = engine.command({"cmd": "settings", "values": {"camera_preset": "nope"}})
    assert not reply["ok"] and "camera_preset" in reply["error"]
    snap = _ok(engine, {"cmd": "snapshot", "name": "preset_snap"})
    meta = json.loads((engine.output_dir / snap["file"] / "metrics.json").read_text())
    assert meta["enhancement"]["camera"]["preset"] == "article"
    assert meta["enhancement"]["sonar"]["preset"] == "article"
    _ok(engine, {"cmd": "settings", "values": {"sonar_auto_gain": "range"}})
    _ok(engine, {"cmd": "settings", "values": {"camera_preset": "default",
                                                "sonar_preset": "default"}})


def test_record_start_stop_writes_a_bag_rosbags_reads(engine: Engine) -> None:
    from rosbags.highlevel import AnyReader

    from sonoptic.io.rosbag import sonar_typestore

    reply = _ok(engine, {"cmd": "record", "action": "start", "name": "dive_01"})
    assert reply["file"] == "dive_01"
    _fresh(engine, "camera1")
    _ok(engine, {"cmd": "marker", "label": "wreck", "bearing_deg": 12.5, "range_m": 4.2,
                 "pane": "sonar"})
    _fresh(engine, "camera1")
    assert engine.status()["devices"]["recording"]["file"] == "dive_01"
    done = _ok(engine, {"cmd": "record", "action": "stop"})
    assert done["size_bytes"] > 0
    path = engine.output_dir / "dive_01"
    with AnyReader([path], default_typestore=sonar_typestore()) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics["/sonar/image"] == "marine_acoustic_msgs/msg/ProjectedSonarImage"
        assert topics["/camera1/image_raw/compressed"] == "sensor_msgs/msg/CompressedImage"
        markers = [reader.deserialize(raw, c.msgtype).data for c, _, raw in reader.messages(
            [c for c in reader.connections if c.topic == "/sonoptic/markers"])]
        n_sonar = sum(1 for _ in reader.messages(
            [c for c in reader.connections if c.topic == "/sonar/image"]))
    assert n_sonar >= 2
    assert json.loads(markers[0])["label"] == "wreck"
    # the same name again is refused; nothing is overwritten
    again = engine.command({"cmd": "record", "action": "start", "name": "dive_01"})
    assert not again["ok"] and "exists" in again["error"]


def test_the_simulated_sonar_pane_has_its_cnr(engine: Engine) -> None:
    # the frame set carries the simulator's phantom footprint of that very ping (also when
    # the simulator has rendered the next frame meanwhile), so the CNR is a number
    _wait(lambda: (engine.metrics.get("sonar") or {}).get("cnr") is not None, "sonar CNR")
    assert engine.source.latest().sonar_mask is not None


def test_snapshot_writes_every_pane_and_the_metrics(engine: Engine) -> None:
    # the metrics of each sensor arrive on their own thread: wait for both it checks
    _wait(lambda: "sonar" in engine.metrics and "camera1" in engine.metrics, "metrics")
    reply = _ok(engine, {"cmd": "snapshot", "name": "snap_a"})
    folder = engine.output_dir / "snap_a"
    assert sorted(reply["files"]) == sorted([f"{p}.png" for p in PANES] + ["metrics.json"])
    for p in PANES:
        img = cv2.imread(str(folder / f"{p}.png"))
        assert img is not None and img.size > 0
    meta = json.loads((folder / "metrics.json").read_text())
    assert meta["metrics"]["camera1"]["uiqm"] is not None
    assert "cnr" in meta["metrics"]["sonar"]


def test_a_vanished_sensor_shows_in_the_status(engine: Engine) -> None:
    engine.source.set_connected("camera2", False)
    try:
        _wait(lambda: not engine.status()["devices"]["sensors"]["camera2"]["connected"],
              "camera2 reported disconnected", timeout=10)
        _wait(lambda: not engine.status()["panes"]["camera2"]["live"], "pane not live",
              timeout=10)
        _fresh(engine, "camera1")  # the rest keeps running
        assert engine.status()["panes"]["camera1"]["live"]
    finally:
        engine.source.set_connected("camera2", True)
    _wait(lambda: engine.status()["devices"]["sensors"]["camera2"]["connected"], "back")


def test_frame_stamp_round_trip() -> None:
    img = np.full((40, 200, 3), 90, np.uint8)
    stamp_code(img, 123456)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 70])
    assert read_stamp(cv2.imdecode(buf, cv2.IMREAD_COLOR)) == 123456


def test_replay_plays_a_recording_in_step(engine: Engine, tmp_path: Path) -> None:
    _ok(engine, {"cmd": "record", "action": "start", "name": "for_replay"})
    time.sleep(1.5)
    _ok(engine, {"cmd": "record", "action": "stop"})
    rep = Engine(RigSource(recording=engine.output_dir / "for_replay"), tmp_path,
                 fan_height=180)
    rep.start()
    try:
        _wait(lambda: all(rep.hub.latest(p) is not None for p in PANES),
              "replayed frames (the fused pane from the recorded simulated rig)")
        st = rep.status()["devices"]
        assert st["mode"] == "replay" and st["replay"]["duration_s"] > 0.5
        r = rep.command({"cmd": "replay", "action": "pause"})
        assert r["ok"] and r["replay"]["paused"]
        r = rep.command({"cmd": "replay", "action": "seek", "position_s": 0.2, "speed": 2})
        assert r["ok"] and r["replay"]["position_s"] == pytest.approx(0.2, abs=0.05)
        bad = rep.command({"cmd": "replay", "action": "seek", "position_s": 99})
        assert not bad["ok"] and "position_s" in bad["error"]
        lights = rep.command({"cmd": "lights", "on": False})
        assert not lights["ok"] and "replaying" in lights["error"]
        # camera and sonar shown are from the same instant of the recording
        fs = rep.source.latest()
        assert fs is not None and fs.sonar is not None
        assert abs(fs.sonar.timestamp_ns - fs.timestamp_ns) < 0.2e9
    finally:
        rep.close()


def test_a_rig_file_with_a_gui_section_opens(tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    import yaml

    from sonoptic.acquisition import DEFAULT_RIG
    from sonoptic.commands.serve import token_from

    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump({**DEFAULT_RIG, "simulator": {"camera_size": [64, 36]},
                                   "gui": {"token": "rig-token-0123456789abcdef"}}))
    src = RigSource(rig_path=rig)
    try:
        assert src.sensors == ["camera1", "camera2", "sonar"] and src.mode == "live"
    finally:
        src.close()
    monkeypatch.delenv("SONOPTIC_TOKEN", raising=False)
    assert token_from(rig)[0] == "rig-token-0123456789abcdef"
    bad = tmp_path / "bad.yaml"
    bad.write_text("sources: 3\n")
    with pytest.raises(ValueError, match="sources"):
        RigSource(rig_path=bad)


def test_stereo_fusion_method_fits_a_plane_and_moves_the_colour(tmp_path: Path) -> None:
    # 640x360: at 320x180 the stereo pair has too little texture for a plane fit
    eng = Engine(RigSource(camera_size=(640, 360), fps=5), tmp_path, fan_height=360,
                 metrics_period_s=5.0)
    eng.start()
    try:
        _wait(lambda: eng.hub.latest("fused") is not None, "first fused frame")
        _ok(eng, {"cmd": "settings", "values": {"fusion_method": "plane"}})
        centre = _fresh(eng, "fused").astype(np.float32)
        assert eng.status()["panes"]["fused"]["note"] is None
        _ok(eng, {"cmd": "settings", "values": {"fusion_method": "stereo"}})
        _wait(lambda: (eng.status()["panes"]["fused"]["note"] or "").startswith(
            "stereo plane"), "a stereo plane", timeout=40)
        plane = eng.stereo.current
        assert plane is not None and 1.0 < plane.offset_m < 20.0  # the scene, metres away
        stereo = _fresh(eng, "fused").astype(np.float32)
        assert stereo.shape == centre.shape
        assert float(np.abs(stereo - centre).mean()) > 2  # the colour lands elsewhere
        reply = eng.command({"cmd": "settings", "values": {"fusion_method": "sgbm"}})
        assert not reply["ok"] and "stereo" in reply["error"]
        # camera panes at pane resolution; the fused pane still maps the full camera
        assert _fresh(eng, "camera1").shape == (360, 640, 3)
        _ok(eng, {"cmd": "settings", "values": {"camera_max_width": 320}})
        time.sleep(0.3)
        assert _fresh(eng, "camera1").shape == (180, 320, 3)
        small = _fresh(eng, "fused").astype(np.float32)
        assert small.shape == stereo.shape and eng.pane_errors.get("fused") is None
        assert float(np.abs(small - stereo).mean()) < 10  # the same picture, a bit softer
        assert _fresh(eng, "sonar").shape[0] == 360  # the engine's fan height (no viewer)
        _ok(eng, {"cmd": "settings", "values": {"fan_max_height": 200}})
        time.sleep(0.3)
        assert _fresh(eng, "sonar").shape[0] == 200
        assert _fresh(eng, "fused").shape[0] == 200 and eng.pane_errors.get("fused") is None
        _wait(lambda: (eng.status()["fan"] or {}).get("height") == 200, "fan geometry")
        reply = eng.command({"cmd": "settings", "values": {"camera_max_width": -5}})
        assert not reply["ok"] and "camera_max_width" in reply["error"]
    finally:
        eng.close()


def test_stereo_without_texture_falls_back_to_the_centre_plane(engine: Engine) -> None:
    import dataclasses

    from sonoptic.app.fusion_view import StereoPlaneFitter
    from sonoptic.app.views import render_panes

    def complete() -> object:  # a set with both cameras and the sonar (the source may
        fs = engine.source.latest()  # hand out partial sets while a sensor restarts)
        return fs if fs is not None and fs.sonar is not None and len(fs.images) == 2 else None

    _wait(lambda: complete() is not None, "a complete frame set")
    fs = complete()
    assert fs is not None
    flat = {n: np.full_like(img, 90) for n, img in fs.images.items()}  # nothing to match
    fs = dataclasses.replace(fs, images=flat)
    s = ViewSettings().updated({"fusion_method": "stereo"})
    fitter = StereoPlaneFitter()
    try:
        first = render_panes(fs, s, fan_height=180, stereo=fitter)
        assert first.notes["fused"].startswith("centre plane (stereo plane:")
        assert "fused" in first.images  # the pane stays live
        _wait(lambda: fitter.error is not None, "the failed fit", timeout=30)
        again = render_panes(fs, s, fan_height=180, stereo=fitter)
        assert again.notes["fused"].startswith("centre plane")
        assert fitter.error in again.notes["fused"] and fitter.current is None
        none = render_panes(fs, s, fan_height=180)  # no fitter at all
        assert none.notes["fused"] == "centre plane (no stereo fitter)"
    finally:
        fitter.close()
