"""Robustness of the ARIS and Oculus readers against truncated and corrupted files.

Every damaged copy must either raise :class:`SonarFormatError` or give a clean result:
fewer frames (truncation), and frames that decode or raise SonarFormatError. Nothing
else (IndexError, struct.error, numpy ValueError, ...) may escape. A corrupted header
must not pass for an empty (zero-frame) truncated file: where the damaged copy still
holds whole records, ``n == 0`` is a failure.
"""

from __future__ import annotations

import struct
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sonoptic.errors import SonarFormatError
from sonoptic.io.aris import FILE_HEADER_BYTES, FRAME_HEADER_BYTES, ArisFile
from sonoptic.io.base import SonarSource
from sonoptic.io.oculus import OculusFile, decode_simple_ping
from sonoptic.sonar.frame import SonarFrame

ARIS_FRAME = FRAME_HEADER_BYTES + 48 * 2000  # 97024
OCULUS_MSG = 182016


@pytest.fixture(scope="module")
def aris_bytes(shared_data: Path) -> bytes:
    return (shared_data / "sonar" / "aris" / "sample.aris").read_bytes()


@pytest.fixture(scope="module")
def oculus_bytes(shared_data: Path) -> bytes:
    return (shared_data / "sonar" / "oculus" / "three_pings_8bit.raw").read_bytes()


@pytest.fixture(scope="module")
def aris_frames(shared_data: Path) -> list[SonarFrame]:
    with ArisFile(shared_data / "sonar" / "aris" / "sample.aris") as a:
        return list(a)


@pytest.fixture(scope="module")
def oculus_frames(shared_data: Path) -> list[SonarFrame]:
    with OculusFile(shared_data / "sonar" / "oculus" / "three_pings_8bit.raw") as o:
        return list(o)


