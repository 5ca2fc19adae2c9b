"""Tests of sonoptic.io.native (the sonoptic .npz sonar format)."""

from __future__ import annotations

import json
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sonoptic.errors import SonarFormatError
from sonoptic.io.base import SonarSource
from sonoptic.io.native import FORMAT_NAME, FORMAT_VERSION, NpzFile, open_npz, write_npz
from sonoptic.sonar.frame import SUPPORTED_DTYPES, SonarFrame
from tests.strategies import sonar_frames

# ---------------------------------------------------------------------------- strategies
frames = sonar_frames


def simple_frame(n_ranges: int = 4, n_beams: int = 3, *, dtype: str = "uint8",
                 t: int = 0) -> SonarFrame:
    data = (np.arange(n_ranges * n_beams) % 200).reshape(n_ranges, n_beams).astype(dtype)
    return SonarFrame(data, np.linspace(-0.5, 0.5, n_beams) if n_beams > 1 else [0.0],
                      np.linspace(1.0, 5.0, n_ranges), timestamp_ns=t, sound_speed_mps=1480.0)


def assert_same(a: list[SonarFrame], b: list[SonarFrame]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert x.equals(y)
        assert x.intensity.dtype == y.intensity.dtype


# ---------------------------------------------------------------------------- round trips
@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seq=st.lists(frames(), min_size=0, max_size=4), compress=st.booleans())
def test_round_trip_mixed_geometry_exact(seq: list[SonarFrame], compress: bool) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "x.npz"
        write_npz(path, seq, compress=compress)
        with open_npz(path) as src:
            assert len(src) == len(seq)
            got = list(src)
            assert_same(got, seq)
            for i in reversed(range(len(seq))):  # random access gives the same frames
                assert src[i].equals(seq[i])
            for g, f in zip(got, seq, strict=True):
                assert g.metadata == f.metadata


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data(), dtype=st.sampled_from(SUPPORTED_DTYPES), n=st.integers(1, 4))
def test_round_trip_stack_layout_exact(data: st.DataObject, dtype: np.dtype, n: int) -> None:
    shape = (data.draw(st.integers(1, 6)), data.draw(st.integers(1, 6)))
    seq = [data.draw(frames(shape=shape, dtype=dtype)) for _ in range(n)]
    with tempfile.TemporaryDirectory() as d:
        for layout in ("stack", "frames", "auto"):
            path = Path(d) / f"{layout}.npz"
            write_npz(path, seq, layout=layout)
            with NpzFile(path) as src:
                assert src.layout == ("stack" if layout == "auto" else layout)
                assert_same(list(src), seq)


@pytest.mark.parametrize("dtype", [str(d) for d in SUPPORTED_DTYPES])
def test_every_dtype_extremes(tmp_path: Path, dtype: str) -> None:
    dt = np.dtype(dtype)
    info = np.finfo(dt) if dt.kind == "f" else np.iinfo(dt)
    data = np.array([[info.min, info.max], [0, 1]], dtype=dt)
    frame = SonarFrame(data, [0.2, -0.2], [0.0, 0.1])
    write_npz(tmp_path / "e.npz", [frame])
    got = open_npz(tmp_path / "e.npz")[0]
    assert got.equals(frame)
    assert got.intensity.dtype == dt


def test_auto_layout_chooses_frames_for_mixed_shapes(tmp_path: Path) -> None:
    seq = [simple_frame(4, 3), simple_frame(5, 2, dtype="float32"), simple_frame(1, 1)]
    write_npz(tmp_path / "m.npz", seq)
    with open_npz(tmp_path / "m.npz") as src:
        assert src.layout == "frames"
        assert [f.shape for f in src] == [(4, 3), (5, 2), (1, 1)]
        assert_same(list(src), seq)


