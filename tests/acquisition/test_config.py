"""The rig YAML: the default rig, a hardware rig, and bad files -> errors naming the key."""

import textwrap

import pytest

from sonoptic.acquisition import DEFAULT_RIG, RigConfigError, load_rig_config
from sonoptic.acquisition.config import SonarFileOptions


def _write(tmp_path, text):
    p = tmp_path / "rig.yaml"
    p.write_text(textwrap.dedent(text))
    return p


def test_default_rig_is_the_simulated_rig():
    cfg = load_rig_config(None)
    assert cfg.simulated and [s.name for s in cfg.sources] == ["camera1", "camera2", "sonar"]
    assert [d.name for d in cfg.devices] == [d["name"] for d in DEFAULT_RIG["devices"]]


def test_hardware_rig_file(tmp_path, shared_data):
    (tmp_path / "calib.yaml").write_text("cameras: {}\n")
    p = _write(tmp_path, f"""\
        name: tank
        calibration: calib.yaml
        sources:
          - {{name: camera1, type: camera, url: "rtsp://192.168.1.10:554/stream1", fps: 30}}
          - {{name: usb, type: camera, url: 0}}
          - name: sonar
            type: sonar_file
            path: {shared_data / "sonar/aris/sample.aris"}
        controllers:
          - {{name: maestro, type: simulated}}
        devices:
          - {{name: light1, type: light, controller: maestro, channel: 0, level: 0.5}}
          - {{name: tilt1, type: tilt, controller: maestro, channel: 1, sensor: camera1,
              initial_deg: -10, limit_deg: 40}}
        sync: {{reference: sonar, tolerance_s: 0.04, policy: hold}}
        recording: {{split_size_mb: 500}}
        """)
    cfg = load_rig_config(p)
    assert cfg.calibration == str(tmp_path / "calib.yaml")
    assert cfg.source("usb").options.url == "0"
    assert isinstance(cfg.source("sonar").options, SonarFileOptions)
    assert cfg.devices[1].initial_deg == -10 and cfg.sync.policy == "hold"
    assert cfg.recording.split_size_mb == 500


@pytest.mark.parametrize("body, key, words", [
    ("sources: [{name: c, type: lidar}]", "sources[0].type", "unknown source type 'lidar'"),
    ("sources: [{name: c, type: camera, url: 'htp://cam/x'}]", "sources[0].url",
     "unknown scheme 'htp'"),
    ("sources: [{name: c, type: camera, url: 'rtsp://'}]", "sources[0].url", "no host"),
    ("sources: [{name: c, type: camera}]", "sources[0].url", "required"),
    ("sources: [{name: c, type: camera, url: 0, fsp: 30}]", "sources[0]",
     "unknown key 'fsp' (did you mean 'fps'?)"),
    ("sources: [{name: c, type: camera, url: 0, fps: fast}]", "sources[0].fps",
     "expected a number"),
    ("sources: [{name: s, type: sonar_file, path: /no/such.aris}]", "sources[0].path",
     "does not exist"),
    ("sources: [{name: c, type: simulated_camera}, {name: c, type: simulated_sonar}]",
     "sources[1].name", "duplicate"),
    ("sources: [{name: c, type: simulated_camera}]\ncontrollers: [{name: m, type: maestro, "
     "port: /dev/ttyACM_nope}]", "controllers[0].port", "'/dev/ttyACM_nope' does not exist"),
    ("sources: [{name: c, type: simulated_camera}]\ncontrollers: [{name: m, type: maestro}]",
     "controllers[0].port", "required"),
    ("sources: [{name: c, type: simulated_camera}]\ncontrollers: [{name: m, type: simulated}]\n"
     "devices: [{name: t, type: tilt, controller: m, channel: 1, initial_deg: 60}]",
     "devices[0].initial_deg", "tilt 60.0 deg beyond the soft limits ±45"),
    ("sources: [{name: c, type: simulated_camera}]\ncontrollers: [{name: m, type: simulated}]\n"
     "devices: [{name: t, type: tilt, controller: m, channel: 1, limit_deg: 90}]",
     "devices[0].limit_deg", "(0, 45]"),
    ("sources: [{name: c, type: simulated_camera}]\ncontrollers: [{name: m, type: simulated}]\n"
     "devices: [{name: t, type: tilt, controller: x, channel: 1}]", "devices[0].controller",
     "no controller named 'x'"),
    ("sources: [{name: c, type: simulated_camera}]\ncontrollers: [{name: m, type: simulated}]\n"
     "devices: [{name: a, type: light, controller: m, channel: 1},"
     " {name: b, type: light, controller: m, channel: 1}]", "devices[1].channel", "used by"),
    ("sources: [{name: c, type: simulated_camera}]\nsync: {policy: latest}", "sync.policy",
     "expected one of"),
    ("sources: [{name: c, type: simulated_camera}]\nsync: {reference: sonar}",
     "sync.reference", "no source named 'sonar'"),
    ("sources: [{name: c, type: simulated_camera}]\nlights: []", "lights", "unknown key"),
    ("sources: [{name: c, type: simulated_camera}]\ncalibration: nope.yaml", "calibration",
     "does not exist"),
    ("sources: []", "sources", "at least one"),
])
def test_bad_rig_files_name_the_key(tmp_path, body, key, words):
    p = _write(tmp_path, body + "\n")
    with pytest.raises(RigConfigError) as exc:
        load_rig_config(p)
    msg = str(exc.value)
    assert exc.value.key == key, msg
    assert msg.startswith(f"{p}: {key}: ") and words in msg


def test_yaml_syntax_error_names_the_file(tmp_path):
    p = _write(tmp_path, "sources: [unclosed\n")
    with pytest.raises(RigConfigError, match="invalid YAML"):
        load_rig_config(p)


def test_bare_on_key_is_explained(tmp_path):
    p = _write(tmp_path, """\
        sources: [{name: c, type: simulated_camera}]
        controllers: [{name: m, type: simulated}]
        devices: [{name: l, type: light, controller: m, channel: 0, on: true}]
        """)
    with pytest.raises(RigConfigError, match=r"devices\[0\].*switched_on"):
        load_rig_config(p)
