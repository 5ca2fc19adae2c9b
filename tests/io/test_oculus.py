"""Tests of the Oculus reader: the real three-ping file against expected.json, plus
synthetic packets for the stride logic (gain prefix, 16/24/32-bit data) and V2."""

from __future__ import annotations

import hashlib
import json
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sonoptic.errors import SonarFormatError, TruncatedFileWarning
from sonoptic.io.base import SonarSource
from sonoptic.io.oculus import OculusFile, decode_simple_ping, open_oculus

# ---------------------------------------------------------------------------- builders


def message(msg_id: int, payload: bytes, *, version: int = 0, src: int = 7,
            oculus_id: int = 0x4F53) -> bytes:
    """One Oculus message: 16-byte header + payload."""
    return struct.pack("<HHHHHIH", oculus_id, src, 0, msg_id, version, len(payload), 0) + payload


def build_ping(
    image: np.ndarray,
    *,
    version: int = 0,
    flags: int = 0x19,
    data_size: int | None = None,
    gains: np.ndarray | None = None,
    bearings_centideg: np.ndarray | None = None,
    resolution: float = 0.01,
    ping_id: int = 1,
    image_gap: int = 10,
    image_size: int | None = None,
    image_offset: int | None = None,
    heading: float = 12.5,
    raw_body: bytes | None = None,
) -> bytes:
    """A SimplePingResult message (V1 if version 0, V2 if version 2) holding ``image``.

    ``image`` has shape (n_ranges, n_beams) and dtype uint8/uint16/uint32 (value size
    from the dtype unless ``data_size`` is given); ``gains`` (float32 per row) adds the
    4-byte row prefix and sets flag bit 2. ``raw_body`` replaces the image bytes.
    """
    n_ranges, n_beams = image.shape
    itemsize = image.dtype.itemsize
    if data_size is None:
        data_size = {1: 0, 2: 1, 4: 3}[itemsize]
    if gains is not None:
        flags |= 0b100
    if bearings_centideg is None:
        bearings_centideg = np.linspace(-3000, 3000, n_beams).round().astype(np.int16)
    body = image.astype(image.dtype.newbyteorder("<")).tobytes()
    if gains is not None:
        rows = image.astype(image.dtype.newbyteorder("<")).reshape(n_ranges, -1).view(np.uint8)
        g = np.asarray(gains, dtype="<f4").reshape(n_ranges, 1).view(np.uint8)
        body = np.hstack([g, rows.reshape(n_ranges, -1)]).tobytes()
    if raw_body is not None:
        body = raw_body
    fire = struct.pack("<BBBBBdddd", 2, 0, 0, 127, flags, 2.0, 50.0, 1500.0, 35.0)
    if version == 0:
        fixed = 122
    else:
        fixed = 202
        fire += struct.pack("<I2II5I", 0, 0, 0, 0, 0, 0, 0, 0, 0)
    offset = fixed + 2 * n_beams + image_gap if image_offset is None else image_offset
    size = len(body) if image_size is None else image_size
    total = max(offset + len(body), fixed + 2 * n_beams)
    if version == 0:
        ping = struct.pack("<IIddddIBdHHIII", ping_id, 0, 1.2e6, 10.0, 1.0, 1500.0, 1234,
                           data_size, resolution, n_ranges, n_beams, offset, size, total)
    else:
        ping = struct.pack("<IIddddddddBdHH4IIII", ping_id, 0, 1.2e6, 10.0, 1.0, heading,
                           -1.5, 2.25, 1500.0, 98.765, data_size, resolution, n_ranges,
                           n_beams, 0, 0, 0, 0, offset, size, total)
    fixed_part = fire + ping
    assert len(fixed_part) + 16 == fixed
    buf = bytearray(total - 16)
    buf[: len(fixed_part)] = fixed_part
    tbl = np.asarray(bearings_centideg, dtype="<i2").tobytes()
    buf[fixed - 16: fixed - 16 + len(tbl)] = tbl
    if offset + len(body) <= total:
        buf[offset - 16: offset - 16 + len(body)] = body
    return message(0x23, bytes(buf), version=version)


# ---------------------------------------------------------------------------- real data


@pytest.fixture(scope="module")
def oculus_dir(shared_data: Path) -> Path:
    return shared_data / "sonar" / "oculus"