def test_file_is_plain_numpy(tmp_path: Path) -> None:
    seq = [simple_frame(t=5), simple_frame(t=7)]
    seq[1] = seq[1].replace(sound_speed_mps=None, metadata={"gain": np.float32(2.5),
                                                            "tbl": np.arange(3)})
    write_npz(tmp_path / "p.npz", seq)
    with np.load(tmp_path / "p.npz", allow_pickle=False) as z:
        assert str(z["format"]) == FORMAT_NAME
        assert int(z["format_version"]) == FORMAT_VERSION
        assert str(z["layout"]) == "stack"
        assert z["intensity"].shape == (2, 4, 3)
        assert z["timestamp_ns"].tolist() == [5, 7]
        assert z["sound_speed_mps"][0] == 1480.0 and np.isnan(z["sound_speed_mps"][1])
        assert json.loads(str(z["metadata_json"])) == [{}, {"gain": 2.5, "tbl": [0, 1, 2]}]
    assert open_npz(tmp_path / "p.npz")[1].sound_speed_mps is None


def test_path_written_as_given_and_source_protocol(tmp_path: Path) -> None:
    path = tmp_path / "frames.bin"
    assert write_npz(path, [simple_frame(t=1), simple_frame(t=2)]) == path
    assert path.exists() and not (tmp_path / "frames.bin.npz").exists()
    src = NpzFile(path)
    assert isinstance(src, SonarSource)
    assert src.format == "npz"
    assert src[-1].timestamp_ns == 2
    with pytest.raises(IndexError):
        src[2]
    info = src.info()
    assert info["format"] == "npz" and info["frames"] == 2 and info["n_beams"] == 3
    src.close()


def test_empty_sequence(tmp_path: Path) -> None:
    write_npz(tmp_path / "e.npz", [])
    with open_npz(tmp_path / "e.npz") as src:
        assert len(src) == 0
        assert list(src) == []
    with pytest.raises(ValueError, match="at least one frame"):
        write_npz(tmp_path / "f.npz", [], layout="stack")


# ---------------------------------------------------------------------------- write errors
def test_write_errors(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="'bogus'"):
        write_npz(tmp_path / "a.npz", [simple_frame()], layout="bogus")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="one shape and dtype"):
        write_npz(tmp_path / "a.npz", [simple_frame(4, 3), simple_frame(3, 3)], layout="stack")
    with pytest.raises(TypeError, match=r"frames\[1\]"):
        write_npz(tmp_path / "a.npz", [simple_frame(), "x"])  # type: ignore[list-item]
    bad = simple_frame().replace(metadata={"obj": object()})
    with pytest.raises(ValueError, match=r"frames\[0\]\.metadata"):
        write_npz(tmp_path / "a.npz", [bad])
    big = simple_frame().replace(timestamp_ns=2**63)
    with pytest.raises(ValueError, match="int64"):
        write_npz(tmp_path / "a.npz", [big])


# ---------------------------------------------------------------------------- read errors
def _rewrite(src: Path, dst: Path, *, drop: str | None = None,
             replace: dict[str, np.ndarray] | None = None) -> Path:
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if k != drop}
    arrays.update(replace or {})
    with open(dst, "wb") as fh:
        np.savez(fh, **arrays)
    return dst


@pytest.fixture
def good(tmp_path: Path) -> Path:
    return write_npz(tmp_path / "good.npz", [simple_frame(), simple_frame(2, 2)])


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        NpzFile(tmp_path / "nope.npz")


def test_not_an_archive(tmp_path: Path) -> None:
    p = tmp_path / "text.npz"
    p.write_text("hello, not a zip")
    with pytest.raises(SonarFormatError, match="text.npz") as exc:
        NpzFile(p)
    assert exc.value.path == str(p)
    npy = tmp_path / "arr.npy"
    np.save(npy, np.zeros(3))
    with pytest.raises(SonarFormatError, match="single .npy"):
        NpzFile(npy)
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(2))
    with pytest.raises(SonarFormatError, match="missing key") as exc2:
        NpzFile(other)
    assert exc2.value.field == "format"


