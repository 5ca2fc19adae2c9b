"""Fixtures of the GUI tests: a real server on loopback (small frames) and Debian's chromium."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]
TOKEN = "test-token-0123456789abcdef"


@dataclass
class RunningServer:
    engine: Any
    url: str
    port: int
    token: str
    output_dir: Path

    @property
    def page_url(self) -> str:
        return f"{self.url}/?token={self.token}"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_server(output_dir: Path, *, camera_size: tuple[int, int] = (320, 180),
                 fps: float = 10.0, **source_kw: Any) -> tuple[RunningServer, Any, Any]:
    """Engine + uvicorn in a thread; returns (server, uvicorn server, thread)."""
    import uvicorn

    from sonoptic.app.engine import Engine
    from sonoptic.app.server import ServerConfig, create_app
    from sonoptic.app.source import RigSource

    source = RigSource(camera_size=camera_size, fps=fps, **source_kw)
    engine = Engine(source, output_dir, fan_height=camera_size[1], metrics_period_s=1.0)
    port = free_port()
    app = create_app(engine, ServerConfig(token=TOKEN, port=port, status_period_s=0.25))
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port,
                                           log_level="warning", lifespan="on"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 60
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError("the GUI server did not start")
        time.sleep(0.05)
    # wait for the first frame of every pane
    while any(engine.hub.latest(p) is None for p in ("camera1", "camera2", "sonar", "fused")):
        if time.monotonic() > deadline:
            raise RuntimeError("no frames from the GUI engine")
        time.sleep(0.05)
    return (RunningServer(engine, f"http://127.0.0.1:{port}", port, TOKEN, output_dir),
            server, thread)


@pytest.fixture(scope="module")
def gui_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunningServer]:
    """One live server per test module (simulated rig, 320x180 cameras, 10 fps)."""
    out = tmp_path_factory.mktemp("gui_out")
    running, server, thread = start_server(out)
    try:
        yield running
    finally:
        server.should_exit = True
        thread.join(timeout=15)


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    """Headless Debian chromium driven by Playwright (no browser download)."""
    if not CHROMIUM.exists():
        pytest.skip("Debian's chromium is not installed (/usr/bin/chromium; .ci/run installs it)")
    playwright = pytest.importorskip("playwright.sync_api")
    with playwright.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()
