"""ROS 2 bags: sonar (``ProjectedSonarImage``) and camera images, via ``rosbags``.

A bag is a *directory* (``metadata.yaml`` plus one ``.mcap`` or ``.db3`` file), as
``ros2 bag`` and the ``rosbags`` package make it. Bags written here carry the full
message definitions of every topic, so ``ros2 bag``, Foxglove and ``rosbags`` read them
without the ``marine_acoustic_msgs`` package installed.

Mapping of ``marine_acoustic_msgs/msg/ProjectedSonarImage`` to :class:`SonarFrame`
------------------------------------------------------------------------------------
``header.stamp``
    ``timestamp_ns = sec * 10**9 + nanosec`` (exact both ways; ``sec`` is int32, so
    stamps must lie in [1970, 2038) when written). The bag's log time is the same value.
``ping_info.frequency``, ``ping_info.sound_speed`` (float32)
    ``frequency_hz``, ``sound_speed_mps``. They pass through **float32**: a value
    survives exactly only when it is float32-representable (1500.0 does, 1435.9333 is
    rounded). The message spells "unknown" as 0, so ``None`` is written as 0 and 0 is
    read as ``None``.
``ping_info.rx_beamwidths`` (float32[])
    ``beam_widths_rad`` (horizontal, per beam); empty = ``None``.
``ping_info.tx_beamwidths`` (float32[])
    ``vertical_aperture_rad``, written as one value per beam; read as the maximum
    (if the values differ they are also kept in ``metadata["tx_beamwidths_rad"]``).
``beam_directions`` (geometry_msgs/Vector3[], float64)
    Unit vectors in the sonar frame of the message: **Z forward, X up, Y left** (ROS
    REP-103 has Y to the left). sonoptic bearings are positive to the *right*, so
    ``bearing = atan2(-y, z)`` and a beam at bearing ``b`` (elevation 0) is written as
    ``(0, -sin b, cos b)``. Elevation is ``asin(x)``; non-zero elevations are returned
    in ``metadata["beam_elevation_rad"]``. The writer nudges ``y`` and ``z`` by a few
    ulps where needed so that ``atan2(-y, z)`` gives back ``b`` bit-exactly (same
    platform's ``atan2``); the vectors stay unit length to ~1e-16.

    Some producers use another frame: the DAVE / ``nps_uw_multibeam_sonar`` Gazebo
    plugins write ``(cos a, sin a, 0)``, i.e. **X forward, Y left, Z up**, so the reader
    decodes ``bearing = atan2(-y, x)`` (elevation ``asin(z)``) for them. The option
    ``direction_convention`` chooses: ``"z_forward"``, ``"x_forward"`` or ``"auto"``
    (the default: ``x_forward`` when every beam has ``|z| <= 1e-6 |d|`` and ``x > 0``,
    which no Z-forward beam of elevation 0 has, else ``z_forward``). The convention
    used is stored in ``metadata["beam_direction_convention"]``; bearings that are not
    strictly monotonic under it raise :class:`SonarFormatError` naming it.
``ranges`` (float32[])
    ``ranges_m``. Ranges pass through **float32**: frames whose ranges are exactly
    float32-representable round-trip exactly; others are rounded to the nearest
    float32 (an error if that makes two bins equal).
``image`` (SonarImageData)
    ``intensity``. ``dtype`` codes 0-9 are uint8, int8, uint16, int16, uint32, int32,
    uint64, int64, float32, float64; ``is_bigendian`` is honoured on reading (arrays
    are returned in native byte order) and can be chosen on writing. **Layout
    convention** (``layout="range_major"``, the default): the beam index varies
    fastest in ``data``, i.e. ``data`` is the C-order bytes of the ``(n_ranges,
    n_beams)`` array, as the code that produces and consumes the message does it.
    ``layout="beam_major"`` reads or writes the transposed order (the range index
    varies fastest: ``(n_beams, n_ranges)`` in C order), for producers that do that.

Not carried by the message: ``SonarFrame.metadata`` (the reader fills in
``frame_id``, ``beam_direction_convention``, ``topic`` and ``log_time_ns``).

Damaged bags
------------
Every storage-level failure (a cut or corrupt ``.db3`` or ``.mcap`` file, on opening or
part-way through the messages) raises :class:`SonarFormatError` naming the bag, its
storage file and, when reading, the topic and message index, with a repair hint: an
MCAP file without its footer ("File end magic is invalid") cannot be indexed and
must first be rebuilt with ``mcap recover`` (then ``ros2 bag reindex``).

References
----------
.. [1] apl-ocean-engineering/marine_msgs, package ``marine_acoustic_msgs``
       (``ProjectedSonarImage.msg``, ``PingInfo.msg``, ``SonarImageData.msg``).
.. [2] REP 103, "Standard Units of Measure and Coordinate Conventions".
"""

from __future__ import annotations

import functools
import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import cv2
import numpy as np
from numpy.typing import NDArray
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from sonoptic.errors import FrameValidationError, OpticalFormatError, SonarFormatError
from sonoptic.io.base import SonarSource
from sonoptic.io.optical import _check_rgb, to_rgb8
from sonoptic.sonar.frame import SUPPORTED_DTYPES, SonarFrame, first_non_monotonic

__all__ = [
    "COMPRESSED_IMAGE_MSGTYPE",
    "IMAGE_MSGTYPE",
    "SONAR_MSGTYPE",
    "BagWriter",
    "RosbagSonarFile",
    "bag_topics",
    "frame_to_message",
    "header_stamp_ns",
    "message_to_frame",
    "open_rosbag",
    "read_images",
    "sonar_topics",
    "sonar_typestore",
    "write_sonar_bag",
]

