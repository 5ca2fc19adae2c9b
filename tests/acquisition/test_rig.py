"""The simulated rig end to end: the simulator follows the simulated devices, recording
through the Rig, and rig-level errors."""

import copy
import json
import time

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from sonoptic.acquisition import (
    DEFAULT_RIG,
    DeviceError,
    RecorderError,
    Rig,
    RigConfigError,
    rig_config_from_mapping,
)
from sonoptic.acquisition.replay import BagReplay
from sonoptic.io.rosbag import sonar_typestore


def _small_rig(**changes):
    cfg = copy.deepcopy(DEFAULT_RIG)
    cfg["simulator"] = {"camera_size": [320, 180], "fps": 10}
    cfg.update(changes)
    return Rig(rig_config_from_mapping(cfg))


def _next(rig, name):
    # a frame made after a change: the source's newest sample, the hub's newest frame not
    # yet taken by the source and the one being rendered can all predate it
    s = rig.latest(name)
    return rig.sources[name].wait_latest(after_seq=s.seq + 2, timeout=10)


@pytest.fixture(scope="module")
def rig():
    r = _small_rig().start()
    assert r.wait_ready(20)
    yield r
    r.close()


def test_simulated_camera_brightens_with_the_lights_and_moves_with_tilt(rig):
    rig.set_light("all", on=False)
    dark = _next(rig, "camera1").image.astype(float)
    states = rig.set_light("all", level=1.0)
    assert all(s.on and s.value == 1.0 for s in states.values())
    bright = _next(rig, "camera1").image.astype(float)
    assert bright.mean() > dark.mean() + 3
    same = _next(rig, "camera1").image.astype(float)
    rig.set_tilt("tilt_camera1", 30.0, wait=True)
    tilted = _next(rig, "camera1").image.astype(float)
    assert np.abs(tilted - same).mean() > 4 * np.abs(same - bright).mean()
    assert rig.device_states()["tilt_camera1"].value == pytest.approx(30.0, abs=0.05)
    assert rig.hub.simulator.rig.camera("camera1").mount.tilt_deg == pytest.approx(30.0,
                                                                                   abs=0.05)
    rig.centre_tilt("tilt_camera1", wait=True)
    with pytest.raises(DeviceError, match="beyond the soft limits"):
        rig.set_tilt("tilt_sonar", -50)
    with pytest.raises(DeviceError, match="no light"):
        rig.set_light("light9", on=True)


def test_record_through_the_rig(rig, tmp_path):
    bag = tmp_path / "rigbag"
    rec = rig.start_recording(bag)
    assert rig.recording
    rig.set_light("light1", level=0.25)
    _next(rig, "sonar")
    _next(rig, "sonar")
    rig.refresh_devices()
    t_mark = rig.mark({"label": "wreck", "bearing_deg": 12.5})
    time.sleep(0.5)
    st = rig.stop_recording()
    with pytest.raises(RecorderError, match="not recording"):
        rec.write_marker({"late": True})
    assert st.error is None and rec.status().state == "stopped" and not rig.recording
    status = rig.status()
    assert json.dumps(status)  # JSON-friendly for the GUI
    assert set(status["sources"]) == {"camera1", "camera2", "sonar"}
    with AnyReader([bag], default_typestore=sonar_typestore()) as reader:
        topics = {c.topic for c in reader.connections}
        levels = []
        for conn, _, raw in reader.messages():
            if conn.topic == "/rig/lights":
                js = reader.deserialize(raw, conn.msgtype)
                levels.append(dict(zip(js.name, js.position, strict=True))["light1"])
            if conn.topic == "/rig/description":
                desc = json.loads(reader.deserialize(raw, conn.msgtype).data)
    assert {"/camera1/image_raw/compressed", "/camera2/image_raw/compressed", "/sonar/image",
            "/rig/tilt", "/rig/devices"} <= topics
    assert levels[-1] == pytest.approx(0.25)
    assert desc["devices"]["tilt_sonar"]["limit_deg"] == 45.0
    rp = BagReplay(bag)
    try:
        assert rp.markers == [(t_mark, {"label": "wreck", "bearing_deg": 12.5})]
    finally:
        rp.close()


def test_rig_with_bad_source_options_names_the_key(tmp_path):
    cfg = copy.deepcopy(DEFAULT_RIG)
    cfg["sources"][0] = {"name": "camera1", "type": "simulated_camera", "camera": "camera7"}
    with pytest.raises(RigConfigError, match=r"sources\[0\].*camera7"):
        Rig(rig_config_from_mapping(cfg))


def test_vendor_sdk_extension_point(shared_data):
    """A vendor-SDK sonar plugs in with register_source_type and is used from rig YAML."""
    from sonoptic.acquisition import SOURCE_TYPES, SdkSonarSource, register_source_type
    from sonoptic.io import open_sonar

    class ReplaySdk(SdkSonarSource):  # stands for e.g. a BlueView SDK binding
        def connect(self):
            self.reader = open_sonar(self.options["file"])
            self.k = 0

        def next_ping(self):
            if self.k >= len(self.reader):
                return None
            f = self.reader[self.k]
            self.k += 1
            time.sleep(0.02)
            return f.replace(timestamp_ns=time.time_ns())

        def disconnect(self):
            self.reader.close()

    register_source_type("test_sdk", lambda name, opts, key: ReplaySdk(name, opts))
    try:
        with pytest.raises(Exception, match="registered already"):
            register_source_type("test_sdk", lambda n, o, k: ReplaySdk(n, o))
        cfg = rig_config_from_mapping({"sources": [{
            "name": "aris", "type": "test_sdk",
            "file": str(shared_data / "sonar/aris/sample.aris")}]})
        rig = Rig(cfg).start()
        try:
            s = rig.sources["aris"].wait_latest(timeout=10)
            assert s is not None and s.kind == "sonar" and s.frame.n_beams == 48
            assert rig.sonars == ["aris"]
        finally:
            rig.close()
    finally:
        SOURCE_TYPES.pop("test_sdk", None)


def test_sdk_source_from_an_installed_entry_point(tmp_path, monkeypatch, shared_data):
    """A package that declares a ``sonoptic.sources`` entry point is found by type name."""
    from sonoptic.acquisition import SOURCE_TYPES

    pkg = tmp_path / "fake_vendor_sdk.py"
    pkg.write_text(
        "import time\n"
        "from sonoptic.acquisition import SdkSonarSource\n"
        "from sonoptic.io import open_sonar\n"
        "class Src(SdkSonarSource):\n"
        "    def connect(self):\n"
        "        self.r = open_sonar(self.options['file']); self.k = 0\n"
        "    def next_ping(self):\n"
        "        f = self.r[self.k % len(self.r)]; self.k += 1; time.sleep(0.02)\n"
        "        return f.replace(timestamp_ns=time.time_ns())\n"
        "def make(name, options, key):\n"
        "    return Src(name, options)\n")
    dist = tmp_path / "fake_vendor_sdk-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: fake-vendor-sdk\n"
                                   "Version: 1.0\n")
    (dist / "entry_points.txt").write_text("[sonoptic.sources]\nvendor_fls = "
                                           "fake_vendor_sdk:make\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        cfg = rig_config_from_mapping({"sources": [{
            "name": "fls", "type": "vendor_fls",
            "file": str(shared_data / "sonar/oculus/three_pings_8bit.raw")}]})
        rig = Rig(cfg).start()
        try:
            s = rig.sources["fls"].wait_latest(timeout=10)
            assert s is not None and s.frame.n_beams == 256
        finally:
            rig.close()
    finally:
        SOURCE_TYPES.pop("vendor_fls", None)
