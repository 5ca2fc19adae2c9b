"""Tests of sonoptic.io.rosbag (ProjectedSonarImage and camera images in ROS 2 bags)."""

from __future__ import annotations

import tempfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer

from sonoptic.errors import OpticalFormatError, SonarFormatError
from sonoptic.io.base import SonarSource
from sonoptic.io.rosbag import (
    COMPRESSED_IMAGE_MSGTYPE,
    IMAGE_MSGTYPE,
    SONAR_MSGTYPE,
    BagWriter,
    RosbagSonarFile,
    bag_topics,
    frame_to_message,
    message_to_frame,
    open_rosbag,
    read_images,
    sonar_topics,
    sonar_typestore,
    write_sonar_bag,
)
from sonoptic.sonar.frame import SUPPORTED_DTYPES, SonarFrame
from tests.strategies import sonar_frames

STORE = sonar_typestore()
f32 = st.floats(allow_nan=False, allow_infinity=False, width=32)


# ---------------------------------------------------------------------------- helpers
def bag_frames(*, dtype: np.dtype | None = None) -> st.SearchStrategy[SonarFrame]:
    """Frames whose float fields are float32-representable (what the message carries)."""
    return sonar_frames(dtype=dtype, float32_fields=True)


def sample_frame(n_ranges: int = 5, n_beams: int = 4, *, dtype: str = "uint8", t: int = 10**18,
                 seed: int = 0) -> SonarFrame:
    rng = np.random.default_rng(seed)
    dt = np.dtype(dtype)
    if dt.kind == "f":
        data = rng.normal(size=(n_ranges, n_beams)).astype(dt)
    else:
        info = np.iinfo(dt)
        data = rng.integers(info.min, info.max, size=(n_ranges, n_beams), dtype=dt,
                            endpoint=True)
    return SonarFrame(data, np.linspace(0.6, -0.6, n_beams), np.arange(n_ranges) * 0.25 + 0.5,
                      timestamp_ns=t, sound_speed_mps=1500.0, frequency_hz=2.25e6)


def cdr_round_trip(msg: object, msgtype: str = SONAR_MSGTYPE) -> object:
    return STORE.deserialize_cdr(STORE.serialize_cdr(msg, msgtype), msgtype)


def hand_written_bag(path: Path, messages: list[object], *, topic: str = "/sonar",
                     msgtype: str = SONAR_MSGTYPE, storage: StoragePlugin = StoragePlugin.MCAP
                     ) -> Path:
    """A bag written with rosbags directly (not through sonoptic's writer)."""
    writer = Writer(path, version=9, storage_plugin=storage)
    writer.open()
    conn = writer.add_connection(topic, msgtype, typestore=STORE)
    for i, msg in enumerate(messages):
        writer.write(conn, 1000 + i, STORE.serialize_cdr(msg, msgtype))
    writer.close()
    return path


# ---------------------------------------------------------------------------- round trips
@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(seq=st.lists(bag_frames(), min_size=1, max_size=3),
       storage=st.sampled_from(["mcap", "sqlite3"]), big_endian=st.booleans())
def test_bag_round_trip_exact(seq: list[SonarFrame], storage: str, big_endian: bool) -> None:
    with tempfile.TemporaryDirectory() as d:
        bag = Path(d) / "bag"
        write_sonar_bag(bag, seq, storage=storage, big_endian=big_endian)  # type: ignore[arg-type]
        with open_rosbag(bag) as src:
            assert len(src) == len(seq)
            # frames come back in log-time order; stable for equal times
            order = sorted(range(len(seq)), key=lambda i: seq[i].timestamp_ns)
            got = list(src)
            for g, i in zip(got, order, strict=True):
                assert g.equals(seq[i])
                assert g.intensity.dtype == seq[i].intensity.dtype
                assert g.intensity.dtype.isnative
            for j in reversed(range(len(seq))):
                assert src[j].equals(got[j])


@pytest.mark.parametrize("dtype", [str(d) for d in SUPPORTED_DTYPES])
@pytest.mark.parametrize("big_endian", [False, True])
def test_every_dtype_and_endianness(dtype: str, big_endian: bool) -> None:
    frame = sample_frame(dtype=dtype)
    msg = frame_to_message(frame, big_endian=big_endian)
    assert msg.image.is_bigendian is big_endian
    assert msg.image.dtype == SUPPORTED_DTYPES.index(np.dtype(dtype))
    order = ">" if big_endian else "<"
    expected = frame.intensity.astype(frame.intensity.dtype.newbyteorder(order)).tobytes()
    assert bytes(msg.image.data) == expected
    got = message_to_frame(cdr_round_trip(msg))
    assert got.equals(frame)
    assert got.intensity.dtype == np.dtype(dtype) and got.intensity.flags.c_contiguous


