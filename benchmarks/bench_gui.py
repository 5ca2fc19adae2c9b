"""GUI benchmark: frames/s per pane and capture -> displayed latency with browsers on loopback.

The engine paints each frame's number into a corner of every pane (``Engine(stamp=True)``,
benchmark only) and logs the frame's capture time. Each headless Chromium (Debian's
package, driven by Playwright) opens the page at 1280x800 and, on every animation frame,
draws the top-left corner of every pane's ``<img>`` (the MJPEG stream) into a canvas,
decodes the number, and records the time it first saw it. Latency = display time -
capture time (same machine clock); frames/s = distinct frames displayed per second.

Sources (``--source``):

``loop``  25 pre-rendered frame sets of the simulated rig (2 cameras at ``--size`` and the
          768-beam sonar) looped at ``--fps``: the GUI's own cost (render, fusion, JPEG,
          transport, browser decode), without the simulator's render time;
``sim``   the live simulated rig through :mod:`sonoptic.acquisition` (the simulator
          renders every frame, which on 2 cores caps the rate by itself).

Run: ``.venv/bin/python benchmarks/bench_gui.py [--source loop|sim|both] [--seconds 20]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).parent))

CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]
PANES = ("camera1", "camera2", "sonar", "fused")
TOKEN = "bench-token-0123456789abcdef"

# decodes Engine.stamp_code (24 bits, 6 px cells in row 3..9) from each pane's <img>
PROBE_JS = """
() => {
  const panes = __PANES__;
  const cv = document.createElement('canvas'); cv.width = 160; cv.height = 12;
  const g = cv.getContext('2d', {willReadFrequently: true});
  window.__seen = {}; window.__log = [];
  for (const p of panes) window.__seen[p] = -1;
  function tick() {
    const now = performance.timeOrigin + performance.now();
    for (const p of panes) {
      const img = document.querySelector(`img[data-stream="${p}"]`);
      if (!img || !img.naturalWidth) continue;
      g.drawImage(img, 0, 0, 160, 12, 0, 0, 160, 12);
      const d = g.getImageData(0, 0, 160, 12).data;
      let v = 0;
      for (let i = 0; i < 24; i++) {
        let s = 0, n = 0;
        for (let y = 4; y < 8; y++) for (let x = (i + 1) * 6 + 1; x < (i + 2) * 6 - 1; x++) {
          const k = (y * 160 + x) * 4; s += (d[k] + d[k + 1] + d[k + 2]) / 3; n++;
        }
        if (s / n > 127) v |= (1 << i);
      }
      if (v !== window.__seen[p]) { window.__seen[p] = v; window.__log.push([p, v, now]); }
    }
    requestAnimationFrame(tick);
  }
  requestAnimationFrame(tick);
}
""".replace("__PANES__", json.dumps(list(PANES)))


def _frames(size: tuple[int, int], n: int) -> list[Any]:
    from sonoptic.app.source import FrameSet
    from sonoptic.sim.live import LiveSimulator

    out = []
    with LiveSimulator(camera_size=size, fps=25) as sim:
        for i in range(n):
            lf = sim.next_frame()
            out.append(FrameSet(i, lf.timestamp_ns, 0, lf.images, lf.sonar, lf.sonar_mask,
                                lf.rig))
    return out


def _serve(source: Any, out_dir: Path, fan_height: int,
           settings: dict[str, Any] | None = None) -> tuple[Any, Any, Any, int]:
    import socket

    import uvicorn

    from sonoptic.app.engine import Engine
    from sonoptic.app.server import ServerConfig, create_app

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
    engine = Engine(source, out_dir, fan_height=fan_height, stamp=True, metrics_period_s=2.0)
    if settings:
        reply = engine.command({"cmd": "settings", "values": settings})
        if not reply["ok"]:
            raise SystemExit(f"--settings refused: {reply['error']}")
    app = create_app(engine, ServerConfig(token=TOKEN, port=port))
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port,
                                           log_level="warning"))
    th = threading.Thread(target=server.run, daemon=True)
    th.start()
    while not server.started:
        time.sleep(0.05)
    return engine, server, th, port


def _cpu_seconds() -> tuple[float, float]:
    """CPU seconds used so far by this process (server, engine, simulator) and by its
    child processes that are alive (the browsers), from /proc (Linux)."""
    tick = os.sysconf("SC_CLK_TCK")
    me = os.getpid()
    parent: dict[int, int] = {}
    used: dict[int, float] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        pid = int(d.name)
        parent[pid] = int(fields[1])
        used[pid] = (int(fields[11]) + int(fields[12])) / tick
    own = used.get(me, 0.0)
    children = 0.0
    for pid in used:
        q = parent.get(pid, 0)
        while q > 1 and q != me:
            q = parent.get(q, 0)
        if q == me and pid != me:
            children += used[pid]
    return own, children


def _percentile(values: list[float], q: float) -> float:
    s = sorted(values)
    k = min(len(s) - 1, max(0, round(q / 100 * (len(s) - 1))))
    return s[k]


def run(source_kind: str, *, seconds: float, browsers: int, size: tuple[int, int],
        fps: float, settings: dict[str, Any] | None = None,
        probe: bool = True) -> dict[str, Any]:
    from playwright.sync_api import sync_playwright

    from sonoptic.app.source import RigSource

    if source_kind == "loop":
        source = RigSource(frames=_frames(size, 25), fps=fps)
    else:
        source = RigSource(camera_size=size, fps=fps)
    with tempfile.TemporaryDirectory() as tmp:
        engine, server, th, port = _serve(source, Path(tmp), size[1], settings)
        try:
            deadline = time.monotonic() + 120
            while any(engine.hub.latest(p) is None for p in PANES):
                if time.monotonic() > deadline:
                    raise RuntimeError("no frames from the engine")
                time.sleep(0.1)
            logs: list[list[Any]] = []
            with sync_playwright() as pw:
                bs = [pw.chromium.launch(executable_path="/usr/bin/chromium",
                                         args=CHROMIUM_ARGS) for _ in range(browsers)]
                pages = []
                for b in bs:
                    pg = b.new_page(viewport={"width": 1280, "height": 800})
                    pg.goto(f"http://127.0.0.1:{port}/?token={TOKEN}")
                    pg.wait_for_selector("#link.ok", timeout=30000)
                    pages.append(pg)
                time.sleep(3.0)  # warm up
                for pg in pages:
                    if probe:
                        pg.evaluate(PROBE_JS)
                    else:  # the browsers' own cost, without the pixel probe
                        pg.evaluate("() => { window.__log = []; }")
                t0 = time.time()
                cpu0 = _cpu_seconds()
                time.sleep(seconds)
                cpu1 = _cpu_seconds()
                for pg in pages:
                    logs.append(pg.evaluate("window.__log"))
                    pg.evaluate("window.__log = []")
                status = engine.status()  # while the browsers still watch
                load = os.getloadavg()
                for b in bs:
                    b.close()
            cap = dict(engine.capture_log)
        finally:
            server.should_exit = True
            th.join(timeout=15)
    res: dict[str, Any] = {"source": source_kind, "size": f"{size[0]}x{size[1]}",
                           "browsers": browsers, "seconds": seconds, "panes": {},
                           "stage_ms": status.get("stage_ms", {}),
                           "cpu_cores": {"server": round((cpu1[0] - cpu0[0]) / seconds, 2),
                                         "browsers": round((cpu1[1] - cpu0[1]) / seconds, 2)},
                           "load_average": [round(v, 2) for v in load]}
    for p in PANES:
        fps_b, lat = [], []
        for log in logs:
            entries = [(v, t) for (pane, v, t) in log if pane == p and v in cap and t / 1e3 >= t0]
            fps_b.append(len(entries) / seconds)
            lat += [t - cap[v] / 1e6 for v, t in entries]
        res["panes"][p] = {
            "fps_per_browser": [round(f, 1) for f in fps_b],
            "latency_median_ms": round(statistics.median(lat), 1) if lat else None,
            "latency_p95_ms": round(_percentile(lat, 95), 1) if lat else None,
            "server_fps": status["panes"][p]["fps"],
            "frame_px": f"{status['panes'][p]['width']}x{status['panes'][p]['height']}"}
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--source", choices=("loop", "sim", "both"), default="both")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--browsers", type=int, default=2)
    ap.add_argument("--size", default="1280x720")
    ap.add_argument("--fps", type=float, default=25.0)
    ap.add_argument("--no-probe", action="store_true",
                    help="do not read the frame numbers back in the browsers (no fps or "
                         "latency then; shows the browsers' CPU without the probe's)")
    ap.add_argument("--settings", type=json.loads, default=None,
                    help='GUI settings as JSON, e.g. \'{"camera_max_width": 0}\'')
    args = ap.parse_args(sys.argv[1:] if __name__ == "__main__" else [])
    size = tuple(int(v) for v in args.size.split("x"))
    kinds = ("loop", "sim") if args.source == "both" else (args.source,)
    print("\n## gui (frames/s displayed per browser; capture -> display latency)")
    print(f"{'source':<6} {'pane':<8} {'px':>10} {'server fps':>10} {'fps/browser':>16} "
          f"{'median ms':>10} {'p95 ms':>8}")
    for kind in kinds:
        r = run(kind, seconds=args.seconds, browsers=args.browsers,
                size=(size[0], size[1]), fps=args.fps, settings=args.settings,
                probe=not args.no_probe)
        for p, v in r["panes"].items():
            fb = "/".join(f"{f:.1f}" for f in v["fps_per_browser"])
            print(f"{kind:<6} {p:<8} {v['frame_px']:>10} {v['server_fps']:>10} {fb:>16} "
                  f"{v['latency_median_ms']!s:>10} {v['latency_p95_ms']!s:>8}")
        print(f"{kind}: server stages, median ms per frame set: "
              + ", ".join(f"{k} {v}" for k, v in r["stage_ms"].items()))
        print(f"{kind}: load average at the end (1/5/15 min): {r['load_average']}; CPU cores "
              f"used during the run: server {r['cpu_cores']['server']}, browsers "
              f"{r['cpu_cores']['browsers']}")


if __name__ == "__main__":
    main()