#: Message type written for sonar pings.
SONAR_MSGTYPE = "marine_acoustic_msgs/msg/ProjectedSonarImage"
#: Older name of the same message (package ``acoustic_msgs`` before the 2023 rename).
_LEGACY_SONAR_MSGTYPE = "acoustic_msgs/msg/ProjectedSonarImage"
_SONAR_MSGTYPES = (SONAR_MSGTYPE, _LEGACY_SONAR_MSGTYPE)
IMAGE_MSGTYPE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE_MSGTYPE = "sensor_msgs/msg/CompressedImage"

Layout = Literal["range_major", "beam_major"]
DirectionConvention = Literal["auto", "z_forward", "x_forward"]
_CONVENTIONS = ("auto", "z_forward", "x_forward")
_CONVENTION_TEXT = {
    "z_forward": "Z forward, X up, Y left: bearing = atan2(-y, z)",
    "x_forward": "X forward, Y left, Z up: bearing = atan2(-y, x)",
}
#: |z| / |d| below which a beam counts as lying in the X-Y plane (X-forward detection).
_Z_FORWARD_TOL = 1e-6
Storage = Literal["mcap", "sqlite3"]
_LAYOUTS = ("range_major", "beam_major")
_STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}

# Field lists of the public marine_acoustic_msgs package (comments omitted).
_PING_INFO_MSG = """\
float32 frequency
float32 sound_speed
float32[] tx_beamwidths
float32[] rx_beamwidths
"""
_SONAR_IMAGE_DATA_MSG = """\
bool is_bigendian
uint32 DTYPE_UINT8=0
uint32 DTYPE_INT8=1
uint32 DTYPE_UINT16=2
uint32 DTYPE_INT16=3
uint32 DTYPE_UINT32=4
uint32 DTYPE_INT32=5
uint32 DTYPE_UINT64=6
uint32 DTYPE_INT64=7
uint32 DTYPE_FLOAT32=8
uint32 DTYPE_FLOAT64=9
uint32 dtype
uint32 beam_count
uint8[] data
"""
_PROJECTED_SONAR_IMAGE_MSG = """\
std_msgs/Header header
PingInfo ping_info
geometry_msgs/Vector3[] beam_directions
float32[] ranges
SonarImageData image
"""

#: SonarImageData.dtype code -> numpy dtype (code i is SUPPORTED_DTYPES[i]).
_DTYPE_CODES: dict[int, np.dtype[Any]] = dict(enumerate(SUPPORTED_DTYPES))
_CODE_OF_DTYPE = {dt: code for code, dt in _DTYPE_CODES.items()}

_SEC_MIN, _SEC_MAX = 0, 2**31 - 1


@functools.cache
def sonar_typestore() -> Any:
    """The ``rosbags`` typestore used here: ROS 2 (latest LTS) plus ``marine_acoustic_msgs``.

    Returns
    -------
    rosbags.typesys.store.Typestore
        With ``marine_acoustic_msgs/msg/{ProjectedSonarImage, PingInfo, SonarImageData}``
        (and the same types under the older package name ``acoustic_msgs``) registered.
    """
    store = get_typestore(Stores.LATEST)
    types: dict[str, Any] = {}
    for pkg in ("marine_acoustic_msgs", "acoustic_msgs"):
        types.update(get_types_from_msg(_PING_INFO_MSG, f"{pkg}/msg/PingInfo"))
        types.update(get_types_from_msg(_SONAR_IMAGE_DATA_MSG, f"{pkg}/msg/SonarImageData"))
        types.update(get_types_from_msg(_PROJECTED_SONAR_IMAGE_MSG,
                                        f"{pkg}/msg/ProjectedSonarImage"))
    store.register(types)
    return store


# ---------------------------------------------------------------------------- helpers
def _check_layout(layout: str) -> None:
    if layout not in _LAYOUTS:
        raise ValueError(f"layout must be 'range_major' or 'beam_major', got {layout!r}")


def _stamp(store: Any, timestamp_ns: int) -> Any:
    ts = int(timestamp_ns)
    sec, nanosec = divmod(ts, 10**9)
    if not _SEC_MIN <= sec <= _SEC_MAX:
        raise ValueError(
            f"timestamp_ns {ts} does not fit builtin_interfaces/Time (int32 seconds, "
            "0 <= timestamp_ns < 2**31 * 10**9 for a bag)"
        )
    return store.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)


def _header(store: Any, timestamp_ns: int, frame_id: str) -> Any:
    return store.types["std_msgs/msg/Header"](stamp=_stamp(store, timestamp_ns),
                                               frame_id=str(frame_id))


def header_stamp_ns(header: Any) -> int:
    """A ``std_msgs/Header``'s stamp in nanoseconds."""
    return int(header.stamp.sec) * 10**9 + int(header.stamp.nanosec)


def _float32_vector(values: NDArray[np.float64] | None) -> NDArray[np.float32]:
    if values is None:
        return np.zeros(0, dtype=np.float32)
    return np.asarray(values, dtype=np.float32)


def _bearings_from_directions(d: NDArray[np.float64]) -> NDArray[np.float64]:
    """Bearings (positive right) of direction vectors (x up, y left, z forward)."""
    return np.arctan2(-d[:, 1], d[:, 2])


def _check_convention(direction_convention: str) -> None:
    if direction_convention not in _CONVENTIONS:
        raise ValueError("direction_convention must be 'auto', 'z_forward' or 'x_forward', "
                         f"got {direction_convention!r}")


def _norms(d: NDArray[np.float64]) -> NDArray[np.float64]:
    """Row lengths (hypot: no overflow short of ~1e308; beyond that inf, silently)."""
    with np.errstate(over="ignore"):
        return np.hypot(np.hypot(d[:, 0], d[:, 1]), d[:, 2])


