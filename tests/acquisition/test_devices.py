"""Lights and tilt over a real serial conversation (pty + Maestro emulator), and the
simulated driver."""

import time

import pytest

from sonoptic.acquisition import DeviceError, Light, MaestroDriver, SimulatedServoDriver, TiltServo

from .maestro_emulator import MaestroEmulator


@pytest.fixture
def emu():
    e = MaestroEmulator()
    yield e
    e.close()


def test_maestro_light_and_tilt_over_pty(emu):
    drv = MaestroDriver(emu.port, timeout_s=0.3)
    try:
        light = Light("light1", drv, 0)
        st = light.dim(0.5)
        assert st.pulse_us == pytest.approx(1500.0) and st.value == pytest.approx(0.5)
        assert emu.ch[0][1] == 1500 * 4  # the emulator holds the commanded target
        assert light.off().pulse_us == pytest.approx(1100.0)
        assert light.on().value == pytest.approx(0.5)  # back to the dimmer setting
        assert light.dim(1.0).pulse_us == pytest.approx(1900.0)
        # the wire bytes of "set target ch 0 to 1900 us" (7600 quarter-us)
        assert bytes([0x84, 0, 7600 & 0x7F, 7600 >> 7]) in emu.requests

        tilt = TiltServo("tilt_camera1", drv, 2, rate_deg_s=90.0)
        t0 = time.monotonic()
        st = tilt.set_deg(20.0, wait=True)
        took = time.monotonic() - t0
        # rate limit sent as the Maestro speed: 90 deg/s * 7.41 us/deg / 25 -> 27 units
        assert emu.ch[2][3] == 27
        assert st.value == pytest.approx(20.0, abs=0.1) and st.target == 20.0
        assert took > 0.12  # 20 deg at 90 deg/s is ramped, not a jump (~0.22 s)
        with pytest.raises(DeviceError, match=r"60.*soft limits ±45"):
            tilt.set_deg(60.0)
        assert tilt.centre(wait=True).value == pytest.approx(0.0, abs=0.1)
        assert drv.get_errors() == 0
    finally:
        drv.close()


@pytest.mark.parametrize("mode", ["garble", "short", "silent"])
def test_bad_reply_is_an_error_naming_the_port_not_a_hang(emu, mode):
    drv = MaestroDriver(emu.port, timeout_s=0.3)
    try:
        light = Light("light1", drv, 0)
        emu.mode = mode
        t0 = time.monotonic()
        with pytest.raises(DeviceError) as exc:
            light.dim(0.3)
        assert time.monotonic() - t0 < 2.0
        assert emu.port in str(exc.value)
        assert ("garbled" if mode == "garble" else "timeout") in str(exc.value)
        emu.mode = "ok"  # the controller recovers: the next command works again
        assert light.dim(0.3).value == pytest.approx(0.3)
    finally:
        drv.close()


def test_disconnect_mid_command(emu):
    drv = MaestroDriver(emu.port, timeout_s=0.3)
    try:
        tilt = TiltServo("tilt_sonar", drv, 4)
        emu.mode = "disconnect"
        t0 = time.monotonic()
        with pytest.raises(DeviceError) as exc:
            tilt.set_deg(10.0)
        assert time.monotonic() - t0 < 2.0
        assert emu.port in str(exc.value)
        assert tilt.error is not None
        with pytest.raises(DeviceError, match=emu.port):
            tilt.state()
    finally:
        drv.close()


def test_missing_port_names_it():
    with pytest.raises(DeviceError, match="/dev/ttyACM_missing"):
        MaestroDriver("/dev/ttyACM_missing")


def test_simulated_driver_ramps_and_confirms():
    drv = SimulatedServoDriver()
    tilt = TiltServo("t", drv, 3, rate_deg_s=200.0)
    st = tilt.set_deg(-30.0)
    assert -30.0 <= st.value <= 0.0
    assert tilt.set_deg(-30.0, wait=True).value == pytest.approx(-30.0, abs=0.05)  # 0.25 us steps
    light = Light("l", drv, 0)
    assert light.dim(0.25).pulse_us == pytest.approx(1300.0)
    with pytest.raises(DeviceError, match="level 1.5"):
        light.dim(1.5)
    with pytest.raises(DeviceError, match="channel 30"):
        Light("x", drv, 30)


def test_reopens_the_port_after_a_replug(tmp_path):
    """Unplugged mid-command, plugged back (a new device node behind the same name)."""
    first = MaestroEmulator()
    link = tmp_path / "ttyMaestro"
    link.symlink_to(first.port)
    drv = MaestroDriver(str(link), timeout_s=0.3)
    second = None
    try:
        light = Light("light1", drv, 0)
        assert light.dim(0.5).value == pytest.approx(0.5)
        first.mode = "disconnect"
        with pytest.raises(DeviceError, match=str(link)):
            light.dim(0.6)
        second = MaestroEmulator()
        link.unlink()
        link.symlink_to(second.port)
        assert light.dim(0.7).pulse_us == pytest.approx(1660.0)  # reopened, confirmed
        assert second.ch[0][1] == 1660 * 4
    finally:
        drv.close()
        first.close()
        if second is not None:
            second.close()


def _serial_rig(tmp_path, port):
    p = tmp_path / "serial_rig.yaml"
    p.write_text(f"""\
sources: [{{name: cam, type: test_pattern_camera, width: 64, height: 48, fps: 5}}]
controllers: [{{name: maestro, type: maestro, port: {port}, timeout_s: 0.3}}]
devices:
  - {{name: light1, type: light, controller: maestro, channel: 0, switched_on: true,
      level: 0.5}}
  - {{name: tilt_cam, type: tilt, controller: maestro, channel: 5, sensor: cam,
      initial_deg: 10, rate_deg_s: null}}
""")
    return p


def test_devices_command_over_serial(emu, tmp_path, capsys):
    import json

    from sonoptic.acquisition import Rig
    from sonoptic.cli import main

    rig_file = _serial_rig(tmp_path, emu.port)
    # listing reads the hardware and commands nothing
    assert main(["devices", "--rig", str(rig_file), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert rows["light1"]["pulse_us"] == 1500.0 and rows["light1"]["port"] == emu.port
    assert not any(r[0] == 0x84 for r in emu.requests)
    assert main(["devices", "--rig", str(rig_file), "--json", "light", "light1", "0.75"]) == 0
    assert json.loads(capsys.readouterr().out)["light1"]["pulse_us"] == 1700.0
    assert emu.ch[0][1] == 1700 * 4
    assert main(["devices", "--rig", str(rig_file), "tilt", "tilt_cam", "-50"]) == 1
    assert "beyond the soft limits" in capsys.readouterr().err
    # a rig opened for work applies the configured start state
    rig = Rig.open(rig_file)
    try:
        st = rig.device_states()
        assert st["light1"].value == 0.5 and st["tilt_cam"].value == pytest.approx(10, abs=0.05)
        emu.mode = "silent"
        states = rig.refresh_devices()  # a dead controller: errors in the states, no hang
        assert emu.port in states["light1"].error
    finally:
        rig.close()