def test_storages_and_single_file(tmp_path: Path) -> None:
    seq = [sample_frame(t=10**18 + i, seed=i) for i in range(3)]
    for storage in ("mcap", "sqlite3"):
        bag = write_sonar_bag(tmp_path / storage, seq, storage=storage)  # type: ignore[arg-type]
        assert (bag / "metadata.yaml").exists()
        files = [p for p in bag.iterdir() if p.suffix in (".mcap", ".db3")]
        assert len(files) == 1
        for path in (bag, files[0]):
            with RosbagSonarFile(path) as src:
                assert isinstance(src, SonarSource) and src.format == "ros2bag"
                assert all(a.equals(b) for a, b in zip(src, seq, strict=True))
                assert src.info()["topic"] == "/sonar/image"
                assert src.info()["frames"] == 3


def test_what_survives_and_what_is_rounded() -> None:
    frame = SonarFrame(np.zeros((3, 2), np.uint8), [0.1, 0.2], [1.0, 1.1, 1.2],
                       timestamp_ns=1_686_730_879_123_456_789, sound_speed_mps=1435.9333,
                       frequency_hz=None, beam_widths_rad=[0.01, 0.02],
                       vertical_aperture_rad=np.deg2rad(20), metadata={"x": 1})
    got = message_to_frame(cdr_round_trip(frame_to_message(frame)))
    assert got.timestamp_ns == frame.timestamp_ns  # exact through sec/nanosec
    assert np.array_equal(got.bearings_rad, frame.bearings_rad)  # exact through Vector3
    assert np.array_equal(got.ranges_m, frame.ranges_m.astype(np.float32))  # float32
    assert not np.array_equal(got.ranges_m, frame.ranges_m)
    assert got.sound_speed_mps == float(np.float32(1435.9333)) != 1435.9333
    assert got.frequency_hz is None
    assert np.array_equal(got.beam_widths_rad, np.float32([0.01, 0.02]))
    assert got.vertical_aperture_rad == float(np.float32(np.deg2rad(20)))
    assert got.metadata == {"frame_id": "sonar", "beam_direction_convention": "z_forward"}


@settings(max_examples=200, deadline=None)
@given(b=st.floats(-3.14159, 3.14159))
def test_bearing_exact_through_direction_vector(b: float) -> None:
    frame = SonarFrame(np.zeros((1, 1), np.uint8), [b], [1.0])
    msg = frame_to_message(frame)
    v = msg.beam_directions[0]
    assert v.x == 0.0
    assert abs(np.hypot(v.y, v.z) - 1.0) < 1e-15
    assert message_to_frame(msg).bearings_rad[0] == b


# ---------------------------------------------------------------------------- conventions
def test_direction_convention_starboard_is_minus_y() -> None:
    frame = SonarFrame(np.zeros((1, 3), np.uint8), [0.5, 0.0, -0.5], [1.0])
    dirs = frame_to_message(frame).beam_directions
    right, ahead, left = ([v.x, v.y, v.z] for v in dirs)
    assert right[1] < 0 and left[1] > 0  # REP-103: +Y is left (port)
    assert np.allclose(ahead, [0.0, 0.0, 1.0])
    assert np.allclose(right, [0.0, -np.sin(0.5), np.cos(0.5)])


def test_elevation_from_x_and_foreign_vectors() -> None:
    vec3 = STORE.types["geometry_msgs/msg/Vector3"]
    el, b = 0.1, -0.3  # port beam, tilted up
    base = frame_to_message(SonarFrame(np.zeros((2, 2), np.uint8), [b, 0.2], [1.0, 2.0]))
    base.beam_directions = [
        vec3(x=np.sin(el), y=-np.cos(el) * np.sin(b), z=np.cos(el) * np.cos(b)),
        vec3(x=0.0, y=-2 * np.sin(0.2), z=2 * np.cos(0.2)),  # not unit length
    ]
    got = message_to_frame(cdr_round_trip(base))
    assert np.allclose(got.bearings_rad, [b, 0.2], atol=1e-15)
    assert np.allclose(got.metadata["beam_elevation_rad"], [el, 0.0], atol=1e-15)