def _looks_x_forward(d: NDArray[np.float64]) -> bool:
    """Every beam has ``z ≈ 0`` and ``x > 0``: the X-forward (Gazebo plugin) convention."""
    norm = _norms(d)
    return bool(np.all(np.abs(d[:, 2]) <= _Z_FORWARD_TOL * norm) and np.all(d[:, 0] > 0))


def _decode_directions(d: NDArray[np.float64], convention: str
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64], str, str | None]:
    """``(bearings, elevations, convention used, problem)`` of beam direction vectors.

    ``problem`` is None when the bearings are strictly monotonic, else a sentence naming
    the convention(s) tried.
    """
    used = convention
    if convention == "auto":
        used = "x_forward" if _looks_x_forward(d) else "z_forward"
    unit = d / _norms(d)[:, None]
    if used == "x_forward":
        bearings = np.arctan2(-d[:, 1], d[:, 0])
        elevation = np.arcsin(np.clip(unit[:, 2], -1.0, 1.0))
    else:
        bearings = _bearings_from_directions(d)
        elevation = np.arcsin(np.clip(unit[:, 0], -1.0, 1.0))
    j = first_non_monotonic(bearings)
    if j is None:
        return bearings, elevation, used, None
    i = j - 1
    detail = (f"decoded with direction_convention={used!r} ({_CONVENTION_TEXT[used]}) the "
              f"bearings are not strictly monotonic: beam {i} {float(bearings[i])!r} rad, "
              f"beam {i + 1} {float(bearings[i + 1])!r} rad")
    if convention != "auto":
        other = "x_forward" if used == "z_forward" else "z_forward"
        return bearings, elevation, used, (
            f"{detail}; try direction_convention='auto' or {other!r}")
    norm = _norms(d)
    j = int(np.argmax((np.abs(d[:, 2]) > _Z_FORWARD_TOL * norm) | (d[:, 0] <= 0)))
    return bearings, elevation, used, (
        f"beam directions fit neither convention: {detail}; and x_forward "
        f"({_CONVENTION_TEXT['x_forward']}) needs z = 0 and x > 0 for every beam, but "
        f"beam {j} is (x={float(d[j, 0])!r}, y={float(d[j, 1])!r}, z={float(d[j, 2])!r})")


def _directions_from_bearings(b: NDArray[np.float64]) -> tuple[NDArray[np.float64],
                                                                NDArray[np.float64]]:
    """``(y, z)`` of unit vectors at bearings ``b`` with ``atan2(-y, z) == b`` exactly.

    ``(-sin b, cos b)`` is correct to rounding, but ``atan2`` of it lands one ulp off
    ``b`` for a few percent of bearings. Those components are nudged by a few ulps (the
    length stays 1 to ~1e-16) until ``atan2`` returns ``b`` itself, so bearings survive
    a write/read cycle bit-exactly.
    """
    y = -np.sin(b)
    z = np.cos(b)
    todo = np.arctan2(-y, z) != b
    if not np.any(todo):
        return y, z
    steps = sorted(((dy, dz) for dy in range(-3, 4) for dz in range(-3, 4)),
                   key=lambda s: (abs(s[0]) + abs(s[1]), s))[1:]
    idx = np.nonzero(todo)[0]
    y0, z0 = y[idx], z[idx]

    def nudge(v: NDArray[np.float64], n: int) -> NDArray[np.float64]:
        for _ in range(abs(n)):
            v = np.nextafter(v, np.inf if n > 0 else -np.inf)
        return v

    left = np.ones(idx.size, dtype=bool)
    for dy, dz in steps:
        yc, zc = nudge(y0, dy), nudge(z0, dz)
        hit = left & (np.arctan2(-yc, zc) == b[idx])
        y[idx[hit]] = yc[hit]
        z[idx[hit]] = zc[hit]
        left &= ~hit
        if not np.any(left):
            break
    return y, z


# ---------------------------------------------------------------------------- sonar msg
def frame_to_message(
    frame: SonarFrame,
    *,
    frame_id: str = "sonar",
    big_endian: bool = False,
    layout: Layout = "range_major",
    msgtype: str = SONAR_MSGTYPE,
) -> Any:
    """Build a ``ProjectedSonarImage`` message (a ``rosbags`` object) from a frame.

    Parameters
    ----------
    frame : SonarFrame
    frame_id : str, optional
        ``header.frame_id``.
    big_endian : bool, optional
        Store ``image.data`` big-endian (``is_bigendian = True``).
    layout : {"range_major", "beam_major"}, optional
        Byte order of ``image.data``; see the module notes (the default is the
        convention every reader expects).
    msgtype : str, optional
        Message type name (``"acoustic_msgs/msg/ProjectedSonarImage"`` for the old name).

    Returns
    -------
    object
        A message of :func:`sonar_typestore`, ready for ``serialize_cdr``.

    Raises
    ------
    ValueError
        If the timestamp does not fit ``builtin_interfaces/Time``, or the ranges are not
        strictly increasing once rounded to float32.
    """
    _check_layout(layout)
    store = sonar_typestore()
    pkg = msgtype.split("/")[0]
    types = store.types
    if msgtype not in _SONAR_MSGTYPES:
        raise ValueError(f"msgtype must be one of {_SONAR_MSGTYPES}, got {msgtype!r}")
    ranges32 = np.asarray(frame.ranges_m, dtype=np.float32)
    if ranges32.size > 1 and not np.all(np.diff(ranges32) > 0):
        i = int(np.argmax(np.diff(ranges32) <= 0)) + 1
        raise ValueError(
            f"ranges_m are not strictly increasing once rounded to float32 (the message "
            f"type): bin {i} ({frame.ranges_m[i]!r} m) and bin {i - 1} "
            f"({frame.ranges_m[i - 1]!r} m) become {ranges32[i]!r}"
        )
    n_beams = frame.n_beams
    ping_info = types[f"{pkg}/msg/PingInfo"](
        frequency=float(np.float32(frame.frequency_hz or 0.0)),
        sound_speed=float(np.float32(frame.sound_speed_mps or 0.0)),
        tx_beamwidths=(np.full(n_beams, frame.vertical_aperture_rad, dtype=np.float32)
                       if frame.vertical_aperture_rad is not None
                       else np.zeros(0, dtype=np.float32)),
        rx_beamwidths=_float32_vector(frame.beam_widths_rad),
    )
    vec3 = types["geometry_msgs/msg/Vector3"]
    ys, zs = _directions_from_bearings(frame.bearings_rad)
    directions = [vec3(x=0.0, y=float(y), z=float(z)) for y, z in zip(ys, zs, strict=True)]
    data = frame.intensity if layout == "range_major" else frame.intensity.T
    dt = data.dtype.newbyteorder(">" if big_endian else "<")
    raw = np.frombuffer(np.ascontiguousarray(data, dtype=dt).tobytes(), dtype=np.uint8)
    image = types[f"{pkg}/msg/SonarImageData"](
        is_bigendian=bool(big_endian),
        dtype=_CODE_OF_DTYPE[frame.intensity.dtype],
        beam_count=n_beams,
        data=raw,
    )
    return types[msgtype](
        header=_header(store, frame.timestamp_ns, frame_id),
        ping_info=ping_info,
        beam_directions=directions,
        ranges=ranges32,
        image=image,
    )