@pytest.fixture(scope="module")
def expected(oculus_dir: Path) -> dict[str, Any]:
    return json.loads((oculus_dir / "expected.json").read_text())


@pytest.fixture(scope="module")
def pings(oculus_dir: Path):
    with open_oculus(oculus_dir / "three_pings_8bit.raw") as o:
        yield o


def test_file_identity(oculus_dir: Path, expected: dict[str, Any]) -> None:
    data = (oculus_dir / "three_pings_8bit.raw").read_bytes()
    assert len(data) == expected["file_bytes"]
    assert hashlib.sha256(data).hexdigest() == expected["file_sha256"]


def test_index(pings: OculusFile, expected: dict[str, Any]) -> None:
    assert isinstance(pings, SonarSource)
    assert pings.format == "oculus"
    assert len(pings) == len(expected["pings"]) == 3
    assert [m.offset for m in pings.pings] == [p["byte_offset"] for p in expected["pings"]]
    assert [m.length for m in pings.pings] == [p["byte_length"] for p in expected["pings"]]
    assert pings.truncated_bytes == 0
    info = pings.info()
    assert info["messages"] == 3 and info["ping_messages"] == 3
    assert info["skipped_messages"] == {}
    json.dumps(info)


SCALAR_KEYS = (
    "byte_offset", "byte_length", "msg_version", "src_device_id", "dst_device_id",
    "payload_size", "ping_id", "status", "master_mode", "ping_rate", "gamma_correction",
    "flags", "flags_decoded", "range_demand", "gain_percent", "speed_of_sound_demand_m_s",
    "salinity_ppt", "frequency_hz", "speed_of_sound_m_s", "temperature_field",
    "pressure_field", "ping_start_time", "data_size_code", "range_resolution_m", "n_ranges",
    "n_beams", "image_offset", "image_size", "message_size", "bearings_centideg",
)


@pytest.mark.parametrize("i", range(3))
def test_ping_matches_expected(pings: OculusFile, expected: dict[str, Any], i: int) -> None:
    pe = expected["pings"][i]
    f = pings[i]
    md = f.metadata
    assert md["ping_index"] == pe["ping_index"]
    assert f"0x{md['msg_id']:02X}" == pe["msg_id"]
    assert f"0x{md['flags']:02X}" == pe["flags_hex"]
    for key in SCALAR_KEYS:
        assert md[key] == pe[key], key
    assert md["max_range_m"] == pytest.approx(pe["max_range_m"], rel=1e-14)
    assert f.frequency_hz == pe["frequency_hz"]
    assert f.sound_speed_mps == pe["speed_of_sound_m_s"]
    # bearings: the packet's table, in packet order, 0.01 deg units
    np.testing.assert_allclose(np.degrees(f.bearings_rad), pe["bearings_deg"], rtol=0,
                               atol=1e-12)
    assert np.all(np.diff(f.bearings_rad) > 0)
    # ranges: bin i centre = (i + 0.5) * resolution, within one line of either convention
    res = pe["range_resolution_m"]
    i_r = np.arange(pe["n_ranges"])
    np.testing.assert_allclose(f.ranges_m, (i_r + 0.5) * res, rtol=1e-14)
    assert np.all((f.ranges_m >= i_r * res) & (f.ranges_m <= (i_r + 1) * res))
    assert f.ranges_m[-1] < pe["max_range_m"]
    # image
    im = pe["image"]
    assert list(f.intensity.shape) == im["shape"]
    assert f.intensity.dtype == np.dtype(im["dtype"])
    assert hashlib.sha256(np.ascontiguousarray(f.intensity).tobytes()).hexdigest() == im["sha256"]
    assert int(f.intensity.min()) == im["min"]
    assert int(f.intensity.max()) == im["max"]
    assert float(f.intensity.astype(np.float64).mean()) == pytest.approx(im["mean"], rel=1e-15)
    assert "row_gains" not in md
    json.dumps(md)


def test_bearings_not_uniform(pings: OculusFile) -> None:
    d = np.diff(pings[0].metadata["bearings_centideg"])
    assert d.max() >= 26 and d.min() <= 23
    uniform = np.linspace(-30, 30, 256)
    assert np.abs(np.degrees(pings[0].bearings_rad) - uniform).max() > 0.5