def _x_forward_message(azimuths_rad: np.ndarray, *, z: float = 0.0) -> object:
    """A message as the DAVE / nps_uw_multibeam_sonar Gazebo plugins write it:
    ``beam_directions = (cos az, sin az, 0)`` (X forward, Y left), azimuth positive left."""
    vec3 = STORE.types["geometry_msgs/msg/Vector3"]
    n = len(azimuths_rad)
    msg = frame_to_message(SonarFrame(np.arange(3 * n, dtype=np.uint8).reshape(3, n),
                                      np.linspace(0.5, -0.5, n), [1.0, 2.0, 3.0]))
    msg.beam_directions = [vec3(x=float(np.cos(a)), y=float(np.sin(a)), z=z)
                           for a in azimuths_rad]
    return msg


def test_x_forward_directions_of_gazebo_plugins(tmp_path: Path) -> None:
    az = np.radians(np.linspace(-65, 65, 16))  # left to right in azimuth = right to left
    msg = cdr_round_trip(_x_forward_message(az))
    got = message_to_frame(msg)  # auto
    assert got.metadata["beam_direction_convention"] == "x_forward"
    assert np.allclose(got.bearings_rad, -az, rtol=0, atol=1e-15)  # +y is port (left)
    assert got.bearings_rad[0] > 0  # first beam (az -65 deg, starboard) is on the right
    assert "beam_elevation_rad" not in got.metadata
    explicit = message_to_frame(msg, direction_convention="x_forward")
    assert explicit.equals(got)
    # the old decoding, atan2(-y, z), gives +-90 deg for every beam
    with pytest.raises(SonarFormatError, match="direction_convention='z_forward'") as exc:
        message_to_frame(msg, direction_convention="z_forward")
    assert exc.value.field == "beam_directions" and "x_forward" in str(exc.value)
    # the option reaches the bag reader
    bag = hand_written_bag(tmp_path / "dave", [msg])
    with open_rosbag(bag) as src:
        assert np.array_equal(src[0].bearings_rad, got.bearings_rad)
        assert src[0].metadata["beam_direction_convention"] == "x_forward"
    with RosbagSonarFile(bag, direction_convention="z_forward") as src, \
            pytest.raises(SonarFormatError, match="message 0 on topic /sonar.*'z_forward'"):
        src[0]
    # a tilt out of the X-Y plane is not detected (auto needs z = 0) but is decoded as an
    # elevation when x_forward is asked for
    tilted = _x_forward_message(az, z=0.1)
    assert message_to_frame(tilted).metadata["beam_direction_convention"] == "z_forward"
    t = message_to_frame(tilted, direction_convention="x_forward")
    assert np.allclose(t.metadata["beam_elevation_rad"], np.arcsin(0.1 / np.hypot(1, 0.1)))


def test_z_forward_is_detected_and_explicit_choice_is_checked() -> None:
    frame = sample_frame(n_beams=6)
    msg = frame_to_message(frame)
    for conv in ("auto", "z_forward"):
        got = message_to_frame(msg, direction_convention=conv)  # type: ignore[arg-type]
        assert got.equals(frame)  # bit-exact, as before
        assert got.metadata["beam_direction_convention"] == "z_forward"
    with pytest.raises(SonarFormatError, match="direction_convention='x_forward'") as exc:
        message_to_frame(msg, direction_convention="x_forward")  # x = 0: every beam at +-90
    assert exc.value.field == "beam_directions" and "'z_forward'" in str(exc.value)
    with pytest.raises(ValueError, match="direction_convention.*'y_up'"):
        message_to_frame(msg, direction_convention="y_up")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="'y_up'"):
        RosbagSonarFile("/nonexistent", direction_convention="y_up")  # type: ignore[arg-type]


def test_directions_fitting_neither_convention() -> None:
    vec3 = STORE.types["geometry_msgs/msg/Vector3"]
    msg = frame_to_message(sample_frame(n_beams=3))
    # all beams point left (+y): z_forward gives -90 deg thrice, x = 0 rules out x_forward
    msg.beam_directions = [vec3(x=0.0, y=1.0, z=0.0) for _ in range(3)]
    with pytest.raises(SonarFormatError, match="fit neither convention") as exc:
        message_to_frame(msg, path="b", where="message 7")
    text = str(exc.value)
    assert "z_forward" in text and "x_forward" in text and "message 7" in text
    assert "beam 0 is (x=0.0, y=1.0, z=0.0)" in text
    assert exc.value.field == "beam_directions"