def message_to_frame(
    msg: Any,
    *,
    layout: Layout = "range_major",
    direction_convention: DirectionConvention = "auto",
    path: str | os.PathLike[str] | None = None,
    where: str = "message",
) -> SonarFrame:
    """Decode a ``ProjectedSonarImage`` message (a ``rosbags`` object) into a frame.

    Parameters
    ----------
    msg : object
        Deserialized message with the fields of ``ProjectedSonarImage``.
    layout : {"range_major", "beam_major"}, optional
        Order of ``image.data`` (see the module notes).
    direction_convention : {"auto", "z_forward", "x_forward"}, optional
        Frame of ``beam_directions`` (see the module notes): ``"z_forward"`` (Z forward,
        X up, Y left; what sonoptic writes), ``"x_forward"`` (X forward, Y left, Z up;
        the DAVE / ``nps_uw_multibeam_sonar`` Gazebo plugins), or ``"auto"``:
        ``x_forward`` when every beam has ``z ≈ 0`` and ``x > 0``, else ``z_forward``.
    path : str or path-like, optional
        Bag the message came from, for error messages.
    where : str, optional
        Description of the message (topic and index), for error messages.

    Returns
    -------
    SonarFrame
        Intensity in native byte order; ``metadata`` holds ``frame_id``,
        ``beam_direction_convention`` (the convention used, ``"z_forward"`` or
        ``"x_forward"``) and, when informative, ``beam_elevation_rad`` /
        ``tx_beamwidths_rad``.

    Raises
    ------
    SonarFormatError
        If a field is missing, ``image.dtype`` is not 0-9, ``beam_count`` disagrees with
        ``beam_directions``, the data size does not match ``ranges`` x beams x item
        size, the beam directions give bearings that are not strictly monotonic in the
        chosen (or every) convention, or the values fail frame validation; ``field``
        names the message field.
    """
    _check_layout(layout)
    _check_convention(direction_convention)

    def fail(message: str, field: str | None = None) -> SonarFormatError:
        return SonarFormatError(path, f"{where}: {message}", field=field)

    try:
        header, ping, dirs, ranges_in, image = (msg.header, msg.ping_info,
                                                msg.beam_directions, msg.ranges, msg.image)
        frame_id = str(header.frame_id)
        timestamp_ns = header_stamp_ns(header)
        frequency, sound_speed = float(ping.frequency), float(ping.sound_speed)
        tx = np.asarray(ping.tx_beamwidths, dtype=np.float64)
        rx = np.asarray(ping.rx_beamwidths, dtype=np.float64)
        code, beam_count = int(image.dtype), int(image.beam_count)
        big = bool(image.is_bigendian)
        raw = np.asarray(image.data, dtype=np.uint8)
    except AttributeError as exc:
        raise fail(f"not a ProjectedSonarImage: {exc}") from None

    n_beams = len(dirs)
    if n_beams == 0:
        raise fail("no beams (beam_directions is empty)", "beam_directions")
    d = np.array([[v.x, v.y, v.z] for v in dirs], dtype=np.float64)
    if not np.all(np.isfinite(d)) or np.any(np.all(d == 0, axis=1)):
        raise fail("beam directions must be finite, non-zero vectors", "beam_directions")
    if beam_count != n_beams:
        raise fail(f"beam_count {beam_count} differs from len(beam_directions) {n_beams}",
                   "image.beam_count")
    if code not in _DTYPE_CODES:
        raise fail(f"unknown dtype code {code} (expected 0-9, DTYPE_UINT8..DTYPE_FLOAT64)",
                   "image.dtype")
    ranges = np.asarray(ranges_in, dtype=np.float64)
    n_ranges = ranges.size
    native = _DTYPE_CODES[code]
    expected = n_ranges * n_beams * native.itemsize
    if raw.size != expected:
        raise fail(
            f"data has {raw.size} bytes, expected {expected} ({n_ranges} ranges x {n_beams} "
            f"beams x {native.itemsize} bytes of {native})", "image.data")
    stored = native.newbyteorder(">" if big else "<")
    values = np.frombuffer(raw.tobytes(), dtype=stored)
    if layout == "range_major":
        arr = values.reshape(n_ranges, n_beams)
    else:
        arr = values.reshape(n_beams, n_ranges).T
    intensity = np.ascontiguousarray(arr, dtype=native)

    bearings, elevation, used, problem = _decode_directions(d, direction_convention)
    if problem is not None:
        raise fail(problem, "beam_directions")
    metadata: dict[str, Any] = {"frame_id": frame_id, "beam_direction_convention": used}
    if np.any(elevation != 0):
        metadata["beam_elevation_rad"] = elevation.tolist()

    widths: NDArray[np.float64] | None = None
    if rx.size == n_beams or rx.size == 1:
        widths = np.broadcast_to(rx, (n_beams,)).copy()
    elif rx.size:
        raise fail(f"has {rx.size} values for {n_beams} beams", "ping_info.rx_beamwidths")
    aperture = None
    if tx.size:
        aperture = float(tx.max())
        if np.any(tx != tx[0]):
            metadata["tx_beamwidths_rad"] = tx.tolist()
    try:
        return SonarFrame(
            intensity=intensity,
            bearings_rad=bearings,
            ranges_m=ranges,
            timestamp_ns=timestamp_ns,
            sound_speed_mps=sound_speed if sound_speed != 0 else None,
            frequency_hz=frequency if frequency != 0 else None,
            beam_widths_rad=widths,
            vertical_aperture_rad=aperture,
            metadata=metadata,
        )
    except FrameValidationError as exc:
        field = {"intensity": "image.data", "bearings_rad": "beam_directions",
                 "ranges_m": "ranges", "beam_widths_rad": "ping_info.rx_beamwidths",
                 "sound_speed_mps": "ping_info.sound_speed",
                 "frequency_hz": "ping_info.frequency",
                 "vertical_aperture_rad": "ping_info.tx_beamwidths"}
        raise fail(str(exc), field.get(exc.field or "")) from None