def test_image_is_direct_slice(pings: OculusFile, oculus_dir: Path) -> None:
    raw = (oculus_dir / "three_pings_8bit.raw").read_bytes()
    start = 182016 + 2048
    direct = np.frombuffer(raw, np.uint8, 703 * 256, start).reshape(703, 256)
    np.testing.assert_array_equal(pings[1].intensity, direct)


def test_truncated_real_file(tmp_path: Path, oculus_dir: Path, pings: OculusFile) -> None:
    raw = (oculus_dir / "three_pings_8bit.raw").read_bytes()
    p = tmp_path / "cut.raw"
    p.write_bytes(raw[: 2 * 182016 + 5000])
    with pytest.warns(UserWarning, match="incomplete tail message is excluded"):
        o = OculusFile(p)
    with o:
        assert len(o) == 2
        assert o.truncated_bytes == 5000
        assert o[1].equals(pings[1])


# ---------------------------------------------------------------------------- synthetic


def _write(tmp_path: Path, *msgs: bytes) -> Path:
    p = tmp_path / "syn.raw"
    p.write_bytes(b"".join(msgs))
    return p


def test_synthetic_8bit(tmp_path: Path) -> None:
    img = np.arange(5 * 4, dtype=np.uint8).reshape(5, 4)
    p = _write(tmp_path, build_ping(img, bearings_centideg=np.array([-100, -20, 30, 150])))
    with OculusFile(p) as o:
        f = o[0]
        np.testing.assert_array_equal(f.intensity, img)
        assert f.intensity.dtype == np.uint8
        np.testing.assert_allclose(np.degrees(f.bearings_rad), [-1.0, -0.2, 0.3, 1.5])
        np.testing.assert_allclose(f.ranges_m, (np.arange(5) + 0.5) * 0.01)
        assert f.timestamp_ns == 0 and f.metadata["ping_start_time"] == 1234


def test_synthetic_gain_prefix(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, (6, 7), dtype=np.uint8)
    gains = np.array([1.0, 1.5, 2.0, 2.5, 3.0, 3.5], dtype=np.float32)
    msg = build_ping(img, gains=gains)
    p = _write(tmp_path, msg)
    with OculusFile(p) as o:
        f = o[0]
        np.testing.assert_array_equal(f.intensity, img)  # raw, gains not applied
        assert f.metadata["row_gains"] == gains.tolist()
        assert f.metadata["flags_decoded"]["send_gain"] is True
        assert f.metadata["image_size"] == 6 * (7 + 4)


@pytest.mark.parametrize("with_gain", [False, True])
def test_synthetic_16bit(tmp_path: Path, with_gain: bool) -> None:
    rng = np.random.default_rng(2)
    img = rng.integers(0, 65536, (9, 5), dtype=np.uint16)
    img[0, 0] = 0xABCD  # distinguishes byte orders
    gains = np.linspace(0.5, 4.5, 9).astype(np.float32) if with_gain else None
    p = _write(tmp_path, build_ping(img, flags=0x19 | 0b10, gains=gains))
    with OculusFile(p) as o:
        f = o[0]
        assert f.intensity.dtype == np.uint16
        np.testing.assert_array_equal(f.intensity, img)
        assert f.metadata["flags_decoded"]["data_16bit"] is True
        assert f.metadata["image_size"] == 9 * (5 * 2 + (4 if with_gain else 0))
        if with_gain:
            np.testing.assert_array_equal(f.metadata["row_gains"], gains)
        else:
            assert "row_gains" not in f.metadata


def test_synthetic_32bit_and_24bit() -> None:
    img = np.array([[1, 0x01020304], [0xFFFFFFFF, 7]], dtype=np.uint32)
    out, fields = decode_simple_ping(build_ping(img))
    assert out.dtype == np.uint32 and fields["data_size_code"] == 3
    np.testing.assert_array_equal(out, img)
    img24 = np.array([[0x010203, 5, 0xFFFFFF]], dtype=np.uint32)
    body = b"".join(int(v).to_bytes(3, "little") for v in img24.ravel())
    msg = build_ping(np.zeros((1, 3), np.uint8), data_size=2, raw_body=body)
    out, fields = decode_simple_ping(msg)
    assert out.dtype == np.uint32 and fields["data_size_code"] == 2
    np.testing.assert_array_equal(out, img24)