def _beam_major_message(frame: SonarFrame) -> object:
    """Build by hand a message whose data has the range index varying fastest."""
    t = STORE.types
    vec3 = t["geometry_msgs/msg/Vector3"]
    return t[SONAR_MSGTYPE](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=frame.timestamp_ns // 10**9,
                                                   nanosec=frame.timestamp_ns % 10**9),
            frame_id="fls"),
        ping_info=t["marine_acoustic_msgs/msg/PingInfo"](
            frequency=900e3, sound_speed=1500.0, tx_beamwidths=np.zeros(0, np.float32),
            rx_beamwidths=np.zeros(0, np.float32)),
        beam_directions=[vec3(x=0.0, y=-np.sin(a), z=np.cos(a)) for a in frame.bearings_rad],
        ranges=frame.ranges_m.astype(np.float32),
        image=t["marine_acoustic_msgs/msg/SonarImageData"](
            is_bigendian=False, dtype=2, beam_count=frame.n_beams,
            data=np.frombuffer(frame.intensity.astype("<u2").T.tobytes(), np.uint8)),
    )


def test_layout_convention_both_ways(tmp_path: Path) -> None:
    n_ranges, n_beams = 6, 4
    data = (np.arange(n_ranges * n_beams, dtype=np.uint16) * 7).reshape(n_ranges, n_beams)
    frame = SonarFrame(data, [0.3, 0.1, -0.1, -0.3], np.arange(n_ranges) * 0.5,
                       timestamp_ns=123, sound_speed_mps=1500.0, frequency_hz=900e3)

    # Documented convention: beam index fastest, data == C-order bytes of (n_ranges, n_beams).
    msg = frame_to_message(frame)
    assert bytes(msg.image.data) == data.astype("<u2").tobytes()
    first_row = np.frombuffer(bytes(msg.image.data)[: 2 * n_beams], "<u2")
    assert first_row.tolist() == data[0].tolist()  # the first n_beams values: range bin 0

    # A bag written by hand with the transposed order (range index fastest).
    bag = hand_written_bag(tmp_path / "beam_major", [_beam_major_message(frame)])
    with open_rosbag(bag, layout="beam_major") as src:
        got = src[0]
    assert np.array_equal(got.intensity, data)
    # naive (-sin, cos) vectors from another producer: bearings within an ulp
    assert np.allclose(got.bearings_rad, frame.bearings_rad, rtol=0, atol=1e-15)
    assert got.metadata["frame_id"] == "fls"
    with open_rosbag(bag) as src:  # default convention scrambles this producer's data
        assert not np.array_equal(src[0].intensity, data)
        assert np.array_equal(src[0].intensity, data.T.reshape(n_ranges, n_beams))

    # The writer side of the option.
    bm = frame_to_message(frame, layout="beam_major")
    assert bytes(bm.image.data) == data.T.astype("<u2").tobytes()
    assert message_to_frame(bm, layout="beam_major").equals(frame)
    with pytest.raises(ValueError, match="'column'"):
        open_rosbag(bag, layout="column")  # type: ignore[arg-type]


def test_bag_carries_definitions(tmp_path: Path) -> None:
    bag = write_sonar_bag(tmp_path / "b", [sample_frame()])
    # A reader with no default typestore must decode the message from the bag alone.
    with AnyReader([bag]) as reader:
        (conn,) = reader.connections
        assert conn.msgtype == SONAR_MSGTYPE
        assert "MSG: marine_acoustic_msgs/SonarImageData" in conn.msgdef.data
        assert "float32[] rx_beamwidths" in conn.msgdef.data
        for c, _, raw in reader.messages([conn]):
            msg = reader.deserialize(raw, c.msgtype)
            assert msg.image.beam_count == 4 and len(msg.ranges) == 5


def test_legacy_package_name(tmp_path: Path) -> None:
    frame = sample_frame()
    msg = frame_to_message(frame, msgtype="acoustic_msgs/msg/ProjectedSonarImage")
    bag = hand_written_bag(tmp_path / "old", [msg], msgtype="acoustic_msgs/msg/ProjectedSonarImage")
    with open_rosbag(bag) as src:
        assert src[0].equals(frame)


def test_open_sonar_dispatch(tmp_path: Path) -> None:
    import sonoptic.io as io
    bag = write_sonar_bag(tmp_path / "d", [sample_frame()], topic="/a")
    with io.open_sonar(bag, topic="/a") as src:
        assert isinstance(src, RosbagSonarFile) and src[0].equals(sample_frame())