@pytest.mark.parametrize("key", ["format_version", "n_frames", "layout", "timestamp_ns",
                                 "sound_speed_mps", "metadata_json", "intensity_1",
                                 "bearings_rad_0", "ranges_m_1"])
def test_missing_key_named(good: Path, tmp_path: Path, key: str) -> None:
    bad = _rewrite(good, tmp_path / "bad.npz", drop=key)
    with pytest.raises(SonarFormatError) as exc:
        NpzFile(bad)
    assert exc.value.field == key
    assert str(bad) in str(exc.value) and key in str(exc.value)


@pytest.mark.parametrize(("key", "value", "match"), [
    ("format", np.array("something-else"), "something-else"),
    ("format_version", np.array(2), "unsupported version 2"),
    ("n_frames", np.array(3), r"shape \(3,\)"),
    ("layout", np.array("pile"), "'pile'"),
    ("timestamp_ns", np.array([1.0, 2.0]), "int64"),
    ("metadata_json", np.array("[{}, "), "invalid JSON"),
    ("metadata_json", np.array("[{}]"), "list of 2 objects"),
])
def test_bad_values_named(good: Path, tmp_path: Path, key: str, value: np.ndarray,
                          match: str) -> None:
    bad = _rewrite(good, tmp_path / "bad.npz", replace={key: value})
    with pytest.raises(SonarFormatError, match=match) as exc:
        NpzFile(bad)
    assert exc.value.field in (key, "timestamp_ns")


def test_bad_frame_data_named_on_read(good: Path, tmp_path: Path) -> None:
    bad = _rewrite(good, tmp_path / "bad.npz",
                   replace={"intensity_1": np.zeros((2, 2), dtype=bool),
                            "ranges_m_0": np.array([3.0, 2.0, 1.0, 0.0])})
    with NpzFile(bad) as src:
        with pytest.raises(SonarFormatError, match="frame 0") as exc:
            src[0]
        assert exc.value.field == "ranges_m_0"
        with pytest.raises(SonarFormatError, match="dtype") as exc:
            src[1]
        assert exc.value.field == "intensity_1"


def test_truncated_file(good: Path, tmp_path: Path) -> None:
    data = good.read_bytes()
    bad = tmp_path / "cut.npz"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(SonarFormatError, match="cut.npz"):
        NpzFile(bad)


def test_corrupt_member(tmp_path: Path) -> None:
    path = write_npz(tmp_path / "s.npz", [simple_frame(), simple_frame()])
    bad = tmp_path / "corrupt.npz"
    with zipfile.ZipFile(path) as zin, zipfile.ZipFile(bad, "w") as zout:
        for item in zin.infolist():
            payload = zin.read(item.filename)
            if item.filename == "intensity.npy":
                payload = payload[:20]
            zout.writestr(item, payload)
    with NpzFile(bad) as src:
        with pytest.raises(SonarFormatError) as exc:
            src[0]
        assert exc.value.field == "intensity"


# ---------------------------------------------------------------------------- real data
@pytest.mark.parametrize("rel", ["sonar/aris/sample.aris", "sonar/oculus/three_pings_8bit.raw"])
def test_real_recordings_round_trip(shared_data: Path, tmp_path: Path, rel: str) -> None:
    import sonoptic.io as io
    with io.open_sonar(shared_data / rel) as src:
        seq = list(src)
    assert len(seq) >= 3
    out = write_npz(tmp_path / "real.npz", seq)
    with io.open_sonar(out) as back:
        assert isinstance(back, NpzFile)
        got = list(back)
    assert_same(got, seq)
    for g, f in zip(got, seq, strict=True):
        assert g.metadata == json.loads(json.dumps(f.metadata))


def test_open_sonar_dispatch(tmp_path: Path) -> None:
    import sonoptic.io as io
    path = write_npz(tmp_path / "d.npz", [simple_frame(t=3)])
    with io.open_sonar(path) as src:
        assert isinstance(src, NpzFile) and src[0].equals(simple_frame(t=3))
