"""Sonar file replay as a live source (real ARIS and Oculus recordings, and a bag)."""

import time

import numpy as np
import pytest

from sonoptic.acquisition import FileSonarSource
from sonoptic.io import open_sonar
from sonoptic.io.rosbag import write_sonar_bag


@pytest.mark.parametrize("rel", ["sonar/aris/sample.aris", "sonar/oculus/three_pings_8bit.raw"])
def test_file_replay_as_a_live_sonar(shared_data, rel):
    path = shared_data / rel
    with open_sonar(path) as f:
        n = len(f)
        first = f[0]
    src = FileSonarSource("sonar", path, speed=float("inf"), loop=False)
    q = src.subscribe(maxsize=1000)
    t0 = time.time_ns()
    src.start()
    src.join(30)
    assert src.state == "finished"
    got = []
    while (s := q.get_nowait()) is not None:
        got.append(s)
    assert len(got) == n
    s0 = got[0]
    assert s0.kind == "sonar" and s0.frame.timestamp_ns == s0.timestamp_ns >= t0  # re-stamped
    assert s0.meta["original_timestamp_ns"] == first.timestamp_ns
    assert np.array_equal(s0.frame.bearings_rad, first.bearings_rad)  # true bearing table
    assert np.array_equal(s0.frame.intensity, first.intensity)


def test_bag_replay_paced_and_looping(tmp_path, shared_data):
    with open_sonar(shared_data / "sonar/aris/sample.aris") as f:
        frames = [f[i].replace(timestamp_ns=1_700_000_000_000_000_000 + i * 100_000_000)
                  for i in range(min(len(f), 5))]
    bag = write_sonar_bag(tmp_path / "s", frames)
    src = FileSonarSource("sonar", bag, speed=2.0, loop=True)
    src.start()
    try:
        t0 = time.monotonic()
        deadline = t0 + 10
        while src.health().frames < 2 * len(frames) and time.monotonic() < deadline:
            time.sleep(0.02)
        took = time.monotonic() - t0
    finally:
        src.stop()
    assert src.health().frames >= 2 * len(frames)  # looped
    # 100 ms between pings at 2x: ~50 ms each (the loop restart is immediate)
    assert took > 0.25
    with pytest.raises(FileNotFoundError):
        FileSonarSource("x", tmp_path / "missing.aris")