def test_closed_reader(tmp_path: Path) -> None:
    src = open_rosbag(write_sonar_bag(tmp_path / "c", [sample_frame()]))
    src.close()
    src.close()  # idempotent
    with pytest.raises(ValueError, match="closed"):
        src[0]
    with pytest.raises(ValueError, match="closed"):
        list(src)


def test_duplicate_timestamps_random_access(tmp_path: Path) -> None:
    seq = [sample_frame(t=5 * 10**17, seed=i) for i in range(3)] + [sample_frame(t=10**17)]
    bag = write_sonar_bag(tmp_path / "dup", seq, storage="sqlite3")
    with open_rosbag(bag) as src:
        assert src[0].equals(seq[3])  # earliest log time first
        got = [src[i] for i in (3, 2, 1)]
        streamed = list(src)
    assert all(a.equals(b) for a, b in zip(got, streamed[:0:-1], strict=True))
    # the three equal-time frames all come back, each once
    equal_time = streamed[1:]
    assert sum(any(g.equals(f) for g in equal_time) for f in seq[:3]) == 3


# ---------------------------------------------------------------------------- topics, errors
def test_topic_selection(tmp_path: Path) -> None:
    a, b = sample_frame(seed=1), sample_frame(n_beams=2, seed=2)
    with BagWriter(tmp_path / "two") as bag:
        bag.add_sonar("/fls/high", a)
        bag.add_sonar("/fls/low", b)
        bag.add_image("/cam", np.zeros((2, 3, 3), np.uint8), timestamp_ns=1)
    path = tmp_path / "two"
    assert bag_topics(path) == {"/cam": IMAGE_MSGTYPE, "/fls/high": SONAR_MSGTYPE,
                                "/fls/low": SONAR_MSGTYPE}
    assert sonar_topics(path) == ["/fls/high", "/fls/low"]  # the camera topic left out
    with pytest.raises(SonarFormatError, match="several.*/fls/high, /fls/low"):
        RosbagSonarFile(path)
    with RosbagSonarFile(path, topic="/fls/low") as src:
        assert len(src) == 1 and src[0].equals(b)
        assert src[0].metadata["topic"] == "/fls/low"
    with pytest.raises(SonarFormatError, match=r"no topic '/nope'.*/cam"):
        RosbagSonarFile(path, topic="/nope")
    with pytest.raises(SonarFormatError, match="carries sensor_msgs/msg/Image"):
        RosbagSonarFile(path, topic="/cam")


def test_no_sonar_topic(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "cam", storage="sqlite3") as bag:
        bag.add_image("/cam", np.zeros((2, 3, 3), np.uint8), timestamp_ns=1)
    with pytest.raises(SonarFormatError, match=r"no ProjectedSonarImage.*/cam \(sensor_msgs"):
        open_rosbag(tmp_path / "cam")


def test_open_errors(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        open_rosbag(tmp_path / "missing")
    with pytest.raises(FileNotFoundError):
        read_images(tmp_path / "missing", "/c")
    (tmp_path / "empty").mkdir()
    with pytest.raises(SonarFormatError, match="empty"):
        open_rosbag(tmp_path / "empty")
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "metadata.yaml").write_text("not: [a bag")
    with pytest.raises(SonarFormatError, match="junk"):
        open_rosbag(junk)


def _corrupted(frame: SonarFrame, **changes: object) -> object:
    msg = frame_to_message(frame)
    for name, value in changes.items():
        setattr(msg.image, name, value)
    return msg


@pytest.mark.parametrize(("changes", "field", "match"), [
    ({"dtype": 12}, "image.dtype", "unknown dtype code 12"),
    ({"beam_count": 5}, "image.beam_count", "beam_count 5 differs"),
    ({"data": np.zeros(7, np.uint8)}, "image.data", "7 bytes, expected 20"),
])
def test_bad_messages_named(tmp_path: Path, changes: dict[str, object], field: str,
                            match: str) -> None:
    bag = hand_written_bag(tmp_path / "bad", [_corrupted(sample_frame(), **changes)])
    with open_rosbag(bag) as src:
        assert len(src) == 1
        with pytest.raises(SonarFormatError, match=match) as exc:
            src[0]
    assert exc.value.field == field
    assert str(bag) in str(exc.value) and "message 0 on topic /sonar" in str(exc.value)


