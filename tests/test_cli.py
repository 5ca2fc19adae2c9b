import json

import numpy as np
import pytest

from sonoptic import SonarFrame
from sonoptic.cli import main
from sonoptic.io import detect_format, open_sonar


def test_info_json_on_real_aris(shared_data, capsys):
    assert main(["info", str(shared_data / "sonar/aris/sample.aris"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    exp = json.loads((shared_data / "sonar/aris/expected.json").read_text())
    f0 = exp["frames"][0]
    assert info["format"] == "aris" and info["frames"] == exp["frame_count_from_file_size"]
    assert info["n_beams"] == f0["beam_count"] and info["n_ranges"] == f0["samples_per_beam"]
    assert info["range_min_m"] == pytest.approx(f0["range_start_m"], rel=1e-9)
    assert info["sound_speed_mps"] == pytest.approx(f0["sound_speed_m_s"], rel=1e-9)
    for key in ("range_max_m", "bearing_min_deg", "bearing_max_deg", "frequency_hz"):
        assert key in info
    assert info["bearing_min_deg"] == pytest.approx(-7.339, abs=1e-6)
    assert info["bearing_max_deg"] == pytest.approx(7.339, abs=1e-6)


def test_info_json_on_real_oculus(shared_data, capsys):
    assert main(["info", str(shared_data / "sonar/oculus/three_pings_8bit.raw"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["format"] == "oculus" and info["frames"] == 3
    assert (info["n_beams"], info["n_ranges"]) == (256, 703)
    assert info["bearing_min_deg"] == pytest.approx(-30.0)
    assert info["bearing_max_deg"] == pytest.approx(30.0)
    assert info["sound_speed_mps"] == pytest.approx(1490.658551265436)
    assert info["frequency_hz"] == pytest.approx(2098880.5970149254)


def test_info_text_and_optical(shared_data, capsys):
    assert main(["info", str(shared_data / "sonar/aris/sample.aris")]) == 0
    out = capsys.readouterr().out
    assert "n_beams" in out and "48" in out
    assert main(["info", str(shared_data / "optical/images/lsui_25.jpg"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["width"] == 1280 and info["height"] == 1024


def test_render_real_files(shared_data, tmp_path, capsys):
    import cv2

    out = tmp_path / "fan.png"
    rc = main(["render", str(shared_data / "sonar/oculus/three_pings_8bit.raw"), "-o", str(out),
               "--frame", "2", "--colormap", "inferno", "--rings"])
    assert rc == 0 and out.exists()
    img = cv2.imread(str(out))
    assert img.shape[0] == 1000 and img.shape[2] == 3 and img.mean() > 5
    out2 = tmp_path / "aris.png"
    assert main(["render", str(shared_data / "sonar/aris/sample.aris"), "-o", str(out2),
                 "--height", "400"]) == 0
    assert cv2.imread(str(out2)).shape[0] == 400


def test_cli_errors_are_one_line(tmp_path, capsys):
    bad = tmp_path / "junk.bin"
    bad.write_bytes(b"\x00\x01\x02garbage" * 10)
    assert main(["info", str(bad)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("sonoptic: error:") and "unrecognised sonar format" in err
    assert "\n" not in err
    assert main(["info", str(tmp_path / "missing.aris")]) == 1
    assert "no such file" in capsys.readouterr().err


def test_render_frame_out_of_range(tmp_path, capsys):
    from sonoptic.io.native import write_npz

    f = SonarFrame(np.zeros((10, 4), np.uint8), [-0.1, 0, 0.1, 0.2], np.linspace(1, 2, 10))
    p = tmp_path / "one.npz"
    write_npz(p, [f])
    assert detect_format(p) == "npz"
    with open_sonar(p) as src:
        assert len(src) == 1
    assert main(["render", str(p), "-o", str(tmp_path / "x.png"), "--frame", "5"]) == 1
    assert "out of range" in capsys.readouterr().err


def test_truncated_aris_header_via_cli(shared_data, tmp_path, capsys):
    data = (shared_data / "sonar/aris/sample.aris").read_bytes()
    p = tmp_path / "cut.aris"
    p.write_bytes(data[:500])
    assert main(["info", str(p)]) == 1
    err = capsys.readouterr().err
    assert "cut.aris" in err and "Traceback" not in err


def test_cli_warnings_and_unexpected_errors_are_one_line(shared_data, tmp_path, capsys,
                                                          monkeypatch):
    data = (shared_data / "sonar/aris/sample.aris").read_bytes()
    p = tmp_path / "cut.aris"
    p.write_bytes(data[: len(data) - 5000])
    assert main(["info", str(p)]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("sonoptic: warning:") and "5 complete" in err[0]

    import sonoptic.commands.info as info_cmd

    def boom(args):
        raise RuntimeError("kaput")

    monkeypatch.setattr(info_cmd, "run", boom)
    assert main(["info", str(p)]) == 1
    err = capsys.readouterr().err.strip()
    assert err == ("sonoptic: error: unexpected RuntimeError: kaput "
                   "(set SONOPTIC_DEBUG=1 for a traceback)")


def test_render_range_options(shared_data, tmp_path, capsys):
    src = str(shared_data / "sonar/oculus/three_pings_8bit.raw")
    assert main(["render", src, "-o", str(tmp_path / "a.png"), "--mpp", "0"]) == 1
    assert "--mpp must be > 0" in capsys.readouterr().err
    import cv2

    assert main(["render", src, "-o", str(tmp_path / "b.png"), "--vmin", "0", "--vmax", "64",
                 "--height", "300"]) == 0
    assert main(["render", src, "-o", str(tmp_path / "c.png"), "--height", "300"]) == 0
    bright = cv2.imread(str(tmp_path / "b.png")).mean()
    plain = cv2.imread(str(tmp_path / "c.png")).mean()
    assert bright > plain * 1.5


def test_info_and_render_bag_with_two_sonar_topics(tmp_path, capsys):
    from sonoptic.io.rosbag import BagWriter

    def frame(n_beams, t):
        return SonarFrame(np.full((20, n_beams), 100, np.uint8),
                          np.radians(np.linspace(-30, 30, n_beams)),
                          np.linspace(1.0, 5.0, 20), timestamp_ns=t)

    bag = tmp_path / "two"
    with BagWriter(bag) as w:
        for i in range(3):
            w.add_sonar("/m900/sonar_900khz", frame(16, 10 + i))
            w.add_sonar("/m900/sonar_2250khz", frame(32, 20 + i))
    assert main(["info", str(bag), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert sorted(t["topic"] for t in info["topics"]) == ["/m900/sonar_2250khz",
                                                         "/m900/sonar_900khz"]
    assert {t["n_beams"] for t in info["topics"]} == {16, 32}
    assert main(["info", str(bag), "--topic", "/m900/sonar_900khz", "--json"]) == 0
    one = json.loads(capsys.readouterr().out)
    assert one["n_beams"] == 16 and "topics" not in one
    assert main(["render", str(bag), "--topic", "/m900/sonar_2250khz", "-o",
                 str(tmp_path / "t.png"), "--height", "100"]) == 0
    assert main(["render", str(bag), "-o", str(tmp_path / "u.png")]) == 1
    assert "several" in capsys.readouterr().err