# ---------------------------------------------------------------------------- writing
class BagWriter:
    """Write a ROS 2 bag of sonar pings and camera images (context manager).

    Each topic gets one connection, created on its first message, with the full message
    definition stored in the bag. The bag is finished (``metadata.yaml`` written) by
    :meth:`close` or on leaving the ``with`` block, also after an exception, so a
    recording interrupted by an error keeps what was written.

    Parameters
    ----------
    path : str or path-like
        Bag directory to create; it must not exist.
    storage : {"mcap", "sqlite3"}, optional
        Storage plugin (MCAP is what current ROS 2 records by default).

    Raises
    ------
    FileExistsError
        If ``path`` exists already.
    ValueError
        If ``storage`` is unknown.

    Examples
    --------
    >>> with BagWriter("dive_bag") as bag:  # doctest: +SKIP
    ...     bag.add_sonar("/sonar/image", frame)
    ...     bag.add_image("/camera/image", rgb, timestamp_ns=frame.timestamp_ns,
    ...                   frame_id="camera")
    """

    def __init__(self, path: str | os.PathLike[str], *, storage: Storage = "mcap") -> None:
        if storage not in _STORAGES:
            raise ValueError(f"storage must be 'mcap' or 'sqlite3', got {storage!r}")
        self.path = Path(path)
        self.storage = storage
        if self.path.exists():
            raise FileExistsError(f"{self.path}: exists already; a bag is written to a new "
                                  "directory")
        self._store = sonar_typestore()
        self._writer = Writer(self.path, version=Writer.VERSION_LATEST,
                              storage_plugin=_STORAGES[storage])
        self._writer.open()
        self._connections: dict[str, tuple[str, Any]] = {}
        self._open = True
        self.message_counts: dict[str, int] = {}

    def _connection(self, topic: str, msgtype: str) -> Any:
        if not self._open:
            raise ValueError(f"{self.path}: bag writer is closed")
        if not isinstance(topic, str) or not topic:
            raise ValueError(f"topic must be a non-empty string, got {topic!r}")
        if topic in self._connections:
            known, conn = self._connections[topic]
            if known != msgtype:
                raise ValueError(f"topic {topic!r} already carries {known}, cannot add {msgtype}")
            return conn
        conn = self._writer.add_connection(topic, msgtype, typestore=self._store)
        self._connections[topic] = (msgtype, conn)
        self.message_counts[topic] = 0
        return conn

    def _write(self, topic: str, msgtype: str, msg: Any, timestamp_ns: int) -> None:
        conn = self._connection(topic, msgtype)
        self._writer.write(conn, int(timestamp_ns), self._store.serialize_cdr(msg, msgtype))
        self.message_counts[topic] += 1

    def add_sonar(self, topic: str, frame: SonarFrame, *, frame_id: str = "sonar",
                  big_endian: bool = False) -> None:
        """Append one sonar ping as ``ProjectedSonarImage`` (see :func:`frame_to_message`).

        The log time is ``frame.timestamp_ns``.
        """
        if not isinstance(frame, SonarFrame):
            raise TypeError(f"frame must be a SonarFrame, got {type(frame).__name__}")
        msg = frame_to_message(frame, frame_id=frame_id, big_endian=big_endian)
        self._write(topic, SONAR_MSGTYPE, msg, frame.timestamp_ns)

    def add_image(self, topic: str, rgb: NDArray[Any], *, timestamp_ns: int,
                  frame_id: str = "camera", encoding: str = "rgb8") -> None:
        """Append one raw camera image as ``sensor_msgs/msg/Image``.

        Parameters
        ----------
        topic : str
        rgb : ndarray of uint8, shape (H, W, 3) or (H, W)
            RGB image (float in [0, 1] is converted as by
            :func:`sonoptic.io.optical.write_image`).
        timestamp_ns : int
            ``header.stamp`` and log time.
        frame_id : str, optional
        encoding : {"rgb8", "bgr8", "mono8"}, optional
            Stored pixel encoding (``mono8`` stores the BT.601 luma).
        """
        img = _check_rgb(rgb)
        pix: NDArray[Any]
        if encoding == "rgb8":
            pix = img
        elif encoding == "bgr8":
            pix = img[:, :, ::-1]
        elif encoding == "mono8":
            pix = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)
        else:
            raise ValueError(f"encoding must be 'rgb8', 'bgr8' or 'mono8', got {encoding!r}")
        pix = np.ascontiguousarray(pix)
        h, w = pix.shape[:2]
        channels = 1 if pix.ndim == 2 else 3
        msg = self._store.types[IMAGE_MSGTYPE](
            header=_header(self._store, timestamp_ns, frame_id),
            height=h, width=w, encoding=encoding, is_bigendian=0, step=w * channels,
            data=pix.reshape(-1),
        )
        self._write(topic, IMAGE_MSGTYPE, msg, timestamp_ns)

    def add_compressed_image(self, topic: str, rgb: NDArray[Any], *, timestamp_ns: int,
                             frame_id: str = "camera", format: str = "jpeg",
                             quality: int = 90) -> None:
        """Append one camera image as ``sensor_msgs/msg/CompressedImage``.

        Parameters
        ----------
        topic : str
        rgb : ndarray of uint8, shape (H, W, 3) or (H, W)
        timestamp_ns : int
            ``header.stamp`` and log time.
        frame_id : str, optional
        format : {"jpeg", "png"}, optional
            Compression (encoded with OpenCV); stored in the ``format`` field.
        quality : int, optional
            JPEG quality 0-100.
        """
        img = _check_rgb(rgb)
        if format not in ("jpeg", "png"):
            raise ValueError(f"format must be 'jpeg' or 'png', got {format!r}")
        if not 0 <= int(quality) <= 100:
            raise ValueError(f"quality must be in [0, 100], got {quality!r}")
        params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if format == "jpeg" else []
        ok, buf = cv2.imencode(".jpg" if format == "jpeg" else ".png",
                               np.ascontiguousarray(img[:, :, ::-1]), params)
        if not ok:
            raise OpticalFormatError(f"{self.path}: OpenCV failed to encode a {format} image")
        msg = self._store.types[COMPRESSED_IMAGE_MSGTYPE](
            header=_header(self._store, timestamp_ns, frame_id), format=format,
            data=np.asarray(buf, dtype=np.uint8).reshape(-1),
        )
        self._write(topic, COMPRESSED_IMAGE_MSGTYPE, msg, timestamp_ns)

    def close(self) -> None:
        """Finish the bag (idempotent)."""
        if self._open:
            self._open = False
            self._writer.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def write_sonar_bag(
    path: str | os.PathLike[str],
    frames: Iterable[SonarFrame],
    *,
    topic: str = "/sonar/image",
    storage: Storage = "mcap",
    frame_id: str = "sonar",
    big_endian: bool = False,
) -> Path:
    """Write sonar frames to a new ROS 2 bag as ``ProjectedSonarImage`` messages.

    Parameters
    ----------
    path : str or path-like
        Bag directory to create (must not exist).
    frames : iterable of SonarFrame
    topic : str, optional
    storage : {"mcap", "sqlite3"}, optional
    frame_id : str, optional
        ``header.frame_id`` of every message.
    big_endian : bool, optional
        Store the image data big-endian.

    Returns
    -------
    pathlib.Path
        ``path``.

    Notes
    -----
    See the module notes for what survives exactly (ranges, sound speed, frequency and
    beam widths pass through float32; metadata is not stored).
    """
    with BagWriter(path, storage=storage) as bag:
        for frame in frames:
            bag.add_sonar(topic, frame, frame_id=frame_id, big_endian=big_endian)
    return Path(path)


