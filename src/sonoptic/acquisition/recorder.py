"""Crash-safe recording of a rig to a ROS 2 bag (MCAP storage, written with ``rosbags``).

Topics (``<name>`` is the source name):

====================================== ===================================================
``/<camera>/image_raw/compressed``     ``sensor_msgs/msg/CompressedImage``, JPEG
                                       (``images="jpeg"`` or ``"both"``)
``/<camera>/image_raw``                ``sensor_msgs/msg/Image``, ``rgb8`` (``"raw"``/``"both"``)
``/<sonar>/image``                     ``marine_acoustic_msgs/msg/ProjectedSonarImage``
                                       (see :mod:`sonoptic.io.rosbag`)
``/rig/lights``                        ``sensor_msgs/msg/JointState``: ``name`` = lights,
                                       ``position`` = level 0..1 now output,
                                       ``effort`` = commanded level
``/rig/tilt``                          ``sensor_msgs/msg/JointState``: ``name`` = tilt
                                       servos, ``position`` = angle now (rad, REP-103),
                                       ``effort`` = commanded angle (rad)
``/rig/devices``                       ``std_msgs/msg/String``: JSON list of every
                                       :class:`~sonoptic.acquisition.devices.DeviceState`
``/rig/description``                   ``std_msgs/msg/String``: the rig (JSON), first
                                       message of every file
``/rig/calibration``                   ``std_msgs/msg/String``: the rig calibration file's
                                       text, first message of every file (when given)
``/sonoptic/markers``                  ``std_msgs/msg/String``: JSON markers (points of
                                       interest) from :meth:`Recorder.write_marker`
====================================== ===================================================

Log time = ``header.stamp`` = capture time of the sample.

Threads and queues
------------------
:meth:`Recorder.write` only puts the sample in a bounded queue (capture threads never
wait on encoding or the disk); ``encode_threads`` workers JPEG-encode and serialize
(OpenCV and the CDR serializer release the GIL for the heavy parts) and append to the
bag under a lock. When the queue is full the sample is dropped and counted
(:attr:`RecorderStatus.dropped`).

Crash safety
------------
``rosbags`` collects messages in an in-memory MCAP chunk and writes it when it passes
1 MiB. The recorder also closes the chunk and flushes (and ``fsync`` s) the file every
``flush_interval_s`` (0.5 s), so after ``kill -9`` or a power cut at most the last
``flush_interval_s`` plus what was still in the queue is lost. The cut file lacks its
MCAP summary and the bag its ``metadata.yaml``: :func:`recover_bag` (run automatically by
:func:`sonoptic.acquisition.replay.open_recording`) rebuilds both, reading the file
sequentially as ``mcap recover`` does.

Layout and splitting
--------------------
``BAG/`` is one rosbag2 bag. A file being written lives in ``BAG/_part_NNNN/``; when it
is closed (end of recording, or a split by ``split_size_mb`` / ``split_duration_s``) it
becomes ``BAG/BAG_NNNN.mcap`` and ``BAG/metadata.yaml`` is rewritten to list every file,
so ``ros2 bag``, ``rosbags`` and sonoptic read the bag as one.

Failures
--------
An unwritable or existing path raises :class:`~sonoptic.acquisition.errors.RecorderError`
from :meth:`Recorder.start`. A write error (disk full: ``ENOSPC``, quota, I/O error) or free
space falling below ``min_free_mb`` stops recording at once: :attr:`Recorder.error` is
set, ``on_error`` callbacks run, later samples are refused, and what was written is closed
(or left for :func:`recover_bag` when even that fails).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import yaml
from rosbags.rosbag2 import StoragePlugin, Writer

from sonoptic.acquisition.devices import DeviceState
from sonoptic.acquisition.errors import RecorderError
from sonoptic.acquisition.source import FrameQueue, Sample, Source
from sonoptic.io.rosbag import (
    COMPRESSED_IMAGE_MSGTYPE,
    IMAGE_MSGTYPE,
    SONAR_MSGTYPE,
    frame_to_message,
    sonar_typestore,
)

__all__ = [
    "DESCRIPTION_TOPIC",
    "CALIBRATION_TOPIC",
    "DEVICES_TOPIC",
    "JOINT_STATE_MSGTYPE",
    "LIGHTS_TOPIC",
    "MARKER_TOPIC",
    "STRING_MSGTYPE",
    "TILT_TOPIC",
    "RecoveryReport",
    "Recorder",
    "RecorderStatus",
    "camera_topic",
    "needs_recovery",
    "recording_pid",
    "recover_bag",
    "sonar_topic",
]

JOINT_STATE_MSGTYPE = "sensor_msgs/msg/JointState"
STRING_MSGTYPE = "std_msgs/msg/String"
LIGHTS_TOPIC = "/rig/lights"
TILT_TOPIC = "/rig/tilt"
DEVICES_TOPIC = "/rig/devices"
DESCRIPTION_TOPIC = "/rig/description"
CALIBRATION_TOPIC = "/rig/calibration"
MARKER_TOPIC = "/sonoptic/markers"

ImageMode = Literal["jpeg", "raw", "both"]
#: File in a bag directory while a recorder writes it (holds the recorder's process id).
PID_FILE = "_recording.pid"


def camera_topic(name: str, *, compressed: bool = True) -> str:
    """Topic of camera ``name`` (``/camera1/image_raw/compressed`` or ``.../image_raw``)."""
    return f"/{name}/image_raw/compressed" if compressed else f"/{name}/image_raw"


def sonar_topic(name: str) -> str:
    """Topic of sonar ``name`` (``/sonar/image``)."""
    return f"/{name}/image"


@dataclass(frozen=True)
class RecorderStatus:
    """A snapshot of a recording.

    Attributes
    ----------
    path : str
    state : {"idle", "recording", "stopped", "failed"}
    elapsed_s : float
    messages : dict
        Messages written per topic.
    bytes_written : int
        Bytes in the bag's files so far.
    write_rate_mbps : float
        Mean write rate, MB/s (10^6 bytes).
    dropped : int
        Samples refused because the queue was full (or after a failure).
    queued : int
        Samples waiting to be written.
    files : list of str
        Finished files of the bag.
    error : str or None
    """

    path: str
    state: str
    elapsed_s: float
    messages: dict[str, int]
    bytes_written: int
    write_rate_mbps: float
    dropped: int
    queued: int
    files: list[str]
    error: str | None

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass
class _Part:
    index: int
    dir: Path
    writer: Writer
    conns: dict[str, Any] = field(default_factory=dict)
    started: float = 0.0
    messages: int = 0


class Recorder:
    """Record samples and device states to a new ROS 2 bag (see the module notes).

    Parameters
    ----------
    path : str or path-like
        Bag directory to create (must not exist; its parent must be writable).
    images : {"jpeg", "raw", "both"}
        Camera storage: ``CompressedImage`` (JPEG), raw ``Image`` or both.
    jpeg_quality : int
        0-100 (default 90). Samples that carry ``meta["jpeg"]`` are stored as they are.
    split_size_mb, split_duration_s : float, optional
        Start a new file of the bag when the current one reaches this size / duration.
    flush_interval_s : float
        Close the MCAP chunk and flush the file this often (the crash-loss bound).
    fsync : bool
        ``os.fsync`` after each flush (survives power loss, not only process death).
    queue_size : int
        Samples that may wait for the encoder threads.
    encode_threads : int
        Threads that encode and write.
    min_free_mb : float
        Stop (cleanly) when the file system has less free space than this.
    description : mapping, optional
        Rig description stored on ``/rig/description`` (JSON).
    calibration : str, optional
        Text of the rig calibration file, stored on ``/rig/calibration``.
    on_error : callable, optional
        ``on_error(message)``, called once (from a recorder thread) when recording fails.

    Examples
    --------
    >>> rec = Recorder("dive_001").start()            # doctest: +SKIP
    >>> rec.attach(rig.sources.values())  # every sample of every source  # doctest: +SKIP
    >>> rec.write_devices(rig.device_states().values())   # doctest: +SKIP
    >>> rec.stop()                                    # -> RecorderStatus  # doctest: +SKIP
    """

    def __init__(self, path: str | os.PathLike[str], *, images: ImageMode = "jpeg",
                 jpeg_quality: int = 90, split_size_mb: float | None = None,
                 split_duration_s: float | None = None, flush_interval_s: float = 0.5,
                 fsync: bool = True, queue_size: int = 64, encode_threads: int = 2,
                 min_free_mb: float = 100.0, description: Mapping[str, Any] | None = None,
                 calibration: str | None = None,
                 on_error: Callable[[str], None] | None = None) -> None:
        if images not in ("jpeg", "raw", "both"):
            raise ValueError(f"images must be 'jpeg', 'raw' or 'both', got {images!r}")
        if not 0 <= int(jpeg_quality) <= 100:
            raise ValueError(f"jpeg_quality must be in [0, 100], got {jpeg_quality!r}")
        for key, v in (("split_size_mb", split_size_mb), ("split_duration_s", split_duration_s)):
            if v is not None and not v > 0:
                raise ValueError(f"{key} must be > 0, got {v!r}")
        if not flush_interval_s > 0:
            raise ValueError(f"flush_interval_s must be > 0, got {flush_interval_s!r}")
        self.path = Path(path)
        self.images: ImageMode = images
        self.jpeg_quality = int(jpeg_quality)
        self.split_bytes = None if split_size_mb is None else int(split_size_mb * 1e6)
        self.split_duration_s = split_duration_s
        self.flush_interval_s = float(flush_interval_s)
        self.fsync = bool(fsync)
        self.encode_threads = max(1, int(encode_threads))
        self.min_free_bytes = int(min_free_mb * 1e6)
        self.description = dict(description or {})
        self.calibration = calibration
        self._on_error = [on_error] if on_error else []
        self._queue = FrameQueue(max(1, int(queue_size)), name="recorder")
        self._store = sonar_typestore()
        self._lock = threading.Lock()       # the bag writer
        self._state = "idle"
        self.error: str | None = None
        self._refused = 0
        self._counts: dict[str, int] = {}
        self._done_bytes = 0
        self._files: list[str] = []
        self._parts_meta: list[dict[str, Any]] = []
        self._part: _Part | None = None
        self._next_index = 0
        self._last_flush = 0.0
        self._t0 = 0.0
        self._t_end: float | None = None
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self._attached: list[Source] = []
        #: Samples that could not be encoded (e.g. a frame OpenCV cannot JPEG-encode).
        self.sample_errors = 0
        self.last_sample_error: str | None = None

    # ------------------------------------------------------------- public
    def start(self) -> Recorder:
        """Create the bag and start the writer threads.

        Raises
        ------
        RecorderError
            If the path exists, its parent is missing or not writable, or the disk has
            less than ``min_free_mb`` free.
        """
        if self._state != "idle":
            raise RecorderError(f"{self.path}: recorder already started")
        if self.path.exists():
            raise RecorderError(f"{self.path}: exists already; a recording goes to a new "
                                "directory")
        parent = self.path.absolute().parent
        if not parent.is_dir():
            raise RecorderError(f"{self.path}: cannot record, directory {parent} does not exist")
        if not os.access(parent, os.W_OK | os.X_OK):
            raise RecorderError(f"{self.path}: cannot record, directory {parent} is not "
                                "writable")
        free = shutil.disk_usage(parent).free
        if free < self.min_free_bytes:
            raise RecorderError(f"{self.path}: cannot record, only {free / 1e6:.0f} MB free "
                                f"on {parent} (min_free_mb {self.min_free_bytes / 1e6:g})")
        try:
            self.path.mkdir()
            (self.path / PID_FILE).write_text(f"{os.getpid()}\n", encoding="utf-8")
            self._open_part()
        except OSError as exc:
            shutil.rmtree(self.path, ignore_errors=True)
            raise RecorderError(f"{self.path}: cannot record: {exc}") from None
        self._t0 = time.monotonic()
        self._last_flush = self._t0
        self._state = "recording"
        for k in range(self.encode_threads):
            t = threading.Thread(target=self._work, name=f"recorder-{k}", daemon=True)
            t.start()
            self._threads.append(t)
        t = threading.Thread(target=self._monitor, name="recorder-monitor", daemon=True)
        t.start()
        self._threads.append(t)
        return self

    def add_error_callback(self, callback: Callable[[str], None]) -> None:
        self._on_error.append(callback)

    @property
    def recording(self) -> bool:
        return self._state == "recording"

    @property
    def state(self) -> str:
        return self._state

    def write(self, sample: Sample) -> bool:
        """Queue one camera or sonar sample (never blocks). False when refused/dropped."""
        if self._state != "recording":
            self._refused += 1
            return False
        return self._queue.put(("sample", sample))

    def write_devices(self, states: Iterable[DeviceState], *,
                      timestamp_ns: int | None = None) -> bool:
        """Queue the device states (lights, tilt) of one instant."""
        if self._state != "recording":
            return False
        ts = time.time_ns() if timestamp_ns is None else int(timestamp_ns)
        return self._queue.put(("devices", (ts, list(states))))

    def write_marker(self, payload: Mapping[str, Any], *, timestamp_ns: int | None = None,
                     topic: str = MARKER_TOPIC) -> int:
        """Write a marker (a point of interest: JSON ``payload``) into the bag at once.

        Unlike samples it is not queued: when this returns it is in the bag (and on disk
        after the next flush, within ``flush_interval_s``).

        Returns
        -------
        int
            The marker's timestamp (ns).

        Raises
        ------
        RecorderError
            If not recording (stopped or failed; the message says why).
        TypeError
            If ``payload`` is not JSON-serializable.
        """
        ts = time.time_ns() if timestamp_ns is None else int(timestamp_ns)
        text = json.dumps(dict(payload), sort_keys=True)
        msg = self._store.types[STRING_MSGTYPE](data=text)
        raw = self._store.serialize_cdr(msg, STRING_MSGTYPE)
        with self._lock:
            if self._state != "recording" or self._part is None:
                raise RecorderError(f"{self.path}: not recording ({self._state}"
                                    + (f": {self.error}" if self.error else "") + ")")
            try:
                self._write_raw([(topic, STRING_MSGTYPE, raw, ts)])
            except OSError as exc:
                self._fail(f"{self.path}: write failed, recording stopped: {exc}")
                raise RecorderError(self.error or str(exc)) from None
        return ts

    def attach(self, sources: Iterable[Source]) -> Recorder:
        """Record every later sample of these sources (through a non-blocking listener)."""
        for src in sources:
            src.add_listener(self._listener)
            self._attached.append(src)
        return self

    def _listener(self, sample: Sample) -> None:
        if self._state == "recording":
            self.write(sample)

    def status(self) -> RecorderStatus:
        """A snapshot (callable from any thread)."""
        with self._lock:
            counts = dict(self._counts)
            cur = 0
            if self._part is not None:
                cur = self._part_size(self._part)
            total = self._done_bytes + cur
            files = list(self._files)
        end = self._t_end if self._t_end is not None else time.monotonic()
        elapsed = max(end - self._t0, 0.0) if self._t0 else 0.0
        rate = total / 1e6 / elapsed if elapsed > 0 else 0.0
        return RecorderStatus(str(self.path), self._state, elapsed, counts, total, rate,
                              self._queue.dropped + self._refused, len(self._queue), files,
                              self.error)

    def stop(self, *, timeout: float = 30.0) -> RecorderStatus:
        """Write what is queued, close the bag and return the final status (idempotent).

        A recording that failed is not raised here: see :attr:`error` / the status.
        """
        if self._state == "recording":
            self._state = "stopping"
        self._queue.close()
        deadline = time.monotonic() + timeout
        for t in self._threads:
            t.join(max(deadline - time.monotonic(), 0.1))
        self._threads = []
        with self._lock:
            if self._part is not None:
                self._close_part()
        if self._state == "stopping":
            self._state = "stopped"
        if self._t_end is None:
            self._t_end = time.monotonic()
        if self._part is None:
            with contextlib.suppress(OSError):
                (self.path / PID_FILE).unlink()
        return self.status()

    def __enter__(self) -> Recorder:
        return self.start() if self._state == "idle" else self

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    # ------------------------------------------------------------- parts
    def _open_part(self) -> None:
        idx = self._next_index
        self._next_index += 1
        pdir = self.path / f"_part_{idx:04d}"
        writer = Writer(pdir, version=Writer.VERSION_LATEST, storage_plugin=StoragePlugin.MCAP)
        writer.set_custom_data("sonoptic.recorder", "sonoptic.acquisition")
        writer.open()
        self._part = _Part(idx, pdir, writer, started=time.monotonic())
        ts = time.time_ns()
        desc = json.dumps(self.description, default=str, sort_keys=True)
        self._put(DESCRIPTION_TOPIC, STRING_MSGTYPE,
                  self._store.types[STRING_MSGTYPE](data=desc), ts)
        if self.calibration is not None:
            self._put(CALIBRATION_TOPIC, STRING_MSGTYPE,
                      self._store.types[STRING_MSGTYPE](data=self.calibration), ts)
        fd = self._flush()
        if fd is not None:
            os.close(fd)

    @staticmethod
    def _part_size(part: _Part) -> int:
        storage: Any = part.writer.storage
        try:
            return int(storage.bio.tell()) + int(storage.chunk.bio.tell())
        except (AttributeError, ValueError, OSError):
            return 0

    def _close_part(self) -> None:
        part, self._part = self._part, None
        if part is None:
            return
        size = self._part_size(part)
        try:
            part.writer.close()
        except Exception as exc:  # noqa: BLE001 - e.g. ENOSPC while writing the summary
            with contextlib.suppress(Exception):
                part.writer.abort()
            self._fail(f"{self.path}: closing {part.dir.name} failed: {exc}; the file is "
                       "kept for recover_bag()")
            return
        try:
            meta = _finish_part(self.path, part.dir)
        except OSError as exc:
            self._fail(f"{self.path}: finishing {part.dir.name} failed: {exc}")
            return
        self._done_bytes += size
        self._parts_meta.append(meta)
        self._files.append(meta["relative_file_paths"][0])
        try:
            _write_metadata(self.path, self._parts_meta)
        except OSError as exc:
            self._fail(f"{self.path}: writing metadata.yaml failed: {exc}")

    def _put(self, topic: str, msgtype: str, msg: Any, ts: int) -> None:
        """Serialize and append (caller holds the lock or is the only writer)."""
        part = self._part
        if part is None:
            return
        conn = part.conns.get(topic)
        if conn is None:
            conn = part.writer.add_connection(topic, msgtype, typestore=self._store)
            part.conns[topic] = conn
        part.writer.write(conn, int(ts), self._store.serialize_cdr(msg, msgtype))
        part.messages += 1
        self._counts[topic] = self._counts.get(topic, 0) + 1

    def _flush(self) -> int | None:
        """Close the pending chunk and hand the file to the OS (caller holds the lock).

        Returns a duplicate of the file descriptor for :func:`os.fsync` *outside* the lock
        (the caller closes it), or ``None``; so a slow disk stalls only the monitor thread,
        never the encoders.
        """
        part = self._part
        if part is None:
            return None
        storage: Any = part.writer.storage
        if storage is None:
            return None
        if storage.chunk.bio.tell():
            storage.close_chunk()
        storage.bio.flush()
        self._last_flush = time.monotonic()
        return os.dup(storage.bio.fileno()) if self.fsync else None

    def _sync(self, fd: int | None) -> None:
        if fd is None:
            return
        try:
            os.fsync(fd)
        finally:
            os.close(fd)

    def _fail(self, message: str) -> None:
        first = self.error is None
        if first:
            self.error = message
        self._state = "failed"
        if self._t_end is None:
            self._t_end = time.monotonic()
        self._queue.close()
        if first:
            for cb in self._on_error:
                with contextlib.suppress(Exception):
                    cb(message)

    # ------------------------------------------------------------- threads
    def _messages_of(self, kind: str, item: Any) -> list[tuple[str, str, Any, int]]:
        types = self._store.types
        if kind == "devices":
            ts, states = item
            stamp = _stamp(types, ts)
            out = []
            lights = [s for s in states if s.kind == "light"]
            tilts = [s for s in states if s.kind == "tilt"]
            js = types[JOINT_STATE_MSGTYPE]
            hdr = types["std_msgs/msg/Header"]
            if lights:
                out.append((LIGHTS_TOPIC, JOINT_STATE_MSGTYPE, js(
                    header=hdr(stamp=stamp, frame_id="rig"), name=[s.name for s in lights],
                    position=np.array([s.value for s in lights], dtype=np.float64),
                    velocity=np.zeros(0), effort=np.array([s.target for s in lights],
                                                          dtype=np.float64)), ts))
            if tilts:
                out.append((TILT_TOPIC, JOINT_STATE_MSGTYPE, js(
                    header=hdr(stamp=stamp, frame_id="rig"), name=[s.name for s in tilts],
                    position=np.radians([s.value for s in tilts]).astype(np.float64),
                    velocity=np.zeros(0), effort=np.radians([s.target for s in tilts])
                    .astype(np.float64)), ts))
            out.append((DEVICES_TOPIC, STRING_MSGTYPE, types[STRING_MSGTYPE](
                data=json.dumps([s.as_dict() for s in states])), ts))
            return out
        sample: Sample = item
        ts = sample.timestamp_ns
        hdr = types["std_msgs/msg/Header"](stamp=_stamp(types, ts), frame_id=sample.source)
        if sample.kind == "sonar":
            return [(sonar_topic(sample.source), SONAR_MSGTYPE,
                     frame_to_message(sample.frame, frame_id=sample.source), ts)]
        out = []
        img = sample.image
        if self.images in ("jpeg", "both"):
            jpeg = sample.meta.get("jpeg")
            if jpeg is None:
                ok, buf = cv2.imencode(".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR),
                                       [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
                if not ok:
                    raise RecorderError(f"OpenCV could not JPEG-encode a frame of "
                                        f"{sample.source}")
                data = np.asarray(buf, dtype=np.uint8).reshape(-1)
            else:
                data = np.frombuffer(bytes(jpeg), dtype=np.uint8)
            out.append((camera_topic(sample.source), COMPRESSED_IMAGE_MSGTYPE,
                        types[COMPRESSED_IMAGE_MSGTYPE](header=hdr, format="jpeg", data=data),
                        ts))
        if self.images in ("raw", "both"):
            h, w = img.shape[:2]
            out.append((camera_topic(sample.source, compressed=False), IMAGE_MSGTYPE,
                        types[IMAGE_MSGTYPE](header=hdr, height=h, width=w, encoding="rgb8",
                                             is_bigendian=0, step=w * 3,
                                             data=np.ascontiguousarray(img).reshape(-1)), ts))
        return out

    def _work(self) -> None:
        while True:
            item = self._queue.get(0.25)
            if item is None:
                if self._queue.closed:
                    return
                continue
            if self._state == "failed":
                self._refused += 1
                continue
            kind, payload = item
            try:
                msgs = self._messages_of(kind, payload)
                raws = [(t, m, self._store.serialize_cdr(msg, m), ts) for t, m, msg, ts in msgs]
            except Exception as exc:  # noqa: BLE001 - one bad sample must not stop recording
                self.sample_errors += 1
                self.last_sample_error = f"{type(exc).__name__}: {exc}"
                continue
            with self._lock:
                if self._part is None or self._state == "failed":
                    continue
                try:
                    self._write_raw(raws)
                except Exception as exc:  # noqa: BLE001 - OSError (disk) or a writer error
                    self._fail(f"{self.path}: write failed, recording stopped: {exc}")
                    with contextlib.suppress(Exception):
                        if self._part is not None:
                            self._part.writer.abort()
                    self._part = None

    def _write_raw(self, raws: Sequence[tuple[str, str, bytes, int]]) -> None:
        part = self._part
        assert part is not None
        for topic, msgtype, raw, ts in raws:
            conn = part.conns.get(topic)
            if conn is None:
                conn = part.writer.add_connection(topic, msgtype, typestore=self._store)
                part.conns[topic] = conn
            part.writer.write(conn, int(ts), raw)
            part.messages += 1
            self._counts[topic] = self._counts.get(topic, 0) + 1

    def _monitor(self) -> None:
        while not self._stop.wait(0.1):
            fd: int | None = None
            if self._state not in ("recording", "stopping"):
                if self._state == "failed" or self._queue.closed and not len(self._queue):
                    return
            with self._lock:
                if self._part is None:
                    if self._state != "recording":
                        return
                    continue
                try:
                    if time.monotonic() - self._last_flush >= self.flush_interval_s:
                        fd = self._flush()
                    free = shutil.disk_usage(self.path).free
                    if free < self.min_free_bytes:
                        self._fail(f"{self.path}: disk nearly full ({free / 1e6:.0f} MB free, "
                                   f"min_free_mb {self.min_free_bytes / 1e6:g}); recording "
                                   "stopped")
                        if fd is not None:
                            os.close(fd)
                        self._close_part()
                        return
                    part = self._part
                    split = (self.split_bytes is not None
                             and self._part_size(part) >= self.split_bytes) or \
                        (self.split_duration_s is not None
                         and time.monotonic() - part.started >= self.split_duration_s)
                    if split and self._state == "recording":
                        if fd is not None:
                            os.close(fd)
                            fd = None
                        self._close_part()
                        if self.error is None:
                            self._open_part()
                except OSError as exc:
                    if fd is not None:
                        os.close(fd)
                    self._fail(f"{self.path}: write failed, recording stopped: {exc}")
                    with contextlib.suppress(Exception):
                        if self._part is not None:
                            self._part.writer.abort()
                    self._part = None
                    return
            try:
                self._sync(fd)
            except OSError as exc:
                self._fail(f"{self.path}: write failed, recording stopped: {exc}")
                return
            if self._queue.closed and not len(self._queue) and self._state != "recording":
                return


def _stamp(types: Any, ts: int) -> Any:
    sec, nsec = divmod(int(ts), 10**9)
    return types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)


# ---------------------------------------------------------------------------- bag files
def _finish_part(bag: Path, pdir: Path) -> dict[str, Any]:
    """Move a closed part's file into the bag directory; return its bag information."""
    meta_all = yaml.safe_load((pdir / "metadata.yaml").read_text(encoding="utf-8"))
    info = meta_all["rosbag2_bagfile_information"]
    src = pdir / info["relative_file_paths"][0]
    index = int(pdir.name.rsplit("_", 1)[-1])
    name = f"{bag.name}_{index:04d}.mcap"
    os.replace(src, bag / name)
    info["relative_file_paths"] = [name]
    for f in info.get("files", []):
        f["path"] = name
    (pdir / "metadata.yaml").unlink()
    with contextlib.suppress(OSError):
        pdir.rmdir()
    return dict(info)


