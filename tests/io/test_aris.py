"""Tests of the ARIS reader: the real sample file against expected.json, plus synthetic files."""

from __future__ import annotations

import csv
import hashlib
import json
import math
import struct
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sonoptic.errors import SonarFormatError, TruncatedFileWarning
from sonoptic.io import aris as aris_module
from sonoptic.io.aris import (
    _LENS_TABLES,
    ARIS_SIGNATURE,
    FILE_HEADER_BYTES,
    FRAME_HEADER_BYTES,
    ArisFile,
    beam_count_from_ping_mode,
    beam_table,
    nominal_frequency_hz,
    open_aris,
)
from sonoptic.io.base import SonarSource

# ---------------------------------------------------------------------------- helpers

# Frame header field offsets (FrameHeader.h), used to build synthetic files.
FRAME_OFFSETS = {
    "FrameIndex": (0, "I"),
    "FrameTime": (4, "Q"),
    "Version": (12, "I"),
    "sonarTimeStamp": (20, "Q"),
    "ReceiverGain": (68, "I"),
    "PingMode": (436, "I"),
    "FrequencyHiLow": (440, "I"),
    "SamplePeriod": (452, "I"),
    "FrameRate": (460, "f"),
    "SoundSpeed": (464, "f"),
    "SamplesPerBeam": (468, "I"),
    "SampleStartDelay": (476, "I"),
    "LargeLens": (480, "I"),
    "TheSystemType": (484, "I"),
    "SonarSerialNumber": (488, "I"),
    "ReorderedSamples": (516, "I"),
    "Salinity": (520, "I"),
}


def frame_header(**fields: Any) -> bytes:
    """A 1024-byte ARIS frame header with sensible defaults (ARIS 1200 telephoto)."""
    values: dict[str, Any] = {
        "FrameIndex": 0,
        "FrameTime": 1_600_000_000_000_000,
        "Version": ARIS_SIGNATURE,
        "sonarTimeStamp": 1_600_000_001_000_000,
        "ReceiverGain": 12,
        "PingMode": 1,
        "FrequencyHiLow": 1,
        "SamplePeriod": 10,
        "FrameRate": 10.0,
        "SoundSpeed": 1500.0,
        "SamplesPerBeam": 8,
        "SampleStartDelay": 2000,
        "LargeLens": 1,
        "TheSystemType": 2,
        "SonarSerialNumber": 7,
        "ReorderedSamples": 1,
        "Salinity": 35,
    }
    values.update(fields)
    buf = bytearray(FRAME_HEADER_BYTES)
    for name, value in values.items():
        off, code = FRAME_OFFSETS[name]
        struct.pack_into("<" + code, buf, off, value)
    return bytes(buf)


def file_header(*, frame_count: int = 0, reverse: int = 0,
                signature: int = ARIS_SIGNATURE) -> bytes:
    buf = bytearray(FILE_HEADER_BYTES)
    struct.pack_into("<II", buf, 0, signature, frame_count)
    struct.pack_into("<I", buf, 40, reverse)
    return bytes(buf)


def make_aris(path: Path, frames: list[dict[str, Any]], *, beams: int = 48,
              reverse: int = 0, seed: int = 0) -> list[np.ndarray]:
    """Write a synthetic .aris file; returns the payload arrays written."""
    rng = np.random.default_rng(seed)
    parts = [file_header(frame_count=len(frames), reverse=reverse)]
    arrays = []
    for i, overrides in enumerate(frames):
        fields = {"FrameIndex": i, "FrameTime": 1_600_000_000_000_000 + i * 100_000}
        fields.update(overrides)
        samples = fields.get("SamplesPerBeam", 8)
        nb = fields.pop("_beams", beams)
        data = rng.integers(0, 256, size=(samples, nb), dtype=np.uint8)
        arrays.append(data)
        parts.append(frame_header(**fields))
        parts.append(data.tobytes())
    path.write_bytes(b"".join(parts))
    return arrays


# ---------------------------------------------------------------------------- real data


