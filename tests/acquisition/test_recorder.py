"""Recording to a ROS 2 bag (MCAP) and reading it back with rosbags, mcap and sonoptic."""

import json
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from sonoptic.acquisition import (
    DeviceState,
    Recorder,
    RecorderError,
    needs_recovery,
    recover_bag,
)
from sonoptic.acquisition.synthetic import PatternCameraSource, PatternSonarSource
from sonoptic.io.rosbag import RosbagSonarFile, read_images, sonar_typestore


def _record(path, seconds=1.2, **opts):
    cam = PatternCameraSource("camera1", width=320, height=240, fps=20)
    son = PatternSonarSource("sonar", n_beams=64, n_ranges=128, rate_hz=10)
    rec = Recorder(path, calibration="camera1: {fx: 800}\n",
                   description={"name": "test"}, **opts).start()
    rec.attach([cam, son])
    cam.start()
    son.start()
    states = [DeviceState("light1", "light", 0.5, 0.5, True, 1500.0),
              DeviceState("tilt1", "tilt", 10.0, 12.0, True, 1574.0)]
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        rec.write_devices(states)
        time.sleep(0.2)
    cam.stop()
    son.stop()
    return rec.stop(), cam, son


def _mcap_counts(bag):
    counts = {}
    for f in sorted(bag.glob("*.mcap")):
        with f.open("rb") as fh:
            reader = make_reader(fh)
            for _schema, channel, _msg in reader.iter_messages():
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


def test_bag_reads_back_with_rosbags_mcap_and_sonoptic(tmp_path):
    bag = tmp_path / "dive"
    status, cam, son = _record(bag)
    assert status.state == "stopped" and status.error is None and status.dropped == 0
    n_cam, n_son = cam.health().frames, son.health().frames
    assert status.messages["/camera1/image_raw/compressed"] == n_cam > 8
    assert status.messages["/sonar/image"] == n_son > 5
    assert not needs_recovery(bag)

    with AnyReader([bag], default_typestore=sonar_typestore()) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types["/camera1/image_raw/compressed"] == "sensor_msgs/msg/CompressedImage"
        assert types["/sonar/image"] == "marine_acoustic_msgs/msg/ProjectedSonarImage"
        assert types["/rig/tilt"] == "sensor_msgs/msg/JointState"
        assert types["/rig/calibration"] == "std_msgs/msg/String"
        got = {}
        for conn, _, raw in reader.messages():
            got[conn.topic] = got.get(conn.topic, 0) + 1
            if conn.topic == "/rig/tilt":
                js = reader.deserialize(raw, conn.msgtype)
                assert list(js.name) == ["tilt1"]
                assert js.position[0] == pytest.approx(np.radians(10.0))
            if conn.topic == "/rig/calibration":
                assert reader.deserialize(raw, conn.msgtype).data == "camera1: {fx: 800}\n"
            if conn.topic == "/rig/description":
                assert json.loads(reader.deserialize(raw, conn.msgtype).data) == {"name": "test"}
    assert got == status.messages
    assert _mcap_counts(bag) == status.messages  # the mcap library agrees

    images = list(read_images(bag, "/camera1/image_raw/compressed"))
    assert len(images) == n_cam and images[0][1].shape == (240, 320, 3)
    with RosbagSonarFile(bag) as f:
        assert len(f) == n_son
        assert np.array_equal(f[0].bearings_rad, son.bearings_rad)


def test_raw_images_and_split_by_size(tmp_path):
    bag = tmp_path / "split"
    status, cam, _ = _record(bag, seconds=1.5, images="both", split_size_mb=1.0)
    assert len(status.files) >= 3, status.files  # 320x240 raw frames are 230 kB each
    assert [p.name for p in sorted(bag.glob("*.mcap"))] == sorted(status.files)
    assert not any(p.is_dir() for p in bag.iterdir())
    with AnyReader([bag], default_typestore=sonar_typestore()) as reader:
        counts = {}
        for conn, _, _ in reader.messages():
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
    assert counts == status.messages
    assert counts["/camera1/image_raw"] == counts["/camera1/image_raw/compressed"] == \
        cam.health().frames
    assert counts["/rig/description"] == len(status.files)  # every file describes the rig
    raw = [img for _, img in read_images(bag, "/camera1/image_raw")]
    jpg = [img for _, img in read_images(bag, "/camera1/image_raw/compressed")]
    assert np.array_equal(raw[3], cam.images[3 % len(cam.images)])
    assert np.abs(raw[3].astype(int) - jpg[3]).mean() < 3