# ---------------------------------------------------------------------------- reading
def _storage_files(path: Path) -> list[Path]:
    """The ``.mcap`` / ``.db3`` files of a bag (``path`` itself if it is a file)."""
    if path.is_file():
        return [path]
    try:
        return sorted(p for p in path.iterdir() if p.suffix in (".mcap", ".db3"))
    except OSError:
        return []


def _storage_name(path: Path) -> str:
    files = _storage_files(path)
    return ", ".join(str(f) for f in files) if files else str(path)


def _repair_hint(path: Path) -> str:
    """What to try on a damaged bag, by storage format."""
    suffixes = {f.suffix for f in _storage_files(path)}
    hints = []
    if ".mcap" in suffixes:
        hints.append("an MCAP file cut short (recording interrupted or file truncated) may "
                     "be rescued with `mcap recover` and then `ros2 bag reindex`")
    if ".db3" in suffixes:
        hints.append("a damaged sqlite3 file may be partly rescued with `sqlite3 <file> "
                     "\".recover\"` and then `ros2 bag reindex`")
    return "; ".join(hints)


def _damaged(path: Path, what: str, exc: BaseException) -> SonarFormatError:
    """A SonarFormatError for a storage-level failure, naming the storage file."""
    text = str(exc) or type(exc).__name__
    hint = _repair_hint(path)
    return SonarFormatError(path, f"{what}: {_storage_name(path)}: {text}"
                            + (f" ({hint})" if hint else ""))


def _open_reader(path: Path) -> AnyReader:
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such bag directory or file")
    try:
        reader = AnyReader([path], default_typestore=sonar_typestore())
        reader.open()
    except FileNotFoundError as exc:
        raise SonarFormatError(path, f"not a ROS 2 bag: {exc}") from None
    except Exception as exc:  # rosbags (and apsw, mcap) raise several unrelated types
        raise _damaged(path, "cannot open bag", exc) from None
    return reader


