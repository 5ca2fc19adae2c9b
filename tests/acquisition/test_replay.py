"""Replay of a recorded bag: same streams, 1x / Nx / max speed, seek, device states."""

import time

import numpy as np
import pytest

from sonoptic.acquisition import DeviceState, Recorder
from sonoptic.acquisition.replay import BagReplay
from sonoptic.acquisition.synthetic import PatternCameraSource, PatternSonarSource


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("replay") / "rec"
    cam = PatternCameraSource("camera1", width=160, height=120, fps=20)
    son = PatternSonarSource("sonar", n_beams=32, n_ranges=64, rate_hz=10)
    rec = Recorder(path).start()
    rec.attach([cam, son])
    cam.start()
    son.start()
    for k in range(10):
        rec.write_devices([DeviceState("light1", "light", k / 10, k / 10, True, 1100 + 80 * k)])
        time.sleep(0.2)
    cam.stop()
    son.stop()
    st = rec.stop()
    return path, st, cam


def test_replay_as_fast_as_possible_delivers_everything(bag):
    path, st, cam = bag
    with BagReplay(path, speed=float("inf")) as rp:
        assert set(rp.sources) == {"camera1", "sonar"}
        assert rp.cameras == ["camera1"] and rp.sonars == ["sonar"]
        assert rp.wait(20)
        assert rp.sources["camera1"].health().frames == st.messages[
            "/camera1/image_raw/compressed"]
        assert rp.sources["sonar"].health().frames == st.messages["/sonar/image"]
        s = rp.latest("camera1")
        assert s.image.shape == (120, 160, 3) and "jpeg" in s.meta
        assert rp.latest("sonar").frame.n_beams == 32
        assert rp.device_states()["light1"].value == pytest.approx(0.9)
        assert rp.synchronizer.stats.emitted >= st.messages["/sonar/image"] - 1
        assert rp.status()["finished"] is True


def test_replay_speeds_and_seek(bag):
    path, _, _ = bag
    with BagReplay(path, speed=1.0) as rp:
        dur = rp.duration_s
        assert 1.5 < dur < 3.0
        t0 = time.monotonic()
        assert rp.wait(20)
        t1 = time.monotonic() - t0
    with BagReplay(path, speed=4.0) as rp:
        t0 = time.monotonic()
        assert rp.wait(20)
        t4 = time.monotonic() - t0
    assert t1 > 0.8 * dur and t4 < 0.6 * t1
    with BagReplay(path, speed=float("inf")) as rp:
        rp.pause()
        rp.seek(dur - 0.5)
        rp.resume()
        assert rp.wait(20)
        n = rp.sources["camera1"].health().frames
        assert 3 <= n <= 14  # only the last half second (20 fps)
        assert rp.position_s == pytest.approx(dur, abs=0.1)
        rp.seek(0.0)  # a finished replay plays again after a seek
        deadline = time.monotonic() + 10
        while rp.sources["camera1"].health().frames <= n and time.monotonic() < deadline:
            time.sleep(0.05)
        assert rp.sources["camera1"].health().frames > n


def test_samples_iterates_in_order(bag):
    path, st, cam = bag
    rp = BagReplay(path)
    try:
        samples = list(rp.samples())
    finally:
        rp.close()
    stamps = [s.timestamp_ns for s in samples]
    assert stamps == sorted(stamps)
    cams = [s for s in samples if s.source == "camera1"]
    assert len(cams) == st.messages["/camera1/image_raw/compressed"]
    k = cams[2].meta.get("index", 2)
    assert np.abs(cams[2].image.astype(int) - cam.images[k % len(cam.images)]).mean() < 4