def test_existing_or_unwritable_path_fails_at_once(tmp_path):
    (tmp_path / "there").mkdir()
    with pytest.raises(RecorderError, match="exists already"):
        Recorder(tmp_path / "there").start()
    with pytest.raises(RecorderError, match="does not exist"):
        Recorder(tmp_path / "no" / "such" / "bag").start()
    (tmp_path / "file").write_text("x")
    with pytest.raises(RecorderError, match="does not exist"):
        Recorder(tmp_path / "file" / "bag").start()
    with pytest.raises(RecorderError, match="cannot record"):
        Recorder("/proc/sonoptic_bag").start()  # a file system nobody may write to
    with pytest.raises(RecorderError, match="MB free"):
        Recorder(tmp_path / "b", min_free_mb=1e12).start()


_FULL_DISK_CHILD = textwrap.dedent("""
    import json, resource, signal, sys, time
    from sonoptic.acquisition import Recorder
    from sonoptic.acquisition.synthetic import PatternCameraSource
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)   # EFBIG instead of being killed
    limit = 3_000_000
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))  # a disk that fills at 3 MB
    errors = []
    cam = PatternCameraSource("camera1", width=640, height=480, fps=30)
    rec = Recorder(sys.argv[1], images="raw", min_free_mb=0, on_error=errors.append).start()
    rec.attach([cam]); cam.start()
    t0 = time.monotonic()
    while rec.error is None and time.monotonic() - t0 < 20:
        time.sleep(0.01)
    t_err = time.monotonic() - t0
    time.sleep(0.3)
    refused = rec.write(cam.latest())   # after the failure nothing more is taken
    cam.stop(); st = rec.stop()
    print(json.dumps({"t_err": t_err, "state": st.state, "error": st.error,
                      "callbacks": errors, "refused": not refused}))
""")


def test_full_disk_stops_cleanly_and_is_reported(tmp_path):
    bag = tmp_path / "full"
    out = subprocess.run([sys.executable, "-c", _FULL_DISK_CHILD, str(bag)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert res["state"] == "failed" and res["refused"]
    assert "write failed" in res["error"] and "File too large" in res["error"]
    assert res["callbacks"] == [res["error"]]
    assert res["t_err"] < 5.0  # 3 MB of raw VGA frames at 30 fps: ~0.4 s, reported at once
    report = recover_bag(bag)   # what reached the disk is readable
    with AnyReader([bag], default_typestore=sonar_typestore()) as reader:
        n = sum(1 for _ in reader.messages())
    assert n == report.total_messages > 0


def test_source_restart_keeps_its_subscribers():
    cam = PatternCameraSource("c", width=32, height=24, fps=50)
    q = cam.subscribe(maxsize=4)
    cam.start()
    assert q.get(timeout=5) is not None
    cam.stop()
    while q.get_nowait() is not None:
        pass
    assert q.get(timeout=0.1) is None and cam.state == "stopped"
    cam.start()  # e.g. the GUI switching a sensor off and on
    try:
        s = q.get(timeout=5)
        assert s is not None and cam.state == "running"
        assert cam.health().dropped == q.dropped
    finally:
        cam.stop()


def test_split_by_duration(tmp_path):
    bag = tmp_path / "dur"
    status, cam, son = _record(bag, seconds=1.6, split_duration_s=0.5)
    assert len(status.files) >= 3, status.files
    with AnyReader([bag], default_typestore=sonar_typestore()) as reader:
        n = sum(1 for c, _, _ in reader.messages() if c.topic == "/sonar/image")
        assert reader.duration > 1.2e9
    assert n == son.health().frames
