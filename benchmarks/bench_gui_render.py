"""GUI server cost of one frame set: render of the four panes and their JPEG (issue 13).

One frame set of the simulated rig (``--size``, default 1280x720) rendered by
``sonoptic.app.views.render_panes`` under several settings: everything raw, the
defaults (both enhancements on with the ``default`` presets, the stereo fusion method)
at three ``camera_max_width`` values, each enhancement alone, and the defaults with
every pane shown in a 480x352 box (the 2x2 grid of a 1280x800 page: what the engine
renders when browsers name their pane sizes), also with ``enhance_at_display`` off,
with only the sonar watched, and with the cameras and the sonar on two threads (as the
engine runs it). Reports the median render time, the JPEG time of each pane (quality
80) and the median stage times of the last case.

``python benchmarks/bench_gui_render.py [--size 1280x720] [--repeat 15]``
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import median_ms, print_table  # noqa: E402
from sonoptic.app.fusion_view import StereoPlaneFitter  # noqa: E402
from sonoptic.app.source import RigSource  # noqa: E402
from sonoptic.app.views import ViewSettings, render_panes  # noqa: E402

GRID_BOX = (480, 352)
ALL = ("camera1", "camera2", "sonar", "fused")

CASES: list[tuple[str, dict[str, object]]] = [
    ("all raw, centre plane", {"enhance_camera": False, "enhance_sonar": False,
                               "fusion_method": "plane"}),
    ("defaults, camera_max_width 0 (full)", {"camera_max_width": 0}),
    ("defaults (camera_max_width 960)", {}),
    ("defaults, camera_max_width 640", {"camera_max_width": 640}),
    ("camera enhancement only, full size", {"enhance_sonar": False, "fusion_method": "plane",
                                            "camera_max_width": 0}),
    ("sonar enhancement only", {"enhance_camera": False, "fusion_method": "plane"}),
    ("defaults, panes shown at 480x352", {"_display": ALL}),
    ("  same, enhance_at_display off", {"_display": ALL, "enhance_at_display": False}),
    ("  same, only the sonar watched", {"_display": ("sonar",)}),
    ("defaults, 480x352, cameras and sonar on 2 threads", {"_display": ALL, "_pool": True}),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--size", default="1280x720")
    ap.add_argument("--repeat", type=int, default=15)
    args = ap.parse_args(sys.argv[1:] if __name__ == "__main__" else [])
    w, h = (int(v) for v in args.size.lower().split("x"))
    src = RigSource(camera_size=(w, h), fps=5)
    src.start()
    try:
        fs = None
        deadline = time.monotonic() + 60
        while fs is None or fs.sonar is None or len(fs.images) < 2:
            if time.monotonic() > deadline:
                raise SystemExit("no complete frame set from the simulated rig in 60 s")
            fs = src.wait_next(0 if fs is None else fs.seq, timeout=1.0)
    finally:
        src.close()
    fitter = StereoPlaneFitter()
    pool = ThreadPoolExecutor(max_workers=2)
    rows: list[tuple[str, float, str]] = []
    try:
        stages: dict[str, list[float]] = {}
        for label, values in CASES:
            values = dict(values)
            shown: Any = values.pop("_display", None)
            kw: dict[str, object] = {} if shown is None else {
                "panes": shown, "display": dict.fromkeys(shown, GRID_BOX)}
            if values.pop("_pool", False):
                kw["executor"] = pool
            s = ViewSettings().updated(values)
            render_panes(fs, s, fan_height=h, stereo=fitter, **kw)  # type: ignore[arg-type]
            if s.fusion_method == "stereo":  # wait for the first plane (worker thread)
                t_end = time.monotonic() + 30
                while fitter.current is None and time.monotonic() < t_end:
                    time.sleep(0.1)
            panes = render_panes(fs, s, fan_height=h, stereo=fitter, **kw)  # type: ignore[arg-type]
            stages.clear()

            def once(s: ViewSettings = s, kw: dict[str, object] = kw,
                     stages: dict[str, list[float]] = stages) -> None:
                out = render_panes(fs, s, fan_height=h, stereo=fitter, **kw)  # type: ignore[arg-type]
                for k, v in out.timings.items():
                    stages.setdefault(k, []).append(v)

            ms = median_ms(once, repeat=args.repeat, warmup=1)
            jpeg = []
            for name, rgb in panes.images.items():
                bgr: Any = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)

                def encode(bgr: Any = bgr) -> None:
                    cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 80])

                t = median_ms(encode, repeat=10, warmup=1)
                jpeg.append(f"{name} {rgb.shape[1]}x{rgb.shape[0]} {t:.1f}")
            note = "JPEG ms: " + ", ".join(jpeg)
            if panes.notes:
                note += f"; {panes.notes}"
            rows.append((label, ms, note))
    finally:
        fitter.close()
        pool.shutdown()
    print_table(f"GUI render of one {w}x{h} frame set (4 panes)", rows)
    print("stages of the last case, median ms: " + ", ".join(
        f"{k} {float(np.median(v)):.2f}" for k, v in stages.items()))
    print(f"(numpy {np.__version__}, OpenCV {cv2.__version__})")


if __name__ == "__main__":
    main()