def _messages(reader: AnyReader, conns: list[Any], path: Path, topic: str, *,
              first: int = 0, start: int | None = None, stop: int | None = None
              ) -> Iterator[tuple[Any, int, bytes]]:
    """``reader.messages`` with storage errors turned into :class:`SonarFormatError`.

    The error names the bag, its storage file, the topic and the index of the message
    that could not be read (``first`` is the index of the first message yielded).
    """
    index = first
    try:
        for item in reader.messages(conns, start=start, stop=stop):
            yield item
            index += 1
    except SonarFormatError:
        raise
    except Exception as exc:  # apsw.CorruptError, rosbags ReaderError, struct.error, ...
        raise _damaged(path, f"cannot read message {index} on topic {topic}", exc) from None


def bag_topics(path: str | os.PathLike[str]) -> dict[str, str]:
    """Topics of a bag and their message types, ``{topic: msgtype}``, sorted by topic."""
    p = Path(path)
    reader = _open_reader(p)
    try:
        return {c.topic: c.msgtype for c in sorted(reader.connections, key=lambda c: c.topic)}
    finally:
        reader.close()


def sonar_topics(path: str | os.PathLike[str]) -> list[str]:
    """The ``ProjectedSonarImage`` topics of a bag (either package name), sorted."""
    return sorted(t for t, m in bag_topics(path).items() if m in _SONAR_MSGTYPES)


def _describe(topics: dict[str, str]) -> str:
    return ", ".join(f"{t} ({m})" for t, m in sorted(topics.items())) or "none"


class RosbagSonarFile(SonarSource):
    """Lazy reader of the ``ProjectedSonarImage`` messages of one topic of a ROS 2 bag.

    Opening lists the messages of the topic (their log times); ``reader[i]`` reads and
    decodes message ``i`` only, iterating streams the topic in one pass. Frames come in
    log-time order.

    Parameters
    ----------
    path : str or path-like
        Bag directory (or a single ``.mcap`` / ``.db3`` file).
    topic : str, optional
        Sonar topic. Defaults to the only ``ProjectedSonarImage`` topic of the bag.
    layout : {"range_major", "beam_major"}, optional
        Order of ``image.data``; the default is the documented convention (beam index
        fastest). See the module notes.
    direction_convention : {"auto", "z_forward", "x_forward"}, optional
        Frame of ``beam_directions``, as in :func:`message_to_frame` (``"auto"`` tells
        sonoptic's Z-forward vectors from the X-forward ones of Gazebo plugins).

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    SonarFormatError
        If the bag cannot be opened, has no or several sonar topics and ``topic`` is not
        given (the message lists the topics), or ``topic`` is absent or carries another
        message type. Messages that do not decode raise it when read.
    """

    format = "ros2bag"

    def __init__(self, path: str | os.PathLike[str], *, topic: str | None = None,
                 layout: Layout = "range_major",
                 direction_convention: DirectionConvention = "auto") -> None:
        super().__init__(Path(path))
        _check_layout(layout)
        _check_convention(direction_convention)
        self.layout = layout
        self.direction_convention = direction_convention
        self._reader: AnyReader | None = _open_reader(self.path)
        try:
            self._select(topic)
            self._times = [t for _, t, _ in _messages(self._reader, self._conns, self.path,
                                                      self.topic)]
        except BaseException:
            self.close()
            raise
        # k-th message among those with the same log time, for random access.
        self._rank: list[int] = []
        seen: dict[int, int] = {}
        for t in self._times:
            self._rank.append(seen.get(t, 0))
            seen[t] = seen.get(t, 0) + 1

    def _select(self, topic: str | None) -> None:
        assert self._reader is not None
        all_topics = {c.topic: c.msgtype for c in self._reader.connections}
        sonar = sorted({t for t, m in all_topics.items() if m in _SONAR_MSGTYPES})
        if topic is None:
            if not sonar:
                raise SonarFormatError(self.path, "no ProjectedSonarImage topic in the bag; "
                                       f"topics: {_describe(all_topics)}")
            if len(sonar) > 1:
                raise SonarFormatError(self.path, "several ProjectedSonarImage topics, choose "
                                       f"one with topic=: {', '.join(sonar)}")
            topic = sonar[0]
        elif topic not in all_topics:
            raise SonarFormatError(self.path, f"no topic {topic!r} in the bag; topics: "
                                   f"{_describe(all_topics)}")
        elif all_topics[topic] not in _SONAR_MSGTYPES:
            raise SonarFormatError(self.path, f"topic {topic!r} carries {all_topics[topic]}, "
                                   f"not {SONAR_MSGTYPE}")
        self.topic: str = topic
        self._conns = [c for c in self._reader.connections if c.topic == topic]

    def __len__(self) -> int:
        return len(self._times)

    def _decode(self, index: int, conn: Any, raw: bytes) -> SonarFrame:
        assert self._reader is not None
        where = f"message {index} on topic {self.topic}"
        try:
            msg = self._reader.deserialize(raw, conn.msgtype)
        except Exception as exc:  # rosbags' CDR decoder raises plain exceptions
            raise SonarFormatError(self.path, f"{where}: cannot deserialize: {exc}") from None
        frame = message_to_frame(msg, layout=self.layout,
                                 direction_convention=self.direction_convention,
                                 path=self.path, where=where)
        meta = frame.metadata
        assert isinstance(meta, dict)  # SonarFrame keeps its own dict copy
        meta["topic"] = self.topic
        meta["log_time_ns"] = self._times[index]
        return frame

    def _read(self, index: int) -> SonarFrame:
        if self._reader is None:
            raise ValueError(f"{self.path}: reader is closed")
        t, k = self._times[index], self._rank[index]
        for j, (conn, _, raw) in enumerate(_messages(self._reader, self._conns, self.path,
                                                      self.topic, first=index - k,
                                                      start=t, stop=t + 1)):
            if j == k:
                return self._decode(index, conn, raw)
        raise SonarFormatError(self.path, f"message {index} on topic {self.topic} vanished")

    def __iter__(self) -> Iterator[SonarFrame]:
        if self._reader is None:
            raise ValueError(f"{self.path}: reader is closed")
        for i, (conn, _, raw) in enumerate(_messages(self._reader, self._conns, self.path,
                                                      self.topic)):
            yield self._decode(i, conn, raw)

    def info(self) -> dict[str, Any]:
        out = super().info()
        out["topic"] = self.topic
        return out

    def close(self) -> None:
        """Close the bag."""
        if self._reader is not None:
            reader, self._reader = self._reader, None
            reader.close()


