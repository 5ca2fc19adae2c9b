"""Benchmark of the live simulator (``sonoptic serve`` with no rig): ms per frame set
(two cameras + one sonar ping) at 1280x720 and 640x360, and per stage.

``python benchmarks/bench_sim_live.py [--repeat N] [--workers W]``; prints the load
average with the table (the machine is shared: note it with every number).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from _util import median_ms, print_table  # noqa: E402
from sonoptic.sim.geometry import place_phantom  # noqa: E402
from sonoptic.sim.live import LiveSimulator  # noqa: E402
from sonoptic.sim.optical import render_camera  # noqa: E402
from sonoptic.sim.sonar import render_sonar  # noqa: E402


def _case(size: tuple[int, int], repeat: int, workers: int) -> list[tuple[str, float, str]]:
    rows: list[tuple[str, float, str]] = []
    name = f"{size[0]}x{size[1]}"
    with LiveSimulator(camera_size=size, workers=workers) as sim:
        ms = median_ms(sim.next_frame, repeat=repeat, warmup=3)
        rows.append((f"frame set {name}", ms,
                     f"{1e3 / ms:.1f} sets/s; target <= 40 ms (>= 20 fps at 1280x720)"))
        sc = sim.scene
        pl = place_phantom(sc.phantom, sim.motion(1.0), sc.rig)
        cam = sc.rig.cameras[0].scaled(*size)
        rows.append((f"  camera {name}", median_ms(
            lambda: render_camera(cam, sc.rig, sc.tank, sc.water, pl, rng=1, fast=True),
            repeat=repeat), "one camera, live mode"))
        rows.append(("  sonar ping 1500x768", median_ms(
            lambda: render_sonar(sc.rig.sonar, sc.rig, sc.tank, sc.water, pl, rng=1,
                                 fast=True, n_elevation_samples=sim.n_elevation_samples),
            repeat=repeat), "live mode, 8 elevation rays per beam"))
        tilts = iter(range(1, 1000))

        def moved() -> None:
            sim.set_tilt("all", 0.01 * next(tilts))  # a new servo angle: cache miss
            sim.next_frame()

        rows.append((f"  after a tilt change {name}", median_ms(moved, repeat=5, warmup=1),
                     "caches rebuilt (servo moved): the first frame after a move"))
    return rows


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=30, help="frame sets timed per case")
    ap.add_argument("--workers", type=int, default=1, help="LiveSimulator render threads")
    args = ap.parse_args(argv)
    load0 = os.getloadavg()[0]
    rows = _case((1280, 720), args.repeat, args.workers) + _case((640, 360), args.repeat,
                                                                   args.workers)
    load1 = os.getloadavg()[0]
    print_table(f"sim live (workers={args.workers}, load average {load0:.1f} -> {load1:.1f})",
                rows)


if __name__ == "__main__":
    main()