def exercise(opener: Callable[[Path], SonarSource], path: Path) -> tuple[int, list[object]]:
    """Open, inspect and decode every frame; only SonarFormatError may escape.

    Returns ``(len, results)`` where each result is a frame or the SonarFormatError it
    raised; ``(-1, [])`` if opening raised SonarFormatError.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        try:
            src = opener(path)
        except SonarFormatError:
            return -1, []
    results: list[object] = []
    with src:
        n = len(src)
        for i in range(n):
            try:
                f = src[i]
            except SonarFormatError as exc:
                results.append(exc)
                continue
            assert isinstance(f, SonarFrame)
            assert f.intensity.shape == (len(f.ranges_m), len(f.bearings_rad))
            results.append(f)
        try:
            src.info()
        except SonarFormatError:
            pass
    return n, results


def _aris_cuts(rng: np.random.Generator, size: int) -> list[int]:
    fixed = [0, 1, 3, 4, 100, 1023, 1024, 1025, 1024 + 12, 1024 + 16, 1024 + 437, 1024 + 500,
             2047, 2048, 2049, 50_000, ARIS_FRAME + 1023, ARIS_FRAME + 1024,
             ARIS_FRAME + 1025, 1024 + 2 * ARIS_FRAME - 1, 1024 + 2 * ARIS_FRAME,
             1024 + 2 * ARIS_FRAME + 1, 1024 + 2 * ARIS_FRAME + 600, size - 1]
    return fixed + sorted(rng.integers(0, size, 30).tolist())


def test_aris_truncated_everywhere(tmp_path: Path, aris_bytes: bytes,
                                   aris_frames: list[SonarFrame]) -> None:
    rng = np.random.default_rng(20240601)
    p = tmp_path / "cut.aris"
    for cut in _aris_cuts(rng, len(aris_bytes)):
        p.write_bytes(aris_bytes[:cut])
        n, results = exercise(ArisFile, p)
        if cut < FILE_HEADER_BYTES:
            assert n == -1, cut
            continue
        complete = max(0, (cut - FILE_HEADER_BYTES) // ARIS_FRAME)
        assert n == complete, cut
        for i, f in enumerate(results):
            assert isinstance(f, SonarFrame) and f.equals(aris_frames[i]), (cut, i)


def test_aris_truncation_warns(tmp_path: Path, aris_bytes: bytes) -> None:
    p = tmp_path / "cut.aris"
    p.write_bytes(aris_bytes[: 1024 + 3 * ARIS_FRAME + 10])
    with pytest.warns(UserWarning, match="excluded, 3 complete frames remain"):
        ArisFile(p).close()


def test_oculus_truncated_everywhere(tmp_path: Path, oculus_bytes: bytes,
                                     oculus_frames: list[SonarFrame]) -> None:
    rng = np.random.default_rng(7)
    size = len(oculus_bytes)
    cuts = [0, 1, 2, 15, 16, 17, 121, 122, 300, 2047, 2048, 2049, OCULUS_MSG - 1, OCULUS_MSG,
            OCULUS_MSG + 1, OCULUS_MSG + 15, OCULUS_MSG + 16, OCULUS_MSG + 130,
            2 * OCULUS_MSG + 2048, size - 1]
    cuts += sorted(rng.integers(0, size, 30).tolist())
    p = tmp_path / "cut.raw"
    for cut in cuts:
        p.write_bytes(oculus_bytes[:cut])
        n, results = exercise(OculusFile, p)
        assert n == cut // OCULUS_MSG, cut
        for i, f in enumerate(results):
            assert isinstance(f, SonarFrame) and f.equals(oculus_frames[i]), (cut, i)


# Positions worth corrupting: headers and the first bytes of payloads.
def _aris_positions() -> st.SearchStrategy[int]:
    header = st.integers(0, FILE_HEADER_BYTES - 1)
    frame_head = st.builds(lambda k, o: FILE_HEADER_BYTES + k * ARIS_FRAME + o,
                           st.integers(0, 5), st.integers(0, FRAME_HEADER_BYTES - 1))
    used = st.builds(lambda k, o: FILE_HEADER_BYTES + k * ARIS_FRAME + o, st.integers(0, 5),
                     st.sampled_from([0, 4, 12, 13, 14, 15, 436, 452, 464, 465, 466, 467, 468,
                                      469, 470, 471, 476, 479, 480, 484, 516]))
    anywhere = st.integers(0, FILE_HEADER_BYTES + 6 * ARIS_FRAME - 1)
    return st.one_of(header, frame_head, used, anywhere)


def _oculus_positions() -> st.SearchStrategy[int]:
    fixed = st.builds(lambda k, o: k * OCULUS_MSG + o, st.integers(0, 2), st.integers(0, 121))
    table = st.builds(lambda k, o: k * OCULUS_MSG + o, st.integers(0, 2),
                      st.integers(122, 122 + 512 - 1))
    anywhere = st.integers(0, 3 * OCULUS_MSG - 1)
    return st.one_of(fixed, fixed, table, anywhere)


def _flip(data: bytes, edits: list[tuple[int, int]]) -> bytes:
    buf = bytearray(data)
    for pos, xor in edits:
        buf[pos % len(buf)] ^= xor
    return bytes(buf)


@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(edits=st.lists(st.tuples(_aris_positions(), st.integers(1, 255)), min_size=1,
                      max_size=6))
def test_aris_byte_flips(tmp_path: Path, aris_bytes: bytes,
                         edits: list[tuple[int, int]]) -> None:
    p = tmp_path / "flip.aris"
    p.write_bytes(_flip(aris_bytes, edits))
    n, _ = exercise(ArisFile, p)
    # the file holds 582144 bytes of frames, more than any plausible frame claim
    # (1024 + 128 * 4096), so a corrupt header may raise but never give 0 frames
    assert n <= 6 and n != 0


@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(edits=st.lists(st.tuples(_oculus_positions(), st.integers(1, 255)), min_size=1,
                      max_size=6))
def test_oculus_byte_flips(tmp_path: Path, oculus_bytes: bytes,
                           edits: list[tuple[int, int]]) -> None:
    p = tmp_path / "flip.raw"
    data = _flip(oculus_bytes, edits)
    p.write_bytes(data)
    n, _ = exercise(OculusFile, p)
    assert n <= 3
    if n == 0:
        # Zero pings only from a plausible truncation claim: a non-ping first message
        # (no cross-check possible) of at most 64 MiB reaching past the end.
        _, _, _, msg_id, _, payload, _ = struct.unpack_from("<HHHHHIH", data, 0)
        assert msg_id != 0x23 or payload < 106, (msg_id, payload)
        assert len(data) < 16 + payload <= 16 + 64 * 1024 * 1024


def test_seeded_random_flips_both(tmp_path: Path, aris_bytes: bytes,
                                  oculus_bytes: bytes) -> None:
    """Heavier corruption: many random byte overwrites in the first two frames."""
    rng = np.random.default_rng(99)
    for data, opener, name, span in ((aris_bytes, ArisFile, "r.aris", 1024 + 2 * 1024),
                                     (oculus_bytes, OculusFile, "r.raw", 2048)):
        p = tmp_path / name
        for _ in range(40):
            buf = bytearray(data)
            pos = rng.integers(0, span, size=int(rng.integers(1, 40)))
            buf_arr = np.frombuffer(buf, np.uint8).copy()
            buf_arr[pos] = rng.integers(0, 256, size=pos.size, dtype=np.uint8)
            p.write_bytes(buf_arr.tobytes())
            exercise(opener, p)


@settings(max_examples=200, deadline=None)
@given(edits=st.lists(st.tuples(st.integers(0, 2047), st.integers(1, 255)), min_size=1,
                      max_size=8),
       cut=st.one_of(st.none(), st.integers(0, OCULUS_MSG)))
def test_decode_simple_ping_in_memory(oculus_bytes: bytes, edits: list[tuple[int, int]],
                                      cut: int | None) -> None:
    msg = _flip(oculus_bytes[:OCULUS_MSG], edits)
    if cut is not None:
        msg = msg[:cut]
    try:
        image, fields = decode_simple_ping(msg)
    except SonarFormatError:
        return
    assert image.shape == (fields["n_ranges"], fields["n_beams"])


# Exhaustive single-byte corruption of every header byte the readers interpret, with
# every single-bit mask and 0xFF: small files (two frames) keep it fast.
_MASKS = [1 << b for b in range(8)] + [0xFF]
_ARIS_FILE_HEADER_BYTES = range(0, 48)
_ARIS_FRAME_FIELD_BYTES = sorted(
    {off + k for off, n in ((0, 4), (4, 8), (12, 4), (20, 8), (52, 8), (68, 4), (436, 8),
                            (452, 4), (460, 12), (476, 16), (516, 8)) for k in range(n)}
)


def test_aris_every_used_header_byte(tmp_path: Path, aris_bytes: bytes) -> None:
    small = aris_bytes[: FILE_HEADER_BYTES + 2 * ARIS_FRAME]
    positions = list(_ARIS_FILE_HEADER_BYTES) + [
        FILE_HEADER_BYTES + k * ARIS_FRAME + o for k in (0, 1) for o in _ARIS_FRAME_FIELD_BYTES
    ]
    p = tmp_path / "one.aris"
    outcomes = {"error": 0, "ok": 0}
    for pos in positions:
        for mask in _MASKS:
            p.write_bytes(_flip(small, [(pos, mask)]))
            n, results = exercise(ArisFile, p)
            assert n != 0, (pos, mask)  # a corrupt header is not an empty truncated file
            ok = n >= 0 and all(isinstance(r, SonarFrame) for r in results)
            outcomes["ok" if ok else "error"] += 1
    # corruption of the signatures, PingMode, lens fields... must be caught somewhere
    assert outcomes["error"] > 0 and outcomes["ok"] > 0


def test_oculus_every_header_byte(tmp_path: Path, oculus_bytes: bytes) -> None:
    two = oculus_bytes[: 2 * OCULUS_MSG]
    p = tmp_path / "two.raw"
    for k in (0, 1):
        for o in range(16):
            for mask in _MASKS:
                p.write_bytes(_flip(two, [(k * OCULUS_MSG + o, mask)]))
                n, _ = exercise(OculusFile, p)
                assert n != 0, (k, o, mask)
    msg = oculus_bytes[:OCULUS_MSG]
    errors = 0
    for pos in list(range(122)) + list(range(122, 122 + 512, 7)):
        for mask in _MASKS:
            try:
                image, fields = decode_simple_ping(_flip(msg, [(pos, mask)]))
            except SonarFormatError:
                errors += 1
                continue
            assert image.shape == (fields["n_ranges"], fields["n_beams"])
    assert errors > 0
