"""kill -9 in the middle of a recording: the bag is recovered and readable, little is lost."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader
from rosbags.highlevel import AnyReader

from sonoptic.acquisition import RecorderError, needs_recovery, recover_bag
from sonoptic.acquisition.replay import BagReplay
from sonoptic.io.rosbag import sonar_typestore

_CHILD = textwrap.dedent("""
    import sys, time
    from sonoptic.acquisition import Recorder
    from sonoptic.acquisition.synthetic import PatternCameraSource, PatternSonarSource
    bag, log = sys.argv[1], open(sys.argv[2], "w", buffering=1)
    split = float(sys.argv[3]) if len(sys.argv) > 3 else None
    cams = [PatternCameraSource(f"camera{i}", width=640, height=480, fps=30) for i in (1, 2)]
    son = PatternSonarSource("sonar", n_beams=256, n_ranges=512, rate_hz=25)
    rec = Recorder(bag, split_size_mb=split).start()
    rec.attach(cams + [son])
    topic = {"camera1": "/camera1/image_raw/compressed",
             "camera2": "/camera2/image_raw/compressed", "sonar": "/sonar/image"}
    for s in cams + [son]:   # after the recorder's: logs what was handed to it
        s.add_listener(lambda x: log.write(f"{topic[x.source]} {x.timestamp_ns}\\n"))
        s.start()
    time.sleep(60)
""")


def _logged(path):
    out = set()
    for line in path.read_text().splitlines():
        parts = line.split()
        if len(parts) == 2 and parts[1].isdigit():
            out.add((parts[0], int(parts[1])))
    return out


@pytest.mark.parametrize("split_mb", [None, 4.0])
def test_sigkill_mid_recording_keeps_all_but_the_last_moments(tmp_path, split_mb):
    bag, log = tmp_path / "crash", tmp_path / "handed.log"
    extra = [] if split_mb is None else [str(split_mb)]
    proc = subprocess.Popen([sys.executable, "-c", _CHILD, str(bag), str(log), *extra])
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            time.sleep(0.2)
            if log.exists() and len(_logged(log)) > 3.5 * 85:  # ~3.5 s of 30+30+25 msgs/s
                break
        with pytest.raises(RecorderError, match=f"being recorded by process {proc.pid}"):
            recover_bag(bag)  # never touch a bag that is still being written
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    handed = _logged(log)
    assert needs_recovery(bag)
    damaged = next(bag.glob("_part_*/*.mcap"))
    # the cut file, as it is, is readable by the mcap library's stream reader up to the cut
    n_raw = 0
    with damaged.open("rb") as fh:
        try:
            for rec in StreamReader(fh).records:
                n_raw += isinstance(rec, Message)
        except Exception:  # noqa: BLE001 - the truncated tail
            pass

    report = recover_bag(bag)
    assert not needs_recovery(bag) and report.recovered_files == [str(damaged)]
    with AnyReader([bag], default_typestore=sonar_typestore()) as reader:
        kept = {(c.topic, ts) for c, ts, _ in reader.messages()
                if not c.topic.startswith("/rig/")}
    files = sorted(bag.glob("*.mcap"))
    assert (len(files) > 2) == (split_mb is not None)
    n_mcap = 0
    for f in files:
        with f.open("rb") as fh:
            r = make_reader(fh)
            n = sum(1 for _ in r.iter_messages())
            assert r.get_summary().statistics.message_count == n
            n_mcap += n if f == files[-1] else 0
    assert n_mcap == report.total_messages == n_raw  # the rebuilt last file
    assert kept <= handed
    last_handed = max(t for _, t in handed)
    last_kept = max(t for _, t in kept)
    lost_s = (last_handed - last_kept) / 1e9
    print(f"\nSIGKILL crash test (split {split_mb} MB, {len(files)} files): kept {len(kept)} "
          f"of {len(handed)} camera/sonar messages handed to the recorder; lost the last "
          f"{lost_s:.2f} s "
          f"({len(handed) - len(kept)} messages)")
    assert lost_s <= 2.0
    assert len(kept) >= 0.5 * len(handed)
    # sonoptic reads it too, through the replay (same streams as live)
    with BagReplay(bag, speed=float("inf")) as replay:
        assert replay.wait(30)
        frames = {n: s.health().frames for n, s in replay.sources.items()}
    assert sum(frames.values()) == len(kept)