def _write_metadata(bag: Path, parts: Sequence[Mapping[str, Any]]) -> None:
    """``metadata.yaml`` of a bag made of ``parts`` (each a finished part's information)."""
    parts = sorted(parts, key=lambda p: p["relative_file_paths"][0])
    base = dict(parts[0])
    topics: dict[str, dict[str, Any]] = {}
    starts, ends = [], []
    files: list[dict[str, Any]] = []
    names: list[str] = []
    for p in parts:
        names.extend(p["relative_file_paths"])
        files.extend(p.get("files", []))
        if p["message_count"]:
            s = int(p["starting_time"]["nanoseconds_since_epoch"])
            starts.append(s)
            ends.append(s + int(p["duration"]["nanoseconds"]))
        for t in p["topics_with_message_count"]:
            name = t["topic_metadata"]["name"]
            if name in topics:
                topics[name]["message_count"] += int(t["message_count"])
            else:
                topics[name] = {"topic_metadata": dict(t["topic_metadata"]),
                                "message_count": int(t["message_count"])}
    start = min(starts) if starts else 0
    base.update({
        "relative_file_paths": names,
        "files": files,
        "message_count": sum(int(p["message_count"]) for p in parts),
        "topics_with_message_count": [topics[k] for k in sorted(topics)],
        "starting_time": {"nanoseconds_since_epoch": start},
        "duration": {"nanoseconds": (max(ends) - start) if ends else 0},
    })
    tmp = bag / "metadata.yaml.tmp"
    tmp.write_text(yaml.safe_dump({"rosbag2_bagfile_information": base}, sort_keys=False),
                   encoding="utf-8")
    os.replace(tmp, bag / "metadata.yaml")


