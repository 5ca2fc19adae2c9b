"""Native NPZ and ROS 2 bag writing/reading of sonar frames, and image decoding."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import median_ms, print_table  # noqa: E402
from sonoptic import SonarFrame  # noqa: E402
from sonoptic.io.native import open_npz, write_npz  # noqa: E402
from sonoptic.io.rosbag import open_rosbag, write_sonar_bag  # noqa: E402


def main() -> None:
    rng = np.random.default_rng(0)
    bearings = np.arcsin(np.linspace(-0.9, 0.9, 768))
    ranges = np.linspace(0.5, 50, 1000).astype(np.float32).astype(np.float64)
    frames = [SonarFrame(rng.integers(0, 256, (1000, 768), dtype=np.uint8), bearings, ranges,
                         timestamp_ns=1_700_000_000_000_000_000 + i * 40_000_000,
                         sound_speed_mps=1500.0, frequency_hz=2.25e6) for i in range(20)]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmpd = Path(tmp)
        npz = tmpd / "f.npz"
        rows.append(("NPZ write, 20 frames 1000x768 uint8", median_ms(
            lambda: write_npz(npz, frames), repeat=5, warmup=1), ""))

        def read_npz() -> None:
            with open_npz(npz) as s:
                list(s)

        rows.append(("NPZ open + read all, 20 frames", median_ms(read_npz, repeat=5, warmup=1), ""))
        for storage in ("mcap", "sqlite3"):
            k = [0]

            def write_bag(storage: str = storage, k: list[int] = k) -> None:
                k[0] += 1
                write_sonar_bag(tmpd / f"bag_{storage}_{k[0]}", frames, storage=storage)

            rows.append((f"bag write ({storage}), 20 frames", median_ms(write_bag, repeat=3,
                                                                        warmup=1), ""))
            bag = tmpd / f"bag_{storage}_1"

            def read_bag(bag: Path = bag) -> None:
                with open_rosbag(bag) as s:
                    list(s)

            rows.append((f"bag open + read all ({storage}), 20 frames",
                         median_ms(read_bag, repeat=3, warmup=1), ""))
    print_table("sonar frame I/O", rows)


if __name__ == "__main__":
    main()
