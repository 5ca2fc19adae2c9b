"""Fan rendering: cached maps vs rebuilding them every frame (issue: foundation).

Case of the issue: 768 beams x 1500 bins over 130 deg into a fan 1000 px tall
(about 1000 x 1800 px), bilinear. Public Python viewers rebuild the polar->Cartesian
maps for every frame; sonoptic builds them once per geometry.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import median_ms, print_table  # noqa: E402
from sonoptic import SonarFrame  # noqa: E402
from sonoptic.sonar.fan import clear_cache, fan_geometry, render  # noqa: E402


def main() -> None:
    rng = np.random.default_rng(0)
    s = np.linspace(-np.sin(np.radians(65)), np.sin(np.radians(65)), 768)
    bearings = np.arcsin(s)  # uneven, like a real array
    ranges = np.linspace(0.5, 50.0, 1500)
    data = rng.integers(0, 256, (1500, 768), dtype=np.uint8)
    frame = SonarFrame(data, bearings, ranges)
    geom = fan_geometry(bearings, ranges, height=1000)
    geom.warp(data)  # build maps

    def rebuild() -> None:
        clear_cache()
        fan_geometry(bearings, ranges, height=1000).warp(data)

    cached = median_ms(lambda: fan_geometry(bearings, ranges, height=1000).warp(data), repeat=50)
    nearest = median_ms(lambda: geom.warp(data, interpolation="nearest"), repeat=50)
    rebuilt = median_ms(rebuild, repeat=10, warmup=1)
    fan_geometry(bearings, ranges, height=1000).warp(data)
    inferno = median_ms(lambda: render(frame, height=1000, colormap="inferno"), repeat=30)
    rings = median_ms(lambda: render(frame, height=1000, colormap="inferno", rings=True,
                                     bearing_lines=True), repeat=20)
    h, w = geom.shape
    print_table(
        f"fan rendering, 768 beams x 1500 bins -> {w}x{h} px",
        [
            ("warp bilinear, cached maps", cached, "target <= 4 ms"),
            ("warp nearest, cached maps", nearest, ""),
            ("warp bilinear, maps rebuilt each frame", rebuilt,
             f"ratio {rebuilt / cached:.0f}x slower than cached"),
            ("render RGB inferno (to_uint8+warp+LUT+mask)", inferno, ""),
            ("render RGB inferno + rings + bearing lines", rings, ""),
        ],
    )


if __name__ == "__main__":
    main()