@dataclass(frozen=True)
class RecoveryReport:
    """What :func:`recover_bag` did.

    Attributes
    ----------
    path : str
    recovered_files : list of str
        Files that had been cut short and were rebuilt.
    messages : dict
        Messages per topic kept from the rebuilt files.
    skipped_channels : list of str
        Topics of unknown message types that could not be re-indexed.
    """

    path: str
    recovered_files: list[str]
    messages: dict[str, int]
    skipped_channels: list[str]

    @property
    def total_messages(self) -> int:
        return sum(self.messages.values())


def _mcap_complete(path: Path) -> bool:
    """True when ``path`` ends with the MCAP magic (the footer was written)."""
    try:
        with path.open("rb") as fh:
            fh.seek(0, os.SEEK_END)
            if fh.tell() < 16:
                return False
            fh.seek(-8, os.SEEK_END)
            return fh.read(8) == b"\x89MCAP0\r\n"
    except OSError:
        return False


def recording_pid(path: str | os.PathLike[str]) -> int | None:
    """The id of a live process still recording into bag ``path`` (``None`` when none)."""
    try:
        pid = int((Path(path) / PID_FILE).read_text(encoding="utf-8").strip())
    except (OSError, ValueError):
        return None
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None
    except PermissionError:
        return pid
    return pid