def test_bad_geometry_named() -> None:
    msg = frame_to_message(sample_frame())
    msg.ranges = np.array([3, 2, 1, 0, -1], np.float32)
    with pytest.raises(SonarFormatError) as exc:
        message_to_frame(msg, path="x", where="ping 4")
    assert exc.value.field == "ranges" and "ping 4" in str(exc.value)
    msg = frame_to_message(sample_frame())
    msg.beam_directions = []
    with pytest.raises(SonarFormatError) as exc:
        message_to_frame(msg)
    assert exc.value.field == "beam_directions"


def test_writer_errors(tmp_path: Path) -> None:
    (tmp_path / "exists").mkdir()
    with pytest.raises(FileExistsError, match="exists"):
        BagWriter(tmp_path / "exists")
    with pytest.raises(ValueError, match="'rosbag1'"):
        BagWriter(tmp_path / "x", storage="rosbag1")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="timestamp_ns -1"):
        frame_to_message(sample_frame(t=-1))
    with pytest.raises(ValueError, match="timestamp_ns"):
        frame_to_message(sample_frame(t=2**31 * 10**9))
    close = SonarFrame(np.zeros((2, 1), np.uint8), [0.0], [1.0, 1.0 + 1e-12])
    with pytest.raises(ValueError, match="float32"):
        frame_to_message(close)
    with BagWriter(tmp_path / "y") as bag:
        bag.add_sonar("/s", sample_frame())
        with pytest.raises(ValueError, match="already carries"):
            bag.add_image("/s", np.zeros((2, 2, 3), np.uint8), timestamp_ns=0)
        with pytest.raises(ValueError, match="'yuv422'"):
            bag.add_image("/c", np.zeros((2, 2, 3), np.uint8), timestamp_ns=0,
                          encoding="yuv422")
        with pytest.raises(TypeError, match="SonarFrame"):
            bag.add_sonar("/s", np.zeros((2, 2)))  # type: ignore[arg-type]
    assert bag.message_counts == {"/s": 1}
    with pytest.raises(ValueError, match="closed"):
        bag.add_sonar("/s", sample_frame())


def test_writer_finishes_bag_after_exception(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError), BagWriter(tmp_path / "crash") as bag:
        bag.add_sonar("/s", sample_frame())
        raise RuntimeError("boom")
    with open_rosbag(tmp_path / "crash") as src:
        assert src[0].equals(sample_frame())


# ---------------------------------------------------------------------------- damaged bags
def _twenty_frame_bag(tmp_path: Path, storage: str) -> tuple[Path, Path, bytes]:
    frames = [SonarFrame(np.full((200, 64), i, np.uint8), np.radians(np.linspace(-30, 30, 64)),
                         np.linspace(1, 10, 200), timestamp_ns=10**18 + i * 10**8)
              for i in range(20)]
    bag = write_sonar_bag(tmp_path / storage, frames, storage=storage)  # type: ignore[arg-type]
    (file,) = (p for p in bag.iterdir() if p.suffix in (".mcap", ".db3"))
    return bag, file, file.read_bytes()


def _read_everything(bag: Path) -> int:
    with open_rosbag(bag) as src:
        n = len(src)
        assert len(list(src)) == n
        for i in range(n):
            src[i]
        src.info()
    return n


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_cut_bags_raise_only_sonar_format_error(tmp_path: Path, storage: str) -> None:
    bag, file, data = _twenty_frame_bag(tmp_path, storage)
    assert _read_everything(bag) == 20
    for frac in (0.1, 0.5, 0.9, 0.97, 0.99, 0.995, 0.999):
        file.write_bytes(data[: int(len(data) * frac)])
        with pytest.raises(SonarFormatError) as exc:
            _read_everything(bag)
        assert str(file) in str(exc.value), frac  # names the storage file
        if storage == "mcap":
            assert "mcap recover" in str(exc.value) and "ros2 bag reindex" in str(exc.value)


