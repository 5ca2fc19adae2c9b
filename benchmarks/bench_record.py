"""Recording load test: two 1080p cameras at 30 frames/s (JPEG) + sonar at 25 Hz.

Runs the real :class:`~sonoptic.acquisition.recorder.Recorder` (its encoder threads, the
MCAP writer, the 0.5 s flush + fsync) for ``--duration`` seconds (default 60) on
test-pattern sources that deliver decoded RGB frames as ``VideoCapture`` does: the
cameras cycle through real underwater photos of ``data/optical/images`` scaled to
1920 x 1080 (so JPEG sizes are realistic), the sonar sends 768 beams x 1000 range bins
(BlueView M900-2250 class) uint8 pings. It reports frames expected / captured /
recorded / dropped per stream, process CPU use, the write rate and the bag size.

Usage::

    .venv/bin/python benchmarks/bench_record.py [--duration 60] [--keep DIR]
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from sonoptic.acquisition import Recorder
from sonoptic.acquisition.synthetic import PatternCameraSource, PatternSonarSource

HERE = Path(__file__).resolve().parent
IMAGES = HERE.parent / "data" / "optical" / "images"


def _frames(offset: int, n: int = 4) -> list[np.ndarray]:
    files = sorted(IMAGES.glob("*.jpg"))[offset: offset + n]
    out = []
    for f in files:
        bgr = cv2.imread(str(f))
        out.append(np.ascontiguousarray(cv2.cvtColor(cv2.resize(bgr, (1920, 1080)),
                                                     cv2.COLOR_BGR2RGB)))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--keep", metavar="DIR", help="write the bag here and keep it")
    args = ap.parse_args(argv)

    cams = [PatternCameraSource(f"camera{i + 1}", fps=30.0, images=_frames(4 * i),
                                queue_size=8) for i in range(2)]
    sonar = PatternSonarSource("sonar", n_beams=768, n_ranges=1000, rate_hz=25.0,
                               fov_deg=130.0, range_max_m=30.0)
    tmp = None
    if args.keep:
        bag = Path(args.keep)
    else:
        tmp = tempfile.mkdtemp(prefix="bench_record_")
        bag = Path(tmp) / "bench_bag"
    rec = Recorder(bag, queue_size=128, encode_threads=2)
    load0 = os.getloadavg()
    ru0 = resource.getrusage(resource.RUSAGE_SELF)
    t0 = time.monotonic()
    rec.start()
    rec.attach([*cams, sonar])
    for s in (*cams, sonar):
        s.start()
    max_queue = 0
    while time.monotonic() - t0 < args.duration:
        time.sleep(0.5)
        max_queue = max(max_queue, rec.status().queued)
    for s in (*cams, sonar):
        s.stop()
    t_capture = time.monotonic() - t0
    st = rec.stop()
    wall = time.monotonic() - t0
    ru1 = resource.getrusage(resource.RUSAGE_SELF)
    load1 = os.getloadavg()
    cpu_s = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    size = sum(f.stat().st_size for f in bag.glob("*.mcap"))

    print(f"\n## bench_record: 2 x 1920x1080 @ 30 fps (JPEG q90) + sonar 768x1000 @ 25 Hz, "
          f"{args.duration:g} s")
    print(f"{'stream':<10} {'expected':>9} {'captured':>9} {'recorded':>9} {'dropped':>8}")
    total_drop = 0
    for s, topic, rate in [(cams[0], "/camera1/image_raw/compressed", 30.0),
                           (cams[1], "/camera2/image_raw/compressed", 30.0),
                           (sonar, "/sonar/image", 25.0)]:
        expected = int(round(t_capture * rate))
        captured = s.health().frames
        recorded = st.messages.get(topic, 0)
        dropped = captured - recorded
        total_drop += dropped
        print(f"{s.name:<10} {expected:>9d} {captured:>9d} {recorded:>9d} {dropped:>8d}")
    print(f"recorder queue drops: {st.dropped}; deepest queue seen: {max_queue} of 128")
    print(f"frames dropped (captured but not recorded): {total_drop}")
    print(f"CPU: {cpu_s:.1f} s in {wall:.1f} s = {100 * cpu_s / wall:.0f} % of one core "
          f"({100 * cpu_s / wall / (os.cpu_count() or 1):.0f} % of {os.cpu_count()} cores)")
    print(f"write rate: {size / 1e6 / wall:.1f} MB/s ({size / 1e6:.0f} MB in "
          f"{len(st.files)} file(s)); stop took {wall - t_capture:.2f} s")
    print(f"machine load average before/after: {load0[0]:.1f} / {load1[0]:.1f} "
          "(shared machine)")
    if st.error:
        print(f"recorder error: {st.error}")
    if tmp is not None:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0 if st.error is None else 1


if __name__ == "__main__":
    sys.exit(main())