@pytest.fixture(scope="module")
def aris_dir(shared_data: Path) -> Path:
    return shared_data / "sonar" / "aris"


@pytest.fixture(scope="module")
def expected(aris_dir: Path) -> dict[str, Any]:
    return json.loads((aris_dir / "expected.json").read_text())


@pytest.fixture(scope="module")
def sample(aris_dir: Path):
    with open_aris(aris_dir / "sample.aris") as a:
        yield a


def test_file_identity(aris_dir: Path, expected: dict[str, Any]) -> None:
    data = (aris_dir / "sample.aris").read_bytes()
    assert len(data) == expected["file_bytes"]
    assert hashlib.sha256(data).hexdigest() == expected["file_sha256"]


def test_is_sonar_source(sample: ArisFile) -> None:
    assert isinstance(sample, SonarSource)
    assert sample.format == "aris"


def test_file_header_fields(sample: ArisFile, expected: dict[str, Any]) -> None:
    fh = expected["file_header"]
    assert f"0x{sample.file_header['Version']:08X}" == fh["Version"]
    assert sample.file_header["FrameCount"] == fh["FrameCount_field"]
    assert sample.file_header["NumRawBeams"] == fh["NumRawBeams_field"]
    assert sample.file_header["SamplesPerChannel"] == fh["SamplesPerChannel_field"]
    assert sample.file_header["SN"] == fh["SN_field"]
    assert sample.file_header["Reverse"] == fh["Reverse_field"]


def test_frame_count_and_offsets(sample: ArisFile, expected: dict[str, Any]) -> None:
    assert len(sample) == expected["frame_count_from_file_size"]
    assert sample.truncated_bytes == 0
    for fe in expected["frames"]:
        assert sample.frame_offset(fe["frame"]) == fe["frame_offset_bytes"]
        assert sample.frame_offset(fe["frame"]) + FRAME_HEADER_BYTES == fe["data_offset_bytes"]


