"""Replay in the page: a recording made by the GUI played back with slider, speed, pause."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import pytest

from sonoptic.app.engine import Engine
from sonoptic.app.source import RigSource

from .conftest import RunningServer, start_server
from .test_browser import _wait

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def replay_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunningServer]:
    out = tmp_path_factory.mktemp("replay_out")
    eng = Engine(RigSource(camera_size=(320, 180), fps=10), out, fan_height=180)
    eng.start()
    try:
        _wait(lambda: eng.hub.latest("sonar") is not None, "live frames", timeout=60)
        assert eng.command({"cmd": "record", "action": "start", "name": "to_replay"})["ok"]
        time.sleep(3.0)
        assert eng.command({"cmd": "record", "action": "stop"})["ok"]
    finally:
        eng.close()
    running, server, thread = start_server(out, recording=out / "to_replay")
    try:
        yield running
    finally:
        server.should_exit = True
        thread.join(timeout=15)


def test_replay_controls_in_the_page(browser: Any, replay_server: RunningServer) -> None:
    ctx = browser.new_context(viewport={"width": 1280, "height": 760})
    page = ctx.new_page()
    try:
        page.goto(replay_server.page_url)
        page.wait_for_selector("#link.ok", timeout=20000)
        _wait(lambda: page.locator("#mode").inner_text() == "REPLAY", "REPLAY mode")
        _wait(lambda: page.locator("#replay-box").is_visible(), "replay controls")
        src = replay_server.engine.source
        page.locator("#play-btn").click()  # pause (it starts playing)
        _wait(lambda: src.status()["replay"]["paused"], "paused")
        dur = src.status()["replay"]["duration_s"]
        assert dur > 1.5
        page.locator("#replay-pos").fill(f"{dur / 2:.2f}")  # the position slider
        _wait(lambda: abs(src.status()["replay"]["position_s"] - dur / 2) < 0.1, "seek")
        page.locator("#replay-speed").select_option("2")
        _wait(lambda: src.status()["replay"]["speed"] == 2.0, "speed 2x")
        # shortcuts are ignored while a select has the focus (its own keys): leave it first
        page.locator("#replay-speed").evaluate("e => e.blur()")
        # the page toggles from the state it shows: wait until it shows "paused" (▶)
        _wait(lambda: page.locator("#play-btn").inner_text() == "▶", "page shows paused")
        page.keyboard.press(" ")  # play again
        _wait(lambda: not src.status()["replay"]["paused"], "playing")
        for pane in ("camera1", "camera2", "sonar", "fused"):
            _wait(lambda p=pane: page.evaluate(
                f"document.querySelector('img[data-stream=\"{p}\"]').naturalWidth") > 0,
                  f"replayed {pane}")
        # devices cannot be driven during a replay: the page says why
        page.keyboard.press("l")
        _wait(lambda: "replaying" in page.locator("#log").inner_text(), "refusal shown")
    finally:
        ctx.close()
