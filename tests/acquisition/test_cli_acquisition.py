"""``sonoptic record``, ``replay`` and ``devices`` on the simulated rig and on real files."""

import json
import textwrap

from sonoptic.cli import main


def _rig_file(tmp_path, extra=""):
    p = tmp_path / "rig.yaml"
    p.write_text(textwrap.dedent("""\
        name: small-sim
        simulator: {camera_size: [160, 90], fps: 10}
        sources:
          - {name: camera1, type: simulated_camera}
          - {name: sonar, type: simulated_sonar}
        controllers: [{name: servos, type: simulated}]
        devices:
          - {name: light1, type: light, controller: servos, channel: 0, switched_on: true,
             level: 0.6}
          - {name: tilt_camera1, type: tilt, controller: servos, channel: 1, sensor: camera1}
        """) + extra)
    return p


def test_record_then_replay(tmp_path, capsys):
    bag = tmp_path / "bag"
    rig = _rig_file(tmp_path)
    assert main(["record", "--rig", str(rig), "-o", str(bag), "--duration", "1.5", "--quiet",
                 "--json"]) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec["state"] == "stopped" and rec["error"] is None and rec["dropped"] == 0
    n_cam = rec["messages"]["/camera1/image_raw/compressed"]
    assert n_cam >= 3 and rec["messages"]["/sonar/image"] >= 3
    assert main(["replay", str(bag), "--speed", "max", "--quiet", "--json"]) == 0
    rp = json.loads(capsys.readouterr().out)
    assert rp["streams"]["camera1"]["frames"] == n_cam
    assert rp["devices"]["light1"]["value"] == 0.6
    assert main(["replay", str(bag), "--speed", "max", "--quiet"]) == 0
    assert f"camera1 (camera, /camera1/image_raw/compressed): {n_cam} frames" in \
        capsys.readouterr().out


def test_record_default_rig_and_errors(tmp_path, capsys):
    bag = tmp_path / "b"
    assert main(["record", "-o", str(bag), "--duration", "1", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "/camera2/image_raw/compressed" in out and "dropped 0" in out
    assert main(["record", "-o", str(bag), "--duration", "1", "--quiet"]) == 1
    assert "exists already" in capsys.readouterr().err
    bad = _rig_file(tmp_path, "recording: {images: png}\n")
    assert main(["record", "--rig", str(bad), "-o", str(tmp_path / "c")]) == 1
    assert "recording.images" in capsys.readouterr().err


def test_devices(tmp_path, capsys):
    assert main(["devices", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert {"light1", "light2", "tilt_camera1", "tilt_camera2", "tilt_sonar"} == set(rows)
    rig = str(_rig_file(tmp_path))
    assert main(["devices", "--rig", rig, "--json", "light", "light1", "0.25"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert rows["light1"]["value"] == 0.25 and rows["light1"]["pulse_us"] == 1300.0
    assert main(["devices", "--rig", rig, "--json", "light", "light1", "off"]) == 0
    assert json.loads(capsys.readouterr().out)["light1"]["on"] is False
    assert main(["devices", "--rig", rig, "--json", "tilt", "tilt_camera1", "-20",
                 "--wait"]) == 0
    assert abs(json.loads(capsys.readouterr().out)["tilt_camera1"]["value"] + 20) < 0.05
    assert main(["devices", "--rig", rig, "tilt", "tilt_camera1", "60"]) == 1
    assert "tilt 60.0 deg beyond the soft limits ±45 deg" in capsys.readouterr().err
    assert main(["devices", "--rig", rig, "light", "light1", "bright"]) == 1
    assert "on, off or a level" in capsys.readouterr().err
    assert main(["devices", "--rig", rig]) == 0
    assert "tilt_camera1" in capsys.readouterr().out


def test_record_test_pattern_rig_without_simulator(tmp_path, capsys):
    rig = tmp_path / "pattern.yaml"
    rig.write_text(textwrap.dedent("""\
        sources:
          - {name: cam, type: test_pattern_camera, width: 320, height: 240, fps: 25}
          - {name: fls, type: test_pattern_sonar, n_beams: 128, n_ranges: 256, rate_hz: 20}
        sync: {reference: fls, policy: hold}
        """))
    bag = tmp_path / "p"
    assert main(["record", "--rig", str(rig), "-o", str(bag), "--duration", "1", "--quiet",
                 "--json"]) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec["messages"]["/cam/image_raw/compressed"] >= 8
    assert rec["messages"]["/fls/image"] >= 6
    assert "/rig/lights" not in rec["messages"]  # no devices in this rig
