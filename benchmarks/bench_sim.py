"""Benchmarks of the tank simulator: the 28-pose dataset and the live generator."""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from _util import median_ms, print_table  # noqa: E402
from sonoptic.sim.dataset import simulate_dataset, simulate_pose  # noqa: E402
from sonoptic.sim.geometry import place_phantom  # noqa: E402
from sonoptic.sim.live import LiveSimulator  # noqa: E402
from sonoptic.sim.optical import render_camera  # noqa: E402
from sonoptic.sim.scene import ARTICLE_POSES, Scene  # noqa: E402
from sonoptic.sim.sonar import render_sonar  # noqa: E402


def main() -> None:
    scene = Scene()
    pose = ARTICLE_POSES[7]
    pl = place_phantom(scene.phantom, pose, scene.rig)
    cam = scene.rig.cameras[0]
    rows: list[tuple[str, float, str]] = []
    rows.append(("camera 1920x1080", median_ms(
        lambda: render_camera(cam, scene.rig, scene.tank, scene.water, pl, rng=0), repeat=10),
        "one camera frame, cached rays/background"))
    rows.append(("sonar 768x1500", median_ms(
        lambda: render_sonar(scene.rig.sonar, scene.rig, scene.tank, scene.water, pl, rng=0),
        repeat=10), "24 elevation rays per beam, speckle + noise"))
    rows.append(("pose (2 cams 1080p + sonar)", median_ms(
        lambda: simulate_pose(scene, pose), repeat=5), "with ground truth"))

    def dataset() -> None:
        for _ in simulate_dataset(scene, ARTICLE_POSES, seed=0):
            pass

    t0 = time.perf_counter()
    dataset()
    first = (time.perf_counter() - t0) * 1e3
    rows.append(("28-pose dataset, cold", first, "includes ray/background caches; target <= 60 s"))
    rows.append(("28-pose dataset", median_ms(dataset, repeat=3, warmup=0),
                 "render only (no file writing); target <= 60 s"))
    with LiveSimulator(camera_size=(1280, 720)) as sim:
        for _ in range(3):
            sim.next_frame()
        ms = median_ms(sim.next_frame, repeat=30, warmup=2)
    rows.append(("live frame 2x1280x720 + sonar", ms, f"{1e3 / ms:.1f} frames/s; target >= 10"))
    print_table("sim", rows)


if __name__ == "__main__":
    main()
