"""Benchmark: open a sonar file and decode one frame (ARIS and Oculus readers).

Run ``python benchmarks/bench_readers.py`` (needs ``../shared/data`` or
``SONOPTIC_SHARED_DATA``). Prints median wall times; no assertions.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from _util import median_ms, print_table  # noqa: E402
from sonoptic.io.aris import open_aris  # noqa: E402
from sonoptic.io.oculus import open_oculus  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def _data_dir() -> Path:
    env = os.environ.get("SONOPTIC_SHARED_DATA")
    return Path(env) if env else REPO.parent / "shared" / "data"


def main() -> None:
    data = _data_dir()
    aris_path = data / "sonar" / "aris" / "sample.aris"
    oculus_path = data / "sonar" / "oculus" / "three_pings_8bit.raw"
    if not aris_path.exists() or not oculus_path.exists():
        print(f"bench_readers: real data not found under {data}; skipped")
        return

    def aris_open_decode() -> None:
        with open_aris(aris_path) as a:
            a[0]

    def oculus_open_decode() -> None:
        with open_oculus(oculus_path) as o:
            o[0]

    aris = open_aris(aris_path)
    oculus = open_oculus(oculus_path)
    rows = [
        ("aris open + frame 0", median_ms(aris_open_decode, repeat=50),
         "sample.aris, 2000x48 uint8"),
        ("aris frame 3 (already open)", median_ms(lambda: aris[3], repeat=100), ""),
        ("aris all 6 frames (already open)", median_ms(lambda: list(aris), repeat=30), ""),
        ("oculus open + ping 0", median_ms(oculus_open_decode, repeat=50),
         "three_pings_8bit.raw, 703x256 uint8"),
        ("oculus ping 1 (already open)", median_ms(lambda: oculus[1], repeat=100), ""),
        ("oculus all 3 pings (already open)", median_ms(lambda: list(oculus), repeat=30), ""),
    ]
    aris.close()
    oculus.close()
    print_table("sonar file readers", rows)


if __name__ == "__main__":
    main()
