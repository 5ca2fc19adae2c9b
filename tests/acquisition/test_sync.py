"""Timestamp pairing: nearest, drop and hold policies and their counters."""

import numpy as np
import pytest

from sonoptic.acquisition import Sample, Synchronizer

MS = 1_000_000


def _s(name, t_ms, seq=0):
    return Sample(name, "sonar" if name == "sonar" else "camera", seq, int(t_ms * MS),
                  np.zeros((2, 2, 3), np.uint8))


def _feed(sync, events):
    out = []
    for name, t in events:
        out += sync.push(_s(name, t), now_ns=int(t * MS))
    return out + sync.flush()


def test_nearest_pairs_within_tolerance_and_counts_drops():
    sync = Synchronizer(["cam", "sonar"], reference="sonar", tolerance_s=0.010)
    # camera at 30 fps-ish, sonar pings; the ping at 200 has no camera within 10 ms
    events = [("cam", 0), ("sonar", 4), ("cam", 33), ("cam", 66), ("sonar", 60), ("cam", 100),
              ("sonar", 200), ("cam", 133), ("cam", 250), ("sonar", 245), ("cam", 280)]
    events.sort(key=lambda e: e[1])
    sets = _feed(sync, events)
    pairs = [(s.timestamp_ns // MS, s.samples["cam"].timestamp_ns // MS) for s in sets]
    assert pairs == [(4, 0), (60, 66), (245, 250)]
    assert sets[1].offsets_s["cam"] == pytest.approx(0.006)
    assert sync.stats.emitted == 3 and sync.stats.dropped_reference == {"cam": 1}


def test_nearest_waits_for_a_later_closer_frame():
    sync = Synchronizer(["cam", "sonar"], reference="sonar", tolerance_s=0.020,
                        max_wait_s=10.0)
    assert sync.push(_s("cam", 90), now_ns=90 * MS) == []
    assert sync.push(_s("sonar", 100), now_ns=100 * MS) == []  # 105 may still come
    assert sync.push(_s("cam", 105), now_ns=105 * MS) == []    # 125 not yet reached
    out = sync.push(_s("cam", 130), now_ns=130 * MS)
    assert [s.samples["cam"].timestamp_ns // MS for s in out] == [105]


def test_max_wait_decides_without_a_dead_stream():
    sync = Synchronizer(["cam", "sonar"], reference="sonar", tolerance_s=0.020,
                        max_wait_s=0.5)
    sync.push(_s("cam", 95), now_ns=95 * MS)
    assert sync.push(_s("sonar", 100), now_ns=100 * MS) == []
    assert sync.tick(now_ns=400 * MS) == []
    out = sync.tick(now_ns=700 * MS)  # the camera died; decide with what arrived
    assert len(out) == 1 and out[0].samples["cam"].timestamp_ns == 95 * MS


def test_drop_is_one_to_one_and_counts_unused():
    events = sorted([("cam", 0), ("cam", 10), ("cam", 20), ("cam", 30), ("cam", 40),
                     ("sonar", 12), ("sonar", 14), ("sonar", 38)], key=lambda e: e[1])
    near = _feed(Synchronizer(["cam", "sonar"], reference="sonar", tolerance_s=0.005), events)
    assert [s.samples["cam"].timestamp_ns // MS for s in near] == [10, 10, 40]
    sync = Synchronizer(["cam", "sonar"], reference="sonar", tolerance_s=0.005, policy="drop")
    sets = _feed(sync, events)
    assert [s.samples["cam"].timestamp_ns // MS for s in sets] == [10, 40]
    assert sync.stats.dropped_reference == {"cam": 1}   # ping 14: its frame 10 was taken
    assert sync.stats.unused["cam"] >= 2                # frames 0, 20, 30 never used


def test_hold_never_waits_and_flags_stale():
    sync = Synchronizer(["cam", "sonar"], reference="sonar", tolerance_s=0.050, policy="hold")
    assert sync.push(_s("sonar", 5), now_ns=5 * MS) == []     # no camera yet: dropped
    assert sync.stats.dropped_reference == {"cam": 1}
    sync.push(_s("cam", 10), now_ns=10 * MS)
    out = sync.push(_s("sonar", 40), now_ns=40 * MS)
    assert len(out) == 1 and out[0].stale == () and out[0].offsets_s["cam"] == pytest.approx(-0.03)
    out = sync.push(_s("sonar", 200), now_ns=200 * MS)        # camera froze at 10
    assert out[0].stale == ("cam",) and sync.stats.stale == {"cam": 1}
    assert sync.latest() is out[0]


def test_three_streams_and_bad_arguments():
    sync = Synchronizer(["c1", "c2", "sonar"], reference="sonar", tolerance_s=0.01)
    sets = _feed(sync, [("c1", 0), ("c2", 3), ("sonar", 5), ("c1", 30), ("c2", 40)])
    assert len(sets) == 1 and set(sets[0].samples) == {"c1", "c2", "sonar"}
    with pytest.raises(ValueError, match="reference 'x'"):
        Synchronizer(["a"], reference="x")
    with pytest.raises(ValueError, match="policy"):
        Synchronizer(["a", "b"], reference="a", policy="latest")  # type: ignore[arg-type]


def test_time_jumping_back_resets_the_history():
    sync = Synchronizer(["cam", "sonar"], reference="sonar", tolerance_s=0.01, buffer_s=1.0)
    _feed(sync, [("cam", 5000), ("sonar", 5002), ("cam", 5030)])
    assert sync.stats.emitted == 1
    # a replay seeked back to t = 0: the old (later) frames must not linger or match
    sets = _feed(sync, [("cam", 0), ("sonar", 3), ("cam", 30)])
    assert [s.samples["cam"].timestamp_ns // MS for s in sets] == [0]
    assert all(len(b) <= 2 for b in sync._buf.values())
    sync.reset()
    assert not any(sync._buf.values())