def needs_recovery(path: str | os.PathLike[str]) -> bool:
    """Whether a bag written by :class:`Recorder` was cut short (crash, kill, power loss)."""
    p = Path(path)
    if not p.is_dir():
        return False
    if any(d.is_dir() and d.name.startswith("_part_") for d in p.iterdir()):
        return True
    return not (p / "metadata.yaml").exists() and any(p.glob("*.mcap"))


def recover_bag(path: str | os.PathLike[str]) -> RecoveryReport:
    """Make a bag cut short by a crash readable again (like ``mcap recover`` + reindex).

    Every file still being written (``BAG/_part_NNNN/*.mcap``, no footer) is read
    sequentially with the ``mcap`` library up to its last complete record (chunk); its
    schemas, channels and messages are rewritten as a complete MCAP file with summary and
    indexes, and ``metadata.yaml`` is rebuilt for every file of the bag. A bag that needs
    nothing is left as it is.

    Returns
    -------
    RecoveryReport

    Raises
    ------
    FileNotFoundError
        If ``path`` is not a directory.
    RecorderError
        If a damaged file holds not even its header, or a live process is still recording
        into the bag.
    """
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    bag = Path(path)
    if not bag.is_dir():
        raise FileNotFoundError(f"{bag}: no such bag directory")
    pid = recording_pid(bag)
    if pid is not None:
        raise RecorderError(f"{bag}: is being recorded by process {pid}; recover it only "
                            "after that recording has ended or died")
    store = sonar_typestore()
    recovered: list[str] = []
    counts: dict[str, int] = {}
    skipped: list[str] = []
    parts_meta: list[dict[str, Any]] = []
    damaged = sorted(d for d in bag.iterdir() if d.is_dir() and d.name.startswith("_part_"))
    for pdir in damaged:
        files = sorted(pdir.glob("*.mcap"))
        if (pdir / "metadata.yaml").exists() and files and _mcap_complete(files[0]):
            parts_meta.append(_finish_part(bag, pdir))  # closed but not yet moved
            continue
        if not files:
            shutil.rmtree(pdir, ignore_errors=True)
            continue
        src = files[0]
        fixed_dir = bag / f"_fixed_{pdir.name.rsplit('_', 1)[-1]}"
        shutil.rmtree(fixed_dir, ignore_errors=True)
        writer = Writer(fixed_dir, version=Writer.VERSION_LATEST,
                        storage_plugin=StoragePlugin.MCAP)
        writer.open()
        schemas: dict[int, Schema] = {}
        channels: dict[int, Any] = {}
        n_read = 0
        with src.open("rb") as fh:
            reader = StreamReader(fh, skip_magic=False)
            try:
                for rec in reader.records:
                    if isinstance(rec, Schema):
                        schemas[rec.id] = rec
                    elif isinstance(rec, Channel):
                        schema = schemas.get(rec.schema_id)
                        msgtype = schema.name if schema else ""
                        if msgtype in store.types:
                            channels[rec.id] = writer.add_connection(rec.topic, msgtype,
                                                                     typestore=store)
                        else:
                            channels[rec.id] = None
                            skipped.append(rec.topic)
                    elif isinstance(rec, Message):
                        conn = channels.get(rec.channel_id)
                        if conn is not None:
                            writer.write(conn, rec.log_time, rec.data)
                            counts[conn.topic] = counts.get(conn.topic, 0) + 1
                    n_read += 1
            except Exception:  # noqa: BLE001 - the cut: a truncated record or chunk
                pass
        if n_read == 0:
            writer.abort()
            shutil.rmtree(fixed_dir, ignore_errors=True)
            raise RecorderError(f"{src}: cut before its first record, nothing to recover")
        writer.close()
        new_dir = bag / f"_part_{pdir.name.rsplit('_', 1)[-1]}"
        shutil.rmtree(new_dir)  # the damaged part (its data now lives in fixed_dir)
        os.replace(fixed_dir, new_dir)
        mcaps = list(new_dir.glob("*.mcap"))
        if mcaps and mcaps[0].name != f"{new_dir.name}.mcap":
            os.replace(mcaps[0], new_dir / f"{new_dir.name}.mcap")
            meta = yaml.safe_load((new_dir / "metadata.yaml").read_text(encoding="utf-8"))
            info = meta["rosbag2_bagfile_information"]
            info["relative_file_paths"] = [f"{new_dir.name}.mcap"]
            (new_dir / "metadata.yaml").write_text(yaml.safe_dump(meta, sort_keys=False),
                                                   encoding="utf-8")
        parts_meta.append(_finish_part(bag, new_dir))
        recovered.append(str(src))
    if recovered or parts_meta:
        old: list[dict[str, Any]] = []
        meta_path = bag / "metadata.yaml"
        if meta_path.exists():
            info = yaml.safe_load(meta_path.read_text(encoding="utf-8"))[
                "rosbag2_bagfile_information"]
            known = {n for p in parts_meta for n in p["relative_file_paths"]}
            for f in info.get("files", []):
                if f["path"] not in known:
                    old.append(_file_info(bag, info, f))
        _write_metadata(bag, old + parts_meta)
    with contextlib.suppress(OSError):
        (bag / PID_FILE).unlink()
    return RecoveryReport(str(bag), recovered, counts, sorted(set(skipped)))


def _file_info(bag: Path, info: Mapping[str, Any], f: Mapping[str, Any]) -> dict[str, Any]:
    """Per-file bag information of file ``f`` of a merged ``metadata.yaml``.

    The per-topic counts of a merged bag are not kept per file, so they are re-read from
    the file's MCAP summary.
    """
    from mcap.reader import make_reader

    out = dict(info)
    out["relative_file_paths"] = [f["path"]]
    out["files"] = [dict(f)]
    out["message_count"] = int(f["message_count"])
    out["starting_time"] = dict(f["starting_time"])
    out["duration"] = dict(f["duration"])
    topics = []
    by_name = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    path = bag / Path(f["path"]).name
    try:
        with path.open("rb") as fh:
            summary = make_reader(fh).get_summary()
    except OSError:
        summary = None
    if summary is not None and summary.statistics is not None:
        for cid, n in summary.statistics.channel_message_counts.items():
            topic = summary.channels[cid].topic
            if topic in by_name:
                topics.append({"topic_metadata": by_name[topic]["topic_metadata"],
                               "message_count": int(n)})
    out["topics_with_message_count"] = topics
    return out
