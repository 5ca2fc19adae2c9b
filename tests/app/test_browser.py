"""The GUI in real Chromium (Debian's package, driven by Playwright).

One server (simulated rig, 320x180 cameras) and one browser per module; each test opens
its own page. Images are read back from the page itself (element screenshots), so what
is checked is what the operator sees.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np
import pytest

from .conftest import TOKEN, RunningServer

pytestmark = pytest.mark.browser

PANES = ("camera1", "camera2", "sonar", "fused")
REPO = Path(__file__).resolve().parents[2]


def _wait(cond: Callable[[], Any], what: str, timeout: float = 20.0) -> Any:
    deadline = time.monotonic() + timeout
    while True:
        v = cond()
        if v:
            return v
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.1)


@pytest.fixture
def page(browser: Any, gui_server: RunningServer) -> Iterator[Any]:
    ctx = browser.new_context(viewport={"width": 1280, "height": 760})
    pg = ctx.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.goto(gui_server.page_url)
    pg.wait_for_selector("#link.ok", timeout=20000)
    try:
        yield pg
    finally:
        ctx.close()
    assert not errors, errors


def _pane_rgb(pg: Any, pane: str) -> np.ndarray:
    png = pg.locator(f'img[data-stream="{pane}"]').screenshot()
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    return img[:, :, ::-1].astype(np.float32)


def _log_text(pg: Any) -> str:
    return str(pg.locator("#log").inner_text())


def test_page_loads_with_every_pane_and_the_status(page: Any, gui_server: RunningServer,
                                                    tmp_path: Path) -> None:
    assert page.title().startswith("sonoptic")
    for pane in PANES:
        _wait(lambda p=pane: page.evaluate(
            f"document.querySelector('img[data-stream=\"{p}\"]').naturalWidth") > 0,
              f"{pane} image")
    _wait(lambda: "fps" in page.locator('.pane[data-pane="camera1"] [data-figs]').inner_text(),
          "pane figures")
    _wait(lambda: "UIQM" in page.locator('.pane[data-pane="camera1"] [data-figs]').inner_text(),
          "UIQM figure", timeout=30)
    _wait(lambda: "CNR" in page.locator('.pane[data-pane="sonar"] [data-figs]').inner_text(),
          "CNR figure", timeout=30)
    assert "CAMERA1" in page.locator("#devices").inner_text()
    assert "LIGHT1" in page.locator("#devices").inner_text()
    # the token left the address bar (it stays in the tab's session storage)
    assert "token" not in page.url
    shot = tmp_path / "gui.png"
    page.screenshot(path=str(shot))
    assert shot.stat().st_size > 10_000
    if os.environ.get("SONOPTIC_SCREENSHOT_DOCS"):
        shutil.copy(shot, REPO / "docs" / "gui-screenshot.png")


def test_every_pane_changes_over_time(page: Any) -> None:
    first = {p: _pane_rgb(page, p) for p in PANES}
    time.sleep(1.0)
    for p in PANES:
        diff = _wait(lambda p=p: float(np.abs(_pane_rgb(page, p) - first[p]).mean()) or None,
                     f"{p} to change")
        assert diff > 0.2, (p, diff)


def test_light_slider_brightens_the_simulated_light_and_camera(
        page: Any, gui_server: RunningServer) -> None:
    src = gui_server.engine.source
    page.locator('input[data-setting="enhance_camera"]').uncheck()  # raw camera brightness
    _wait(lambda: not gui_server.engine.settings.enhance_camera, "camera enhancement off")
    page.evaluate("lights(true, 0.1)")
    _wait(lambda: src.status()["lights"][0]["intensity"] == pytest.approx(0.1), "dim light")
    time.sleep(1.0)
    dark = float(_pane_rgb(page, "camera1").mean())
    page.locator("#lights-level").fill("100")  # the slider; fires change
    _wait(lambda: src.status()["lights"][0]["intensity"] == pytest.approx(1.0), "full light")
    bright = _wait(lambda: (lambda v: v if v > dark + 3 else None)(
        float(_pane_rgb(page, "camera1").mean())), "camera to brighten")
    assert bright > dark + 3
    _wait(lambda: "100 %" in page.locator("#lights-value").inner_text(), "slider readout")
    page.keyboard.press("l")  # shortcut: lights off
    _wait(lambda: not src.status()["lights"][0]["on"], "lights off by key")
    _wait(lambda: page.locator("#lights-toggle").inner_text() == "OFF", "toggle shows OFF")
    page.keyboard.press("l")
    page.locator('input[data-setting="enhance_camera"]').check()
    _wait(lambda: src.status()["lights"][0]["on"], "lights on by key")
    page.evaluate("lights(true, 0.7)")


def _tilt(src: Any) -> float:
    return float(src.status()["tilt_deg"]["camera1"])


def test_preset_selector_shows_its_sliders_and_changes_the_picture(
        page: Any, gui_server: RunningServer) -> None:
    eng = gui_server.engine
    clahe = page.locator('[data-control="clahe_clip_limit"]')
    gamma = page.locator('[data-control="contrast_gamma"]')
    smooth = page.locator('[data-control="sonar_smooth_rows"]')
    _wait(lambda: gamma.is_visible() and not clahe.is_visible() and smooth.is_visible(),
          "default preset sliders")
    assert "ENH default" in page.locator('.pane[data-pane="camera1"] [data-figs]').inner_text()
    # the sonar's own levels (auto gain "range" would divide the article's brightening
    # out again), through the page's own control
    page.locator('select[data-setting="sonar_auto_gain"]').select_option("off")
    _wait(lambda: eng.settings.sonar_auto_gain == "off", "auto gain off on the server")
    time.sleep(0.5)
    before = {p: _pane_rgb(page, p) for p in ("camera1", "sonar")}
    page.locator('select[data-setting="camera_preset"]').select_option("article")
    page.locator('select[data-setting="sonar_preset"]').select_option("article")
    _wait(lambda: eng.settings.camera_preset == "article" and eng.settings.sonar_preset
          == "article", "article presets on the server")
    _wait(lambda: clahe.is_visible() and not gamma.is_visible() and not smooth.is_visible(),
          "article preset sliders")
    # the sliders show the preset's values
    _wait(lambda: page.locator('[data-val="clahe_clip_limit"]').inner_text() == "20", "CLAHE")
    assert page.locator('input[data-setting="alpha"]').input_value() == "1.8"
    _wait(lambda: "ENH article" in page.locator(
        '.pane[data-pane="camera1"] [data-figs]').inner_text(), "pane names the preset")
    cam = _wait(lambda: (lambda d: d if d > 3 else None)(
        float(np.abs(_pane_rgb(page, "camera1") - before["camera1"]).mean())), "camera change")
    son = _wait(lambda: (lambda d: d if d > 3 else None)(
        float(_pane_rgb(page, "sonar").mean() - before["sonar"].mean())), "sonar brighter")
    assert cam > 3 and son > 3
    # a slider of the preset acts; back to default resets the values
    page.locator('input[data-setting="clahe_clip_limit"]').fill("2")
    _wait(lambda: eng.settings.clahe_clip_limit == 2.0, "CLAHE 2 on the server")
    page.locator('select[data-setting="camera_preset"]').select_option("default")
    page.locator('select[data-setting="sonar_preset"]').select_option("default")
    _wait(lambda: eng.settings.camera_params() == type(eng.settings.camera_params()).preset(
        "default") and eng.settings.sonar_preset == "default", "default preset again")
    _wait(lambda: gamma.is_visible() and not clahe.is_visible(), "default sliders again")
    page.locator('select[data-setting="sonar_auto_gain"]').select_option("range")
    _wait(lambda: eng.settings.sonar_auto_gain == "range", "auto gain back on")


def test_tilt_slider_moves_the_servo_and_the_view(page: Any, gui_server: RunningServer) -> None:
    src = gui_server.engine.source
    _wait(lambda: page.locator('.tilt[data-sensor="camera1"]').count() == 1, "tilt rows")
    before = _pane_rgb(page, "camera1")
    page.locator('.tilt[data-sensor="camera1"] input').fill("10")
    _wait(lambda: _tilt(src) == pytest.approx(10.0, abs=0.05), "servo at 10")
    _wait(lambda: float(np.abs(_pane_rgb(page, "camera1") - before).mean()) > 5, "view moves")
    _wait(lambda: "+10°" in page.locator('.tilt[data-sensor="camera1"] .val').inner_text(),
          "tilt readout in degrees")
    page.locator('.tilt[data-sensor="camera1"]').click()
    page.keyboard.press("ArrowDown")  # shortcut: tilt down 5 deg
    _wait(lambda: _tilt(src) == pytest.approx(5.0, abs=0.05), "tilt by key")
    page.keyboard.press("c")  # centre
    _wait(lambda: _tilt(src) == pytest.approx(0.0, abs=0.05), "centred")
    page.evaluate("send({cmd: 'tilt', sensor: 'camera1', deg: -17})")


def test_quick_tilt_presses_add_up(page: Any, gui_server: RunningServer) -> None:
    """Two presses before the status reports the first step go two steps (each counts from
    the last commanded tilt, not the last reported one, which lags under load)."""
    src = gui_server.engine.source
    _wait(lambda: page.locator('.tilt[data-sensor="camera1"]').count() == 1, "tilt rows")
    page.locator('.tilt[data-sensor="camera1"] .name').click()
    page.keyboard.press("c")
    _wait(lambda: _tilt(src) == pytest.approx(0.0, abs=0.05), "centred")
    time.sleep(0.5)  # the page has seen the centred servo
    page.keyboard.press("ArrowUp")
    page.keyboard.press("ArrowUp")
    _wait(lambda: _tilt(src) == pytest.approx(10.0, abs=0.05), "two steps up")
    page.keyboard.press("c")
    _wait(lambda: _tilt(src) == pytest.approx(0.0, abs=0.05), "centred again")
    page.evaluate("send({cmd: 'tilt', sensor: 'camera1', deg: -17})")


def test_record_button_produces_a_bag_rosbags_reads(page: Any,
                                                    gui_server: RunningServer) -> None:
    from rosbags.highlevel import AnyReader

    from sonoptic.io.rosbag import sonar_typestore

    page.locator("#rec-name").fill("browser_dive")
    page.locator("#rec-btn").click()
    _wait(lambda: "REC 00:0" in page.locator("#rec").inner_text(), "REC indicator")
    time.sleep(1.5)
    page.locator("#marker-label").fill("buoy")
    page.locator("#marker-btn").click()
    _wait(lambda: "marker saved" in _log_text(page), "marker reply")
    # a closed tab loses nothing: the recording runs in the server
    page.reload()
    page.wait_for_selector("#link.ok", timeout=20000)
    _wait(lambda: "browser_dive" in page.locator("#rec-info").inner_text(), "still recording")
    page.keyboard.press("r")  # shortcut: stop
    _wait(lambda: "recording saved browser_dive" in _log_text(page), "stop reply", timeout=30)
    _wait(lambda: page.locator("#rec").inner_text() == "● REC OFF", "REC OFF shown")
    bag = gui_server.output_dir / "browser_dive"
    with AnyReader([bag], default_typestore=sonar_typestore()) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts["/sonar/image"] >= 5 and counts["/camera1/image_raw/compressed"] >= 5
    assert counts["/sonoptic/markers"] == 1


def test_snapshot_button_writes_its_files(page: Any, gui_server: RunningServer) -> None:
    page.locator("#snap-btn").click()
    _wait(lambda: "snapshot snapshot_" in _log_text(page), "snapshot reply")
    folders = sorted(gui_server.output_dir.glob("snapshot_*"))
    assert folders
    names = sorted(p.name for p in folders[-1].iterdir())
    assert names == sorted([f"{p}.png" for p in PANES] + ["metrics.json"])


def test_measuring_tool_reads_bearing_range_and_distance(page: Any) -> None:
    view = page.locator('.pane[data-pane="sonar"] .view')
    box = page.locator('img[data-stream="sonar"]').bounding_box()
    cx, bottom = box["x"] + box["width"] / 2, box["y"] + box["height"]
    _wait(lambda: page.evaluate("state.fan !== undefined && document.querySelector("
                                "'img[data-stream=sonar]').naturalWidth > 0"), "the fan")

    def hover() -> str | None:  # (moves a pixel each time: a fresh mousemove event)
        hover.dx = 1 - getattr(hover, "dx", 0)  # type: ignore[attr-defined]
        page.mouse.move(cx + hover.dx, bottom - box["height"] * 0.45)  # type: ignore[attr-defined]
        got = str(view.locator(".readout").inner_text())
        return got if "bearing" in got else None

    text = _wait(hover, "the hover readout", timeout=10)
    assert "bearing" in text and "range" in text and " m" in text
    page.mouse.click(cx - 30, bottom - box["height"] * 0.5)
    page.mouse.click(cx + 30, bottom - box["height"] * 0.5)
    assert "distance" in view.locator(".readout").inner_text()


def test_bad_value_dropped_link_and_vanished_sensor_show_in_the_page(
        page: Any, gui_server: RunningServer) -> None:
    page.evaluate("send({cmd: 'tilt', sensor: 'camera1', deg: 90})")
    _wait(lambda: "-45..45" in _log_text(page), "error shown for a bad value")
    assert page.locator("#log .err").count() >= 1
    # dropped WebSocket: the page says so and reconnects
    page.evaluate("state.ws.close()")
    _wait(lambda: "LINK DOWN" in page.locator("#link").inner_text(), "link down shown")
    _wait(lambda: page.locator("#link").inner_text() == "LINK OK", "reconnected")
    # a sensor that disappears
    src = gui_server.engine.source
    src.set_connected("camera2", False)
    try:
        _wait(lambda: "dead" in (page.locator('.pane[data-pane="camera2"]').get_attribute(
            "class") or ""), "NO SIGNAL on camera2", timeout=15)
        assert page.locator('.pane[data-pane="camera1"].dead').count() == 0
    finally:
        src.set_connected("camera2", True)
    _wait(lambda: "dead" not in (page.locator('.pane[data-pane="camera2"]').get_attribute(
        "class") or ""), "camera2 back", timeout=15)
    with httpx.Client(base_url=gui_server.url, timeout=10) as c:  # the server kept serving
        assert c.get("/api/status", params={"token": TOKEN}).status_code == 200


def test_enlarge_a_pane(page: Any, gui_server: RunningServer) -> None:
    hub = gui_server.engine.hub

    def boxes() -> dict[str, list[Any]]:
        return hub.viewers()

    _wait(lambda: all(len(boxes().get(p, [])) == 1 for p in PANES), "every pane streamed")
    small = boxes()["sonar"][0]
    page.keyboard.press("3")
    _wait(lambda: "single" in (page.locator("#panes").get_attribute("class") or ""), "single")
    assert page.locator('.pane[data-pane="camera1"]').is_hidden()
    # hidden panes stop streaming (nothing rendered for them); the big one streams larger
    _wait(lambda: set(boxes()) == {"sonar"} and len(boxes()["sonar"]) == 1
          and boxes()["sonar"][0] != small, "only the enlarged pane streamed")
    big = boxes()["sonar"][0]
    assert big[0] > small[0] and big[1] > small[1]
    _wait(lambda: gui_server.engine.watched == ("sonar",), "the engine renders one pane")
    page.keyboard.press("Escape")
    _wait(lambda: page.locator('.pane[data-pane="camera1"]').is_visible(), "grid again")
    _wait(lambda: all(len(boxes().get(p, [])) == 1 for p in PANES), "every pane again")
    # a hidden tab closes all its streams, and opens them again when shown
    hide = ("(h) => { Object.defineProperty(document, 'hidden', {value: h, configurable: true});"
            " document.dispatchEvent(new Event('visibilitychange')); }")
    page.evaluate(hide, True)
    _wait(lambda: not boxes(), "no stream while hidden")
    page.evaluate(hide, False)
    _wait(lambda: all(len(boxes().get(p, [])) == 1 for p in PANES), "streams after showing")