def open_rosbag(path: str | os.PathLike[str], *, topic: str | None = None,
                layout: Layout = "range_major",
                direction_convention: DirectionConvention = "auto") -> RosbagSonarFile:
    """Open the sonar topic of a ROS 2 bag; same as :class:`RosbagSonarFile`."""
    return RosbagSonarFile(path, topic=topic, layout=layout,
                           direction_convention=direction_convention)


_RAW_ENCODINGS = {
    # encoding: (channels, dtype, channel order)
    "rgb8": (3, np.uint8, "rgb"), "bgr8": (3, np.uint8, "bgr"),
    "rgba8": (4, np.uint8, "rgb"), "bgra8": (4, np.uint8, "bgr"),
    "mono8": (1, np.uint8, "rgb"), "8uc1": (1, np.uint8, "rgb"),
    "8uc3": (3, np.uint8, "bgr"), "8uc4": (4, np.uint8, "bgr"),
    "rgb16": (3, np.uint16, "rgb"), "bgr16": (3, np.uint16, "bgr"),
    "rgba16": (4, np.uint16, "rgb"), "bgra16": (4, np.uint16, "bgr"),
    "mono16": (1, np.uint16, "rgb"), "16uc1": (1, np.uint16, "rgb"),
}


def _decode_raw_image(msg: Any, source: str) -> NDArray[np.uint8]:
    enc = str(msg.encoding).lower()
    if enc not in _RAW_ENCODINGS:
        raise OpticalFormatError(
            f"{source}: unsupported encoding {msg.encoding!r} (supported: "
            f"{', '.join(sorted(_RAW_ENCODINGS))})")
    channels, dtype, order = _RAW_ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    itemsize = np.dtype(dtype).itemsize
    row = w * channels * itemsize
    data = np.asarray(msg.data, dtype=np.uint8)
    if step < row or data.size < step * h:
        raise OpticalFormatError(
            f"{source}: {data.size} data bytes, step {step}, too small for {w}x{h} {enc}")
    rows = data[: step * h].reshape(h, step)[:, :row]
    dt = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    pix = np.frombuffer(np.ascontiguousarray(rows).tobytes(), dtype=dt).astype(dtype)
    pix = pix.reshape(h, w, channels)
    return to_rgb8(pix, channel_order=order, source=source)


def read_images(path: str | os.PathLike[str], topic: str
                ) -> Iterator[tuple[int, NDArray[np.uint8]]]:
    """Yield ``(timestamp_ns, rgb)`` for the camera images of one topic of a bag.

    Parameters
    ----------
    path : str or path-like
        Bag directory (or a single ``.mcap`` / ``.db3`` file).
    topic : str
        A ``sensor_msgs/msg/Image`` or ``sensor_msgs/msg/CompressedImage`` topic.

    Yields
    ------
    timestamp_ns : int
        ``header.stamp`` of the message.
    rgb : ndarray of uint8, shape (H, W, 3)
        Decoded as by :func:`sonoptic.io.optical.to_rgb8` (grey -> 3 channels, alpha
        dropped, 16 bit -> ``round(v / 257)``). Raw encodings: rgb8, bgr8, rgba8, bgra8,
        mono8, 8UC1/3/4 (taken as BGR), and their 16-bit forms; compressed: whatever
        OpenCV decodes (JPEG, PNG, ...).

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    SonarFormatError
        If the bag cannot be opened, or ``topic`` is absent or not an image topic
        (raised by the call itself, before iteration).
    OpticalFormatError
        If an image has an unsupported encoding or does not decode (raised while
        iterating).
    """
    p = Path(path)
    reader = _open_reader(p)
    try:
        topics = {c.topic: c.msgtype for c in reader.connections}
        if topic not in topics:
            raise SonarFormatError(p, f"no topic {topic!r} in the bag; topics: "
                                   f"{_describe(topics)}")
        if topics[topic] not in (IMAGE_MSGTYPE, COMPRESSED_IMAGE_MSGTYPE):
            raise SonarFormatError(p, f"topic {topic!r} carries {topics[topic]}, not "
                                   f"{IMAGE_MSGTYPE} or {COMPRESSED_IMAGE_MSGTYPE}")
    except BaseException:
        reader.close()
        raise
    return _iter_images(reader, p, topic)


def _iter_images(reader: AnyReader, p: Path, topic: str
                 ) -> Iterator[tuple[int, NDArray[np.uint8]]]:
    try:
        conns = [c for c in reader.connections if c.topic == topic]
        for i, (conn, _, raw) in enumerate(_messages(reader, conns, p, topic)):
            source = f"{p}: message {i} on topic {topic}"
            try:
                msg: Any = reader.deserialize(raw, conn.msgtype)
            except Exception as exc:  # rosbags' CDR decoder raises plain exceptions
                raise OpticalFormatError(f"{source}: cannot deserialize: {exc}") from None
            if conn.msgtype == IMAGE_MSGTYPE:
                rgb = _decode_raw_image(msg, source)
            else:
                buf = np.asarray(msg.data, dtype=np.uint8)
                decoded = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
                if decoded is None:
                    raise OpticalFormatError(
                        f"{source}: OpenCV cannot decode the {msg.format!r} image "
                        f"({buf.size} bytes)")
                rgb = to_rgb8(decoded, source=source)
            yield header_stamp_ns(msg.header), rgb
    finally:
        reader.close()