@pytest.mark.parametrize("i", range(6))
def test_frame_matches_expected(sample: ArisFile, expected: dict[str, Any], i: int) -> None:
    fe = expected["frames"][i]
    f = sample[i]
    md = f.metadata
    # timing: FrameTime (PC clock) is the timestamp; the sonar clock is kept apart
    assert f.timestamp_ns == fe["timestamp_us"] * 1000
    assert md["timestamp_us"] == fe["timestamp_us"]
    utc = datetime.fromtimestamp(f.timestamp_ns // 1000 / 1e6, tz=UTC)
    assert utc.strftime("%Y-%m-%dT%H:%M:%S.%fZ") == fe["timestamp_utc"]
    assert md["sonar_timestamp_us"] == fe["sonar_timestamp_us"]
    assert md["frame_index"] == fe["FrameIndex"]
    assert md["file_frame"] == fe["frame"]
    # header fields
    for key in ("sample_period_us", "sample_start_delay_us", "samples_per_beam", "ping_mode",
                "beam_count", "frequency_hi_lo", "large_lens", "system_type",
                "serial_number", "reordered_samples", "salinity", "receiver_gain_db"):
        assert md[key] == fe[key], key
    assert md["sound_speed_m_s"] == fe["sound_speed_m_s"]
    assert f.sound_speed_mps == fe["sound_speed_m_s"]
    assert md["frame_rate"] == fe["frame_rate"]
    assert md["legacy_window_start_m"] == fe["legacy_window_start_m"]
    assert md["legacy_window_length_m"] == fe["legacy_window_length_m"]
    # geometry: sample k at range_start + k * sample_length (no half-sample offset)
    assert md["range_start_m"] == pytest.approx(fe["range_start_m"], rel=1e-13)
    assert md["sample_length_m"] == pytest.approx(fe["sample_length_m"], rel=1e-13)
    assert md["range_end_m"] == pytest.approx(fe["range_end_m"], rel=1e-13)
    k = np.arange(fe["samples_per_beam"])
    np.testing.assert_allclose(f.ranges_m, fe["range_start_m"] + k * fe["sample_length_m"],
                               rtol=1e-12)
    assert f.ranges_m[0] == pytest.approx(fe["range_start_m"], rel=1e-13)
    assert f.ranges_m[-1] + fe["sample_length_m"] == pytest.approx(fe["range_end_m"],
                                                                    rel=1e-12)
    # data
    d = fe["data"]
    assert list(f.intensity.shape) == d["shape"]
    assert f.intensity.dtype == np.dtype(d["dtype"])
    assert hashlib.sha256(np.ascontiguousarray(f.intensity).tobytes()).hexdigest() == d["sha256"]
    assert int(f.intensity.min()) == d["min"]
    assert int(f.intensity.max()) == d["max"]
    assert float(f.intensity.astype(np.float64).mean()) == pytest.approx(d["mean"], rel=1e-15)


def test_frame_equals_stored_payload(sample: ArisFile, aris_dir: Path,
                                     expected: dict[str, Any]) -> None:
    raw = (aris_dir / "sample.aris").read_bytes()
    fe = expected["frames"][3]
    n = 2000 * 48
    payload = np.frombuffer(raw, np.uint8, n, fe["data_offset_bytes"]).reshape(2000, 48)
    np.testing.assert_array_equal(sample[3].intensity, payload)


def test_bearings_from_telephoto_table(sample: ArisFile, aris_dir: Path) -> None:
    with open(aris_dir / "beam_angles_telephoto_48.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    centre = np.array([float(r["center_deg"]) for r in rows])
    left = np.array([float(r["left_deg"]) for r in rows])
    right = np.array([float(r["right_deg"]) for r in rows])
    f = sample[0]
    # beam 0 is the right-most beam; the table gives it the most negative angle
    np.testing.assert_array_equal(f.bearings_rad, -np.radians(centre))
    assert np.all(np.diff(f.bearings_rad) < 0)
    assert np.degrees(f.bearings_rad[0]) == pytest.approx(7.339)
    assert np.degrees(f.bearings_rad[-1]) == pytest.approx(-7.339)
    np.testing.assert_allclose(f.beam_widths_rad, np.radians(right - left), rtol=0, atol=1e-15)
    assert np.degrees(f.beam_widths_rad).min() == pytest.approx(0.142, abs=1e-9)
    assert np.degrees(f.beam_widths_rad).max() == pytest.approx(0.160, abs=1e-9)
    # not uniform: spacing 0.296..0.320 deg
    spacing = np.degrees(-np.diff(f.bearings_rad))
    assert spacing.min() == pytest.approx(0.296, abs=1e-9)
    assert spacing.max() == pytest.approx(0.320, abs=1e-9)
    assert f.metadata["lens_table"] == "aris_beams_telephoto_48"


def test_package_table_matches_shared_csv(aris_dir: Path) -> None:
    with open(aris_dir / "beam_angles_telephoto_48.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    t = beam_table(2, 1, 48)
    assert t.n_beams == len(rows) == 48
    for j, r in enumerate(rows):
        assert int(r["beam"]) == j
        assert t.center_deg[j] == float(r["center_deg"])
        assert t.left_deg[j] == float(r["left_deg"])
        assert t.right_deg[j] == float(r["right_deg"])
    assert t.left_deg.min() == -7.487 and t.right_deg.max() == 7.487


def test_frequency_and_info(sample: ArisFile) -> None:
    f = sample[0]
    assert f.frequency_hz == 1.2e6  # ARIS 1200, high frequency, nominal
    assert f.metadata["frequency_is_nominal"] is True
    assert f.metadata["system_name"] == "ARIS 1200"
    info = sample.info()
    assert info["format"] == "aris" and info["frames"] == 6
    assert info["n_beams"] == 48 and info["n_ranges"] == 2000
    assert info["file_header"]["SN"] == 1098
    json.dumps(info)
    json.dumps(f.metadata)


def test_iteration_and_negative_index(sample: ArisFile) -> None:
    frames = list(sample)
    assert len(frames) == 6
    assert frames[-1].equals(sample[-1])
    assert not frames[0].equals(frames[1])
    with pytest.raises(IndexError):
        sample[6]


def test_frame_count_ignores_header_field(tmp_path: Path, aris_dir: Path) -> None:
    raw = bytearray((aris_dir / "sample.aris").read_bytes())
    struct.pack_into("<I", raw, 4, 99)  # FrameCount claims 99
    p = tmp_path / "count99.aris"
    p.write_bytes(raw)
    with open_aris(p) as a:
        assert len(a) == 6
        assert a.file_header["FrameCount"] == 99


def test_truncated_tail_frame_is_excluded(tmp_path: Path, aris_dir: Path,
                                          sample: ArisFile) -> None:
    raw = (aris_dir / "sample.aris").read_bytes()
    cut = sample.frame_offset(5) + FRAME_HEADER_BYTES + 1234
    p = tmp_path / "cut.aris"
    p.write_bytes(raw[:cut])
    with pytest.warns(UserWarning, match="incomplete tail frame is excluded"):
        a = open_aris(p)
    with a:
        assert len(a) == 5
        assert a.truncated_bytes == FRAME_HEADER_BYTES + 1234
        for i in range(5):
            assert a[i].equals(sample[i])
        assert a.info()["truncated_bytes"] == FRAME_HEADER_BYTES + 1234


# ---------------------------------------------------------------------------- synthetic


def test_synthetic_geometry(tmp_path: Path) -> None:
    p = tmp_path / "s.aris"
    arrays = make_aris(p, [{"SampleStartDelay": 1000, "SamplePeriod": 4, "SoundSpeed": 1500.0},
                           {"SampleStartDelay": 3000, "SamplePeriod": 8, "SoundSpeed": 1480.0}])
    with ArisFile(p) as a:
        assert len(a) == 2
        f0, f1 = a[0], a[1]
        np.testing.assert_array_equal(f0.intensity, arrays[0])
        np.testing.assert_array_equal(f1.intensity, arrays[1])
        np.testing.assert_allclose(f0.ranges_m, 0.75 + np.arange(8) * 0.003, rtol=1e-12)
        np.testing.assert_allclose(f1.ranges_m, 2.22 + np.arange(8) * 0.00592, rtol=1e-12)
        assert f1.timestamp_ns == (1_600_000_000_000_000 + 100_000) * 1000


@pytest.mark.parametrize(("mode", "beams"), [(m, 48) for m in (1, 2)]
                         + [(m, 96) for m in (3, 4, 5)] + [(m, 64) for m in (6, 7, 8)]
                         + [(m, 128) for m in (9, 10, 11, 12)])
def test_beam_count_from_ping_mode(mode: int, beams: int) -> None:
    assert beam_count_from_ping_mode(mode) == beams


@pytest.mark.parametrize("mode", [0, 13, 2**31])
def test_bad_ping_mode_function(mode: int) -> None:
    with pytest.raises(ValueError, match=str(mode)):
        beam_count_from_ping_mode(mode)


def test_unknown_ping_mode_in_file(tmp_path: Path) -> None:
    p = tmp_path / "s.aris"
    make_aris(p, [{"PingMode": 13}])
    with pytest.raises(SonarFormatError, match="PingMode 13") as ei:
        ArisFile(p)
    assert ei.value.field == "PingMode"
    assert ei.value.offset == FILE_HEADER_BYTES + 436


@pytest.mark.parametrize(("overrides", "beams", "needle"), [
    ({"PingMode": 3}, 96, "ARIS 1200 (TheSystemType=2), telephoto lens (LargeLens=1), 96 beams"),
    ({"TheSystemType": 1}, 48, "ARIS 3000"),
    ({"TheSystemType": 1, "PingMode": 6}, 64, "telephoto lens"),
    ({"TheSystemType": 7}, 48, "unknown system type 7"),
])
def test_missing_lens_table(tmp_path: Path, overrides: dict[str, int], beams: int,
                            needle: str) -> None:
    """No table: the file opens, info() reports the header, decoding a frame raises."""
    p = tmp_path / "s.aris"
    make_aris(p, [overrides, overrides], beams=beams)
    with ArisFile(p) as a:
        assert len(a) == 2 and a.lens_table is None
        info = a.info()
        assert info["format"] == "aris" and info["frames"] == 2
        assert info["n_beams"] == beams and info["n_ranges"] == 8
        assert info["range_min_m"] == pytest.approx(2000e-6 * 1500 / 2)
        assert info["lens_table"] is None
        assert "no ARIS beam-angle table" in info["lens_table_missing"]
        assert needle in info["lens_table_missing"]
        json.dumps(info)
        with pytest.raises(SonarFormatError, match="no ARIS beam-angle table") as ei:
            a[0]
        assert needle in str(ei.value)
        assert ei.value.offset == FILE_HEADER_BYTES + 480


def test_cli_info_without_lens_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sonoptic.cli import main

    p = tmp_path / "s.aris"
    make_aris(p, [{"TheSystemType": 1}], beams=48)
    assert main(["info", str(p)]) == 0
    out = capsys.readouterr().out
    assert "frames" in out and "n_beams" in out and "n_ranges" in out
    assert "lens_table_missing" in out and "ARIS 3000" in out


_SHIPPED = sorted(_LENS_TABLES.items())
_PING_MODE_FOR = {48: 1, 96: 3, 64: 6, 128: 9}


def test_every_table_file_is_keyed() -> None:
    files = {f.stem for f in (Path(aris_module.__file__).parent / "data").glob("aris_beams_*.csv")}
    assert files == set(_LENS_TABLES.values())
    assert len(files) == 6


@pytest.mark.parametrize(("key", "name"), _SHIPPED, ids=[f"{k}" for k, _ in _SHIPPED])
def test_shipped_table_loads_and_is_selected(tmp_path: Path, key: tuple[int, int, int],
                                             name: str) -> None:
    system, lens, beams = key
    t = beam_table(system, lens, beams)
    assert t.name == name and t.n_beams == beams
    for arr in (t.center_deg, t.left_deg, t.right_deg):
        assert np.all(np.diff(arr) > 0)
    assert np.all(t.beam_widths_rad > 0)
    assert np.all(np.abs(t.center_deg) < 16)
    # beam 0 most negative; roughly symmetric fan
    assert t.center_deg[0] < 0 < t.center_deg[-1]
    assert abs(t.center_deg[0] + t.center_deg[-1]) < 0.2  # the SDK tables are not exactly symmetric
    p = tmp_path / "s.aris"
    make_aris(p, [{"TheSystemType": system, "LargeLens": lens,
                   "PingMode": _PING_MODE_FOR[beams]}], beams=beams)
    with ArisFile(p) as a:
        assert a.lens_table is not None and a.lens_table.name == name
        f = a[0]
        assert f.metadata["lens_table"] == name
        assert f.intensity.shape == (8, beams)
        np.testing.assert_array_equal(f.bearings_rad, -np.radians(t.center_deg))
        assert a.info()["lens_table"] == name


@pytest.mark.parametrize(("name", "row"), [
    ("aris_beams_1800_1200_standard_48", (0, -13.5735, -13.7893, -13.3577)),
    ("aris_beams_1800_standard_96", (95, 13.8759, 13.7673, 13.9831)),
    ("aris_beams_1800_telephoto_96", (0, -7.419, -7.493, -7.345)),
    ("aris_beams_3000_standard_64", (63, 14.8872, 14.6569, 15.1175)),
    ("aris_beams_3000_standard_128", (127, 15.0156, 14.9003, 15.1306)),
])
def test_table_spot_values(name: str, row: tuple[int, float, float, float]) -> None:
    """Spot checks against the SDK's beam-width-metrics headers (commit 8c7bb21)."""
    key = next(k for k, v in _LENS_TABLES.items() if v == name)
    t = beam_table(*key)
    b = row[0]
    assert (t.center_deg[b], t.left_deg[b], t.right_deg[b]) == row[1:]


def test_standard_48_is_used_for_1200_and_1800(tmp_path: Path) -> None:
    assert beam_table(0, 0, 48) is beam_table(2, 0, 48)
    assert beam_table(0, 0, 48).name == "aris_beams_1800_1200_standard_48"
    with pytest.raises(KeyError, match="ARIS 1200"):
        beam_table(2, 0, 96)


def test_aris_1800_telephoto_48_uses_table(tmp_path: Path) -> None:
    p = tmp_path / "s.aris"
    make_aris(p, [{"TheSystemType": 0, "FrequencyHiLow": 0}])
    with ArisFile(p) as a:
        f = a[0]
        assert f.metadata["lens_table"] == "aris_beams_telephoto_48"
        assert f.frequency_hz == 1.1e6


def test_nominal_frequency_table() -> None:
    assert nominal_frequency_hz(2, 1) == 1.2e6
    assert nominal_frequency_hz(2, 0) == 0.7e6
    assert nominal_frequency_hz(1, 1) == 3.0e6
    assert nominal_frequency_hz(7, 1) is None


def test_bad_file_signature(tmp_path: Path) -> None:
    p = tmp_path / "s.aris"
    make_aris(p, [{}])
    raw = bytearray(p.read_bytes())
    raw[0:4] = b"RIFF"
    p.write_bytes(raw)
    with pytest.raises(SonarFormatError, match="0x05464444") as ei:
        ArisFile(p)
    assert ei.value.field == "Version" and ei.value.offset == 0


def test_bad_frame_signature_later_frame(tmp_path: Path) -> None:
    p = tmp_path / "s.aris"
    make_aris(p, [{}, {}, {"Version": 0x12345678}])
    with ArisFile(p) as a:
        assert len(a) == 3
        a[1]
        with pytest.raises(SonarFormatError, match="frame 2.*0x12345678") as ei:
            a[2]
        assert ei.value.offset == a.frame_offset(2) + 12


def test_geometry_change_between_frames(tmp_path: Path) -> None:
    p = tmp_path / "s.aris"
    make_aris(p, [{}, {"SamplesPerBeam": 8, "PingMode": 6, "_beams": 48}])
    with ArisFile(p) as a:
        with pytest.raises(SonarFormatError, match="differs from frame 0"):
            a[1]


@pytest.mark.parametrize(("overrides", "field"), [
    ({"ReorderedSamples": 0}, "ReorderedSamples"),
    ({"SoundSpeed": float("nan")}, "SoundSpeed"),
    ({"SoundSpeed": 0.0}, "SoundSpeed"),
    ({"SamplePeriod": 0}, "SamplePeriod"),
])
def test_bad_frame_fields(tmp_path: Path, overrides: dict[str, Any], field: str) -> None:
    p = tmp_path / "s.aris"
    make_aris(p, [overrides])
    with ArisFile(p) as a:
        with pytest.raises(SonarFormatError) as ei:
            a[0]
        assert ei.value.field == field


def test_zero_samples_per_beam(tmp_path: Path) -> None:
    p = tmp_path / "s.aris"
    p.write_bytes(file_header() + frame_header(SamplesPerBeam=0))
    with pytest.raises(SonarFormatError, match="SamplesPerBeam must be >= 1"):
        ArisFile(p)


def test_short_and_empty_files(tmp_path: Path) -> None:
    p = tmp_path / "short.aris"
    p.write_bytes(file_header()[:100])
    with pytest.raises(SonarFormatError, match="shorter than the 1024-byte"):
        ArisFile(p)
    p.write_bytes(file_header())
    with ArisFile(p) as a:
        assert len(a) == 0
        assert a.info()["frames"] == 0
    p.write_bytes(file_header() + frame_header()[:500])
    with pytest.warns(UserWarning, match="inside the first frame header"):
        a = ArisFile(p)
    assert len(a) == 0
    a.close()


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        ArisFile(tmp_path / "nope.aris")


def test_reverse_flag_mirrors_bearings(tmp_path: Path) -> None:
    p = tmp_path / "s.aris"
    make_aris(p, [{}], reverse=1)
    with pytest.warns(UserWarning, match="Reverse=1"):
        a = ArisFile(p)
    with a:
        f = a[0]
        assert np.all(np.diff(f.bearings_rad) > 0)
        np.testing.assert_array_equal(f.bearings_rad, np.radians(beam_table(2, 1, 48).center_deg))


def test_closed_file(tmp_path: Path) -> None:
    p = tmp_path / "s.aris"
    make_aris(p, [{}])
    a = ArisFile(p)
    a.close()
    a.close()  # idempotent
    with pytest.raises(ValueError, match="closed"):
        a[0]


def test_intensity_is_writable_copy(tmp_path: Path) -> None:
    p = tmp_path / "s.aris"
    arrays = make_aris(p, [{}])
    with ArisFile(p) as a:
        f = a[0]
        f.intensity[0, 0] ^= 0xFF
        assert a[0].intensity[0, 0] == arrays[0][0, 0]
    assert math.isclose(f.ranges_m[1] - f.ranges_m[0], 10e-6 * 1500 / 2)


# ---------------------------------------------------------------------------- corrupt vs truncated


def test_huge_samples_per_beam_is_an_error(tmp_path: Path, aris_dir: Path) -> None:
    raw = bytearray((aris_dir / "sample.aris").read_bytes())
    struct.pack_into("<I", raw, FILE_HEADER_BYTES + 468, 0xFFFFFFFF)
    p = tmp_path / "huge.aris"
    p.write_bytes(raw)
    with pytest.raises(SonarFormatError, match="SamplesPerBeam 4294967295") as ei:
        ArisFile(p)
    assert ei.value.field == "SamplesPerBeam"
    assert ei.value.offset == FILE_HEADER_BYTES + 468


def test_synthetic_huge_samples_per_beam(tmp_path: Path) -> None:
    p = tmp_path / "s.aris"
    p.write_bytes(file_header() + frame_header(SamplesPerBeam=5000) + bytes(100))
    with pytest.raises(SonarFormatError, match="plausible 4096") as ei:
        ArisFile(p)
    assert ei.value.field == "SamplesPerBeam"


@pytest.mark.parametrize(("offset", "value", "field"), [
    (468, 2001, "SamplesPerBeam"),   # disagrees with SamplesPerChannel = 2000
    (436, 9, "PingMode"),            # 128 beams, file header says 48
])
def test_geometry_disagreeing_with_file_header_hints(tmp_path: Path, aris_dir: Path,
                                                     offset: int, value: int,
                                                     field: str) -> None:
    raw = bytearray((aris_dir / "sample.aris").read_bytes()[: FILE_HEADER_BYTES + 50_000])
    struct.pack_into("<I", raw, FILE_HEADER_BYTES + offset, value)
    p = tmp_path / "bad.aris"
    p.write_bytes(raw)
    with pytest.raises(SonarFormatError, match="no complete frame") as ei:
        ArisFile(p)
    assert ei.value.field == field
    assert ei.value.offset == FILE_HEADER_BYTES + offset


def test_plausible_cut_first_frame_is_truncation(tmp_path: Path, aris_dir: Path) -> None:
    raw = (aris_dir / "sample.aris").read_bytes()[: FILE_HEADER_BYTES + 50_000]
    p = tmp_path / "cut.aris"
    p.write_bytes(raw)
    with pytest.warns(TruncatedFileWarning, match="0 complete frames remain"):
        a = ArisFile(p)
    with a:
        assert len(a) == 0 and a.truncated_bytes == 50_000


def test_short_tail_after_complete_frame_is_truncation(tmp_path: Path) -> None:
    """With a complete frame, even an odd-looking tail is only a truncation."""
    p = tmp_path / "s.aris"
    make_aris(p, [{}])
    p.write_bytes(p.read_bytes() + frame_header(SamplesPerBeam=0xFFFF)[:600])
    with pytest.warns(TruncatedFileWarning):
        a = ArisFile(p)
    with a:
        assert len(a) == 1
        a[0]