def test_cut_sqlite3_fails_while_reading_messages(tmp_path: Path) -> None:
    # Cut to 99 % the database still opens; the damage shows when the messages are read
    # (apsw.CorruptError escaped before).
    bag, file, data = _twenty_frame_bag(tmp_path, "sqlite3")
    file.write_bytes(data[: int(len(data) * 0.99)])
    with pytest.raises(SonarFormatError, match=r"cannot read message \d+ on topic /sonar/image"
                       ) as exc:
        _read_everything(bag)
    assert str(file) in str(exc.value) and "malformed" in str(exc.value)
    assert exc.value.path == str(bag)

    # the camera image reader's loop is guarded too
    with BagWriter(tmp_path / "cam", storage="sqlite3") as writer:
        for i in range(20):
            t = 10**18 + i * 10**8
            writer.add_sonar("/s", SonarFrame(np.full((200, 64), i, np.uint8),
                                              np.radians(np.linspace(-30, 30, 64)),
                                              np.linspace(1, 10, 200), timestamp_ns=t))
            writer.add_image("/cam", np.full((4, 4, 3), i, np.uint8), timestamp_ns=t + 1)
    (db,) = (tmp_path / "cam").glob("*.db3")
    db.write_bytes(db.read_bytes()[: int(db.stat().st_size * 0.99)])
    with pytest.raises(SonarFormatError, match=r"cannot read message \d+ on topic /cam") as exc:
        list(read_images(tmp_path / "cam", "/cam"))
    assert str(db) in str(exc.value)


def test_cli_info_on_cut_bag_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                         ) -> None:
    import sonoptic.cli as cli
    bag, file, data = _twenty_frame_bag(tmp_path, "sqlite3")
    file.write_bytes(data[: int(len(data) * 0.99)])
    assert cli.main(["info", str(bag)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("sonoptic: error:") and "Traceback" not in err
    assert str(file) in err


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_corrupted_bytes_raise_only_sonar_format_error(tmp_path: Path, storage: str) -> None:
    frames = [SonarFrame(np.full((20, 8), i, np.uint8), np.linspace(-0.5, 0.5, 8),
                         np.linspace(1, 10, 20), timestamp_ns=10**18 + i) for i in range(6)]
    bag = write_sonar_bag(tmp_path / "b", frames, storage=storage)  # type: ignore[arg-type]
    (file,) = (p for p in bag.iterdir() if p.suffix in (".mcap", ".db3"))
    data = file.read_bytes()
    rng = np.random.default_rng(1)
    failures = 0
    for _ in range(60):
        damaged = bytearray(data)
        pos, n = int(rng.integers(0, len(data) - 16)), int(rng.integers(1, 16))
        damaged[pos:pos + n] = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        file.write_bytes(bytes(damaged))
        try:
            _read_everything(bag)
        except SonarFormatError:
            failures += 1
    assert failures > 0


# ---------------------------------------------------------------------------- images
def test_images_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    imgs = [rng.integers(0, 256, (12, 17, 3), dtype=np.uint8) for _ in range(3)]
    smooth = cv2.GaussianBlur(rng.integers(0, 256, (32, 48, 3), dtype=np.uint8), (0, 0), 3)
    with BagWriter(tmp_path / "img") as bag:
        for i, img in enumerate(imgs):
            bag.add_image("/rgb", img, timestamp_ns=100 + i, frame_id="cam0")
            bag.add_image("/bgr", img, timestamp_ns=100 + i, encoding="bgr8")
            bag.add_image("/mono", img, timestamp_ns=100 + i, encoding="mono8")
            bag.add_compressed_image("/png", img, timestamp_ns=100 + i, format="png")
            bag.add_compressed_image("/jpg", smooth, timestamp_ns=10**18 + i, quality=95)
        bag.add_sonar("/sonar", sample_frame())
    path = tmp_path / "img"
    topics = bag_topics(path)
    assert topics["/png"] == topics["/jpg"] == COMPRESSED_IMAGE_MSGTYPE
    for topic in ("/rgb", "/bgr", "/png"):
        got = list(read_images(path, topic))
        assert [t for t, _ in got] == [100, 101, 102]
        for (_, rgb), img in zip(got, imgs, strict=True):
            assert rgb.dtype == np.uint8 and np.array_equal(rgb, img)
    for (_, grey), img in zip(read_images(path, "/mono"), imgs, strict=True):
        expected = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        assert np.array_equal(grey, np.repeat(expected[:, :, None], 3, axis=2))
    jpgs = list(read_images(path, "/jpg"))
    assert [t for t, _ in jpgs] == [10**18, 10**18 + 1, 10**18 + 2]
    assert np.abs(jpgs[0][1].astype(int) - smooth).mean() < 2.0
    # colour order survives JPEG: a red image stays red
    with BagWriter(tmp_path / "red") as bag:
        bag.add_compressed_image("/c", np.tile(np.uint8([220, 10, 10]), (8, 8, 1)),
                                 timestamp_ns=0)
    (_, red), = read_images(tmp_path / "red", "/c")
    assert red[4, 4, 0] > 200 and red[4, 4, 2] < 40
    with open_rosbag(path) as src:  # the sonar topic is found among the camera topics
        assert src.topic == "/sonar" and len(src) == 1
    with pytest.raises(SonarFormatError, match="not sensor_msgs/msg/Image"):
        read_images(path, "/sonar")  # raised by the call, before iterating
    with pytest.raises(SonarFormatError, match="no topic '/x'"):
        read_images(path, "/x")


def _raw_image(encoding: str, pix: np.ndarray, *, step_pad: int = 0, big: bool = False
               ) -> object:
    t = STORE.types
    h, w = pix.shape[:2]
    rows = pix.reshape(h, -1)
    if pix.dtype.itemsize > 1:
        rows = pix.astype(pix.dtype.newbyteorder(">" if big else "<")).reshape(h, -1)
    raw = np.frombuffer(rows.tobytes(), np.uint8).reshape(h, -1)
    raw = np.hstack([raw, np.full((h, step_pad), 77, np.uint8)])
    return t[IMAGE_MSGTYPE](
        header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=3, nanosec=4),
                                        frame_id="c"),
        height=h, width=w, encoding=encoding, is_bigendian=int(big), step=raw.shape[1],
        data=raw.reshape(-1))