def test_stride_mismatch_is_reported() -> None:
    img = np.zeros((4, 3), np.uint8)
    # 16-bit flag and dataSize 1 claim 2 bytes per value but the image has 1
    msg = build_ping(img, flags=0x1B, data_size=1, image_size=12)
    with pytest.raises(SonarFormatError, match=r"imageSize 12 != nRanges 4 x stride 6") as ei:
        decode_simple_ping(msg)
    assert ei.value.field == "imageSize"


def test_v2_packet(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (4, 6), dtype=np.uint8)
    gains = np.arange(4, dtype=np.float32)
    p = _write(tmp_path, build_ping(img, version=2, gains=gains, ping_id=77, heading=-45.0))
    with OculusFile(p) as o:
        f = o[0]
        np.testing.assert_array_equal(f.intensity, img)
        md = f.metadata
        assert md["msg_version"] == 2 and md["ping_id"] == 77
        assert md["heading_deg"] == -45.0 and md["pitch_deg"] == -1.5 and md["roll_deg"] == 2.25
        assert md["ping_start_time"] == 98.765
        assert md["row_gains"] == gains.tolist()
        assert f.sound_speed_mps == 1500.0 and f.frequency_hz == 1.2e6


def test_unsupported_version(tmp_path: Path) -> None:
    msg = bytearray(build_ping(np.zeros((2, 2), np.uint8)))
    struct.pack_into("<H", msg, 8, 1)
    with pytest.raises(SonarFormatError, match="unsupported SimplePingResult version 1") as ei:
        OculusFile(_write(tmp_path, bytes(msg)))
    assert ei.value.field == "msgVersion"
    with pytest.raises(SonarFormatError, match="unsupported"):
        decode_simple_ping(bytes(msg))


def test_non_ping_messages_skipped(tmp_path: Path) -> None:
    img = np.ones((3, 2), np.uint8)
    p = _write(tmp_path, message(0x80, b"log text"), build_ping(img, ping_id=1),
               message(0x15, b"\x00" * 37), message(0x80, b""), build_ping(img * 2, ping_id=2))
    with OculusFile(p) as o:
        assert len(o) == 2
        assert len(o.messages) == 5
        assert o.skipped == {0x80: 2, 0x15: 1}
        assert o.info()["skipped_messages"] == {"0x15": 1, "0x80": 2}
        assert o[1].metadata["ping_id"] == 2
        assert o[1].intensity.max() == 2
        assert o.read_message(0)[16:] == b"log text"


def test_empty_file(tmp_path: Path) -> None:
    with OculusFile(_write(tmp_path)) as o:
        assert len(o) == 0 and o.info()["frames"] == 0


def test_bad_oculus_id(tmp_path: Path) -> None:
    img = np.ones((3, 2), np.uint8)
    bad = message(0x23, b"\x00" * 10, oculus_id=0x1234)
    with pytest.raises(SonarFormatError, match="0x1234") as ei:
        OculusFile(_write(tmp_path, build_ping(img), bad))
    assert ei.value.field == "oculusId"
    assert ei.value.offset == len(build_ping(img))


def test_truncated_in_header(tmp_path: Path) -> None:
    img = np.ones((3, 2), np.uint8)
    with pytest.warns(UserWarning, match="inside a message header"):
        o = OculusFile(_write(tmp_path, build_ping(img), build_ping(img)[:9]))
    assert len(o) == 1 and o.truncated_bytes == 9
    o.close()


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"image_size": 7}, "imageSize"),
    ({"data_size": 9}, "dataSize"),
    ({"resolution": 0.0}, "rangeResolution"),
    ({"resolution": float("nan")}, "rangeResolution"),
    ({"bearings_centideg": np.array([0, 10, 10])}, "bearings"),
    ({"bearings_centideg": np.array([0, 10, 5])}, "bearings"),
    ({"bearings_centideg": np.array([-18000, 0, 10])}, "bearings"),
])
def test_bad_ping_fields(kwargs: dict[str, Any], field: str) -> None:
    msg = build_ping(np.zeros((2, 3), np.uint8), **kwargs)
    with pytest.raises(SonarFormatError) as ei:
        decode_simple_ping(msg)
    assert ei.value.field == field