def test_raw_image_encodings_by_hand(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    rgba = rng.integers(0, 256, (4, 5, 4), dtype=np.uint8)
    mono16 = np.array([[0, 257, 65535], [128, 129, 25700]], np.uint16)
    msgs = [
        _raw_image("rgba8", rgba, step_pad=3),
        _raw_image("bgra8", rgba),
        _raw_image("mono16", mono16, big=True),
        _raw_image("mono16", mono16, step_pad=2),
    ]
    out = []
    for i, msg in enumerate(msgs):
        bag = hand_written_bag(tmp_path / f"raw{i}", [msg], topic="/c", msgtype=IMAGE_MSGTYPE)
        (t, rgb), = read_images(bag, "/c")
        assert t == 3 * 10**9 + 4
        out.append(rgb)
    assert np.array_equal(out[0], rgba[:, :, :3])
    assert np.array_equal(out[1], rgba[:, :, 2::-1])
    expected16 = np.array([[0, 1, 255], [0, 1, 100]], np.uint8)
    for grey in out[2:]:
        assert np.array_equal(grey[:, :, 0], expected16)
        assert np.array_equal(grey[:, :, 1], expected16)
    bad = _raw_image("yuv422", rgba[:, :, :2].copy())
    bag = hand_written_bag(tmp_path / "yuv", [bad], topic="/c", msgtype=IMAGE_MSGTYPE)
    with pytest.raises(OpticalFormatError, match="unsupported encoding 'yuv422'"):
        list(read_images(bag, "/c"))
    short = _raw_image("rgb8", rgba[:, :, :3].copy())
    short.data = short.data[:-5]
    bag = hand_written_bag(tmp_path / "short", [short], topic="/c", msgtype=IMAGE_MSGTYPE)
    with pytest.raises(OpticalFormatError, match="too small"):
        list(read_images(bag, "/c"))


# ---------------------------------------------------------------------------- real data
@pytest.mark.parametrize("rel", ["sonar/aris/sample.aris", "sonar/oculus/three_pings_8bit.raw"])
def test_real_recordings_through_a_bag(shared_data: Path, tmp_path: Path, rel: str) -> None:
    import sonoptic.io as io
    with io.open_sonar(shared_data / rel) as src:
        seq = list(src)
    bag = write_sonar_bag(tmp_path / "real", seq)
    with io.open_sonar(bag) as back:
        assert isinstance(back, RosbagSonarFile)
        got = list(back)
    assert len(got) == len(seq)
    for g, f in zip(got, seq, strict=True):
        assert np.array_equal(g.intensity, f.intensity) and g.intensity.dtype == np.uint8
        assert np.array_equal(g.bearings_rad, f.bearings_rad)  # exact, both beam orders
        assert g.timestamp_ns == f.timestamp_ns
        assert np.array_equal(g.ranges_m, f.ranges_m.astype(np.float32))  # float32 message
        assert g.sound_speed_mps == float(np.float32(f.sound_speed_mps))
        assert g.frequency_hz == float(np.float32(f.frequency_hz))