@pytest.mark.parametrize("image_offset", [0, 100, 127, 5000, 2**32 - 1])
def test_image_offset_out_of_message(image_offset: int) -> None:
    msg = bytearray(build_ping(np.zeros((2, 3), np.uint8)))
    struct.pack_into("<I", msg, 110, image_offset)
    with pytest.raises(SonarFormatError, match=f"imageOffset {image_offset}") as ei:
        decode_simple_ping(bytes(msg))
    assert ei.value.field == "imageOffset"
    assert ei.value.offset == 110


def test_decreasing_bearings_allowed() -> None:
    msg = build_ping(np.zeros((2, 3), np.uint8), bearings_centideg=np.array([50, 0, -50]))
    _, fields = decode_simple_ping(msg)
    assert fields["bearings_centideg"] == [50, 0, -50]


def test_too_many_beams_for_message() -> None:
    msg = bytearray(build_ping(np.zeros((2, 3), np.uint8)))
    struct.pack_into("<H", msg, 108, 5000)  # nBeams
    with pytest.raises(SonarFormatError, match="bearing table") as ei:
        decode_simple_ping(bytes(msg))
    assert ei.value.field == "nBeams"


def test_short_ping_payload() -> None:
    msg = message(0x23, b"\x00" * 50)
    with pytest.raises(SonarFormatError, match="at least 122 bytes"):
        decode_simple_ping(msg)


def test_closed_file(tmp_path: Path) -> None:
    o = OculusFile(_write(tmp_path, build_ping(np.ones((2, 2), np.uint8))))
    o.close()
    with pytest.raises(ValueError, match="closed"):
        o[0]


# ---------------------------------------------------------------------------- corrupt vs truncated


def test_garbage_with_oculus_id_is_an_error(tmp_path: Path) -> None:
    """'SO' then garbage: payloadSize 0x78787878 > file, no complete message -> error."""
    p = tmp_path / "so.txt"
    p.write_bytes(b"SO" + b"x" * 24)
    with pytest.raises(SonarFormatError, match="payloadSize 2021161080") as ei:
        OculusFile(p)
    assert ei.value.field == "payloadSize" and ei.value.offset == 10


@pytest.mark.parametrize("cut", [17, 121, 122, 300, 182015])
def test_cut_first_ping_is_truncation(tmp_path: Path, oculus_dir: Path, cut: int) -> None:
    raw = (oculus_dir / "three_pings_8bit.raw").read_bytes()
    p = tmp_path / "cut.raw"
    p.write_bytes(raw[:cut])
    with pytest.warns(TruncatedFileWarning, match="0 complete messages remain"):
        o = OculusFile(p)
    with o:
        assert len(o) == 0 and o.truncated_bytes == cut


@pytest.mark.parametrize(("payload", "needle"), [
    (182000 + 1_000_000, "disagree with 16 \\+ payloadSize"),
    (182000 | 1 << 30, "plausible 67108864"),
    (50, "less than the 106 bytes"),
])
def test_implausible_first_payload_is_an_error(tmp_path: Path, oculus_dir: Path,
                                               payload: int, needle: str) -> None:
    raw = bytearray((oculus_dir / "three_pings_8bit.raw").read_bytes()[:300])
    struct.pack_into("<I", raw, 10, payload)
    p = tmp_path / "bad.raw"
    p.write_bytes(raw if payload > 300 else raw[:40])
    with pytest.raises(SonarFormatError, match=needle) as ei:
        OculusFile(p)
    assert ei.value.field == "payloadSize" and ei.value.offset == 10


def test_v2_cut_first_ping_is_truncation(tmp_path: Path) -> None:
    msg = build_ping(np.ones((4, 3), np.uint8), version=2)
    p = _write(tmp_path, msg[:-1])
    with pytest.warns(TruncatedFileWarning):
        o = OculusFile(p)
    with o:
        assert len(o) == 0


def test_non_ping_garbage_tail_after_complete_message(tmp_path: Path) -> None:
    """With one complete message a huge claim later is only a truncated tail."""
    ping = build_ping(np.ones((2, 2), np.uint8))
    p = _write(tmp_path, ping, struct.pack("<HHHHHIH", 0x4F53, 0, 0, 0x80, 0, 2**31, 0))
    with pytest.warns(TruncatedFileWarning):
        o = OculusFile(p)
    with o:
        assert len(o) == 1
