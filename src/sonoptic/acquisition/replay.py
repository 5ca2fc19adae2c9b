"""Replay of a recorded bag into the same streams as live data.

:class:`BagReplay` reads a bag written by :class:`~sonoptic.acquisition.recorder.Recorder`
(or any ROS 2 bag with ``CompressedImage`` / ``Image`` / ``ProjectedSonarImage`` topics)
and publishes its messages as :class:`~sonoptic.acquisition.source.Sample` objects on one
:class:`~sonoptic.acquisition.source.Source` per stream, with the *recorded* timestamps,
at ``speed`` x real time (``float("inf")``: as fast as possible), with :meth:`BagReplay.seek`,
:meth:`~BagReplay.pause` / :meth:`~BagReplay.resume` and a synchronizer -- the interface
of :class:`~sonoptic.acquisition.rig.Rig` (``sources``, ``latest``, ``health``,
``synchronizer``, ``device_states``, ``status``), so a GUI or a batch tool works on a
recording exactly as on live data. :meth:`BagReplay.samples` iterates without threads.

Stream names come from the topics: ``/camera1/image_raw/compressed`` and
``/camera1/image_raw`` -> ``camera1`` (the compressed one preferred), ``/sonar/image`` ->
``sonar``. A bag cut short by a crash is recovered first (:func:`~.recorder.recover_bag`).
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from rosbags.highlevel import AnyReader

from sonoptic.acquisition.devices import DeviceState
from sonoptic.acquisition.errors import AcquisitionError
from sonoptic.acquisition.recorder import (
    CALIBRATION_TOPIC,
    DESCRIPTION_TOPIC,
    DEVICES_TOPIC,
    MARKER_TOPIC,
    RecoveryReport,
    needs_recovery,
    recover_bag,
)
from sonoptic.acquisition.source import Sample, Source, SourceSet
from sonoptic.acquisition.sync import Synchronizer
from sonoptic.errors import SonarFormatError
from sonoptic.io.rosbag import (
    _SONAR_MSGTYPES,
    COMPRESSED_IMAGE_MSGTYPE,
    IMAGE_MSGTYPE,
    _decode_raw_image,
    _open_reader,
    header_stamp_ns,
    message_to_frame,
)

__all__ = ["BagReplay", "ReplayStream", "open_recording"]


class ReplayStream(Source):
    """A stream of a :class:`BagReplay` (fed by the replay thread; no thread of its own)."""

    finite = True

    def __init__(self, name: str, kind: str, topic: str, **kwargs: Any) -> None:
        super().__init__(name, **kwargs)
        self.kind = kind  # type: ignore[misc,assignment]
        self.topic = topic

    def describe(self) -> str:
        return f"replayed {self.kind} {self.name} ({self.topic})"

    def start(self) -> ReplayStream:
        self._set_state("running")
        return self

    def stop(self, timeout: float = 5.0) -> None:
        self._close_stream()

    close = stop


def _stream_name(topic: str) -> str:
    parts = [p for p in topic.split("/") if p]
    return parts[0] if parts else topic


class BagReplay(SourceSet):
    """Play a recorded bag back as live streams (see the module notes).

    Parameters
    ----------
    path : str or path-like
        Bag directory (or ``.mcap`` file).
    speed : float
        1 = real time, N = N times faster, ``float("inf")`` = as fast as possible.
    loop : bool
        Start again at the end.
    recover : bool
        Recover a bag cut short by a crash before opening (default True).
    sync_tolerance_s : float
        Tolerance of the synchronizer (policy ``"nearest"``).

    Raises
    ------
    FileNotFoundError, SonarFormatError
        If the bag does not exist or cannot be read.
    """

    def __init__(self, path: str | os.PathLike[str], *, speed: float = 1.0, loop: bool = False,
                 recover: bool = True, sync_tolerance_s: float = 0.05) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise FileNotFoundError(f"{self.path}: no such bag")
        self.recovery: RecoveryReport | None = None
        if recover and needs_recovery(self.path):
            self.recovery = recover_bag(self.path)
        self.set_speed(speed)
        self.loop = bool(loop)
        self._reader: AnyReader = _open_reader(self.path)
        conns = self._reader.connections
        self.topics = {c.topic: c.msgtype for c in conns}
        self.sources: dict[str, Source] = {}
        self._topic_stream: dict[str, str] = {}
        img_topics = sorted((t for t, m in self.topics.items()
                             if m in (COMPRESSED_IMAGE_MSGTYPE, IMAGE_MSGTYPE)),
                            key=lambda t: (self.topics[t] != COMPRESSED_IMAGE_MSGTYPE, t))
        for t in img_topics:
            name = _stream_name(t)
            if name not in self.sources:
                self.sources[name] = ReplayStream(name, "camera", t)
                self._topic_stream[t] = name
        for t, m in sorted(self.topics.items()):
            if m in _SONAR_MSGTYPES:
                name = _stream_name(t)
                if name in self.sources:
                    name = t.strip("/").replace("/", "_")
                self.sources[name] = ReplayStream(name, "sonar", t)
                self._topic_stream[t] = name
        if not self.sources:
            self._reader.close()
            raise SonarFormatError(self.path, "no camera or sonar topic to replay; topics: "
                                   + ", ".join(f"{t} ({m})" for t, m in self.topics.items()))
        self._conns = [c for c in conns if c.topic in self._topic_stream
                       or c.topic == DEVICES_TOPIC]
        self.start_ns = int(self._reader.start_time)
        self.end_ns = int(self._reader.end_time)
        self.description: dict[str, Any] = {}
        self.calibration: str | None = None
        #: ``[(timestamp_ns, payload)]`` of the bag's markers (``/sonoptic/markers``).
        self.markers: list[tuple[int, Any]] = []
        self._read_rig_topics()
        self._states: dict[str, DeviceState] = {}
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._seek_to: int | None = None
        self._paused = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._position_ns = self.start_ns
        self.finished = threading.Event()
        self.error: str | None = None
        streams = list(self.sources)
        sonars = self.sonars
        self.synchronizer = Synchronizer(streams, reference=sonars[0] if sonars else streams[0],
                                         tolerance_s=sync_tolerance_s)
        self.synchronizer.attach(self.sources)

    # ------------------------------------------------------------- info
    def _read_rig_topics(self) -> None:
        marks = [c for c in self._reader.connections if c.topic == MARKER_TOPIC]
        if marks:
            for conn, ts, raw in self._reader.messages(connections=marks):
                mmsg: Any = self._reader.deserialize(raw, conn.msgtype)
                text = str(mmsg.data)
                try:
                    self.markers.append((int(ts), json.loads(text)))
                except ValueError:
                    self.markers.append((int(ts), text))
        conns = [c for c in self._reader.connections
                 if c.topic in (DESCRIPTION_TOPIC, CALIBRATION_TOPIC)]
        if not conns:
            return
        for conn, _, raw in self._reader.messages(connections=conns):
            msg: Any = self._reader.deserialize(raw, conn.msgtype)
            if conn.topic == DESCRIPTION_TOPIC and not self.description:
                try:
                    self.description = json.loads(msg.data)
                except ValueError:
                    self.description = {"text": str(msg.data)}
            elif conn.topic == CALIBRATION_TOPIC and self.calibration is None:
                self.calibration = str(msg.data)
            if self.description and (self.calibration is not None or not any(
                    c.topic == CALIBRATION_TOPIC for c in conns)):
                break

    @property
    def duration_s(self) -> float:
        return max(self.end_ns - self.start_ns, 0) / 1e9

    @property
    def position_s(self) -> float:
        """Playback position, seconds from the start of the bag."""
        return (self._position_ns - self.start_ns) / 1e9

    def device_states(self) -> dict[str, DeviceState]:
        """Device states at the playback position (from ``/rig/devices``)."""
        with self._lock:
            return dict(self._states)

    def status(self) -> dict[str, Any]:
        return {
            "bag": str(self.path),
            "position_s": self.position_s,
            "duration_s": self.duration_s,
            "speed": self.speed,
            "paused": self._paused,
            "finished": self.finished.is_set(),
            "sources": {n: h.as_dict() for n, h in self.health().items()},
            "devices": {n: s.as_dict() for n, s in self.device_states().items()},
            "sync": self.synchronizer.stats.as_dict(),
            "error": self.error,
        }

    # ------------------------------------------------------------- control
    def set_speed(self, speed: float) -> None:
        """1 = real time, N = N x, ``inf`` = as fast as possible."""
        s = float(speed)
        if not s > 0:
            raise ValueError(f"speed must be > 0 (inf: as fast as possible), got {speed!r}")
        self.speed = s
        self._rebase = True

    def seek(self, t_s: float) -> None:
        """Jump to ``t_s`` seconds from the start of the bag (clamped to the bag)."""
        t = min(max(float(t_s), 0.0), self.duration_s)
        with self._cond:
            self._seek_to = self.start_ns + int(round(t * 1e9))
            self._position_ns = self._seek_to
            self.finished.clear()
            self._cond.notify_all()
        self.synchronizer.reset()

    def pause(self) -> None:
        with self._cond:
            self._paused = True

    def resume(self) -> None:
        with self._cond:
            self._paused = False
            self._rebase = True
            self._cond.notify_all()

    def start(self) -> BagReplay:
        """Start playing on a thread (idempotent)."""
        if self._thread is not None and self._thread.is_alive():
            return self
        for s in self.sources.values():
            s.start()
        self.synchronizer.start()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="bag-replay", daemon=True)
        self._thread.start()
        return self

    def wait(self, timeout: float | None = None) -> bool:
        """Wait for the end of the bag; False on timeout."""
        return self.finished.wait(timeout)

    def close(self) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        for s in self.sources.values():
            s.stop()
        self.synchronizer.stop()
        self._reader.close()

    def __enter__(self) -> BagReplay:
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # ------------------------------------------------------------- decoding
    def _decode(self, reader: AnyReader, conn: Any, ts: int, raw: bytes
                ) -> tuple[str, Any, dict[str, Any]] | None:
        topic = conn.topic
        msg: Any = reader.deserialize(raw, conn.msgtype)
        if topic == DEVICES_TOPIC:
            try:
                states = {d["name"]: DeviceState(**d) for d in json.loads(msg.data)}
            except (ValueError, TypeError, KeyError):
                return None
            with self._lock:
                self._states.update(states)
            return None
        name = self._topic_stream.get(topic)
        if name is None:
            return None
        where = f"{self.path}: {topic} at {ts}"
        stamp = header_stamp_ns(msg.header)
        if conn.msgtype == COMPRESSED_IMAGE_MSGTYPE:
            buf = np.asarray(msg.data, dtype=np.uint8)
            bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR) if buf.size else None
            if bgr is None:
                raise AcquisitionError(f"{where}: cannot decode {msg.format!r} image")
            meta: dict[str, Any] = {"topic": topic}
            if "jpeg" in str(msg.format).lower():
                meta["jpeg"] = buf.tobytes()
            return name, (stamp, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), meta), meta
        if conn.msgtype == IMAGE_MSGTYPE:
            return name, (stamp, _decode_raw_image(msg, where), {"topic": topic}), {}
        frame = message_to_frame(msg, path=self.path, where=f"{topic} at {ts}")
        return name, (stamp, frame, {"topic": topic}), {}

    def samples(self, *, start_s: float = 0.0, stop_s: float | None = None
                ) -> Iterator[Sample]:
        """Every camera / sonar sample in log-time order, without threads or pacing.

        Uses a reader of its own, so it can run beside a playing replay.
        """
        reader = _open_reader(self.path)
        seq: dict[str, int] = {}
        start = self.start_ns + int(start_s * 1e9)
        stop = None if stop_s is None else self.start_ns + int(stop_s * 1e9) + 1
        conns = [c for c in reader.connections if c.topic in self._topic_stream]
        try:
            for conn, ts, raw in reader.messages(connections=conns, start=start, stop=stop):
                got = self._decode(reader, conn, ts, raw)
                if got is None:
                    continue
                name, (stamp, data, meta), _ = got
                k = seq.get(name, 0)
                seq[name] = k + 1
                yield Sample(name, self.sources[name].kind, k, stamp, data, meta)
        finally:
            reader.close()

    # ------------------------------------------------------------- thread
    def _run(self) -> None:
        reader = _open_reader(self.path)
        try:
            pos = self.start_ns
            while not self._stop.is_set():
                with self._cond:
                    if self._seek_to is not None:
                        pos, self._seek_to = self._seek_to, None
                self._rebase = True
                t_wall = t_rec = 0.0
                seeked = False
                wanted = {c.topic for c in self._conns}
                conns = [c for c in reader.connections if c.topic in wanted]
                for conn, ts, raw in reader.messages(connections=conns, start=pos):
                    if self._stop.is_set():
                        return
                    with self._cond:
                        while self._paused and not self._stop.is_set() and self._seek_to is None:
                            self._cond.wait(0.2)
                        if self._seek_to is not None:
                            seeked = True
                            break
                    if self._rebase:
                        t_wall, t_rec, self._rebase = time.monotonic(), ts, False
                    if self.speed != float("inf"):
                        due = t_wall + (ts - t_rec) / 1e9 / self.speed
                        delay = due - time.monotonic()
                        if delay > 0:
                            with self._cond:
                                self._cond.wait_for(lambda: self._seek_to is not None
                                                    or self._stop.is_set(), delay)
                                if self._seek_to is not None:
                                    seeked = True
                                    break
                            if self._stop.is_set():
                                return
                    self._position_ns = ts
                    try:
                        got = self._decode(reader, conn, ts, raw)
                    except Exception as exc:  # noqa: BLE001 - one bad message: count and go on
                        self.error = f"{type(exc).__name__}: {exc}"
                        src = self.sources.get(self._topic_stream.get(conn.topic, ""))
                        if src is not None:
                            src._error(self.error)
                        continue
                    if got is not None:
                        name, (stamp, data, meta), _ = got
                        self.sources[name].publish(stamp, data, meta)
                if seeked:
                    continue
                self.synchronizer.flush()
                if self.loop and not self._stop.is_set():
                    pos = self.start_ns
                    continue
                self.finished.set()
                for s in self.sources.values():
                    s._set_state("finished")
                with self._cond:
                    self._cond.wait_for(lambda: self._seek_to is not None
                                        or self._stop.is_set())
                    if self._seek_to is not None:
                        for s in self.sources.values():
                            s._set_state("running")
        finally:
            reader.close()


def open_recording(path: str | os.PathLike[str], **options: Any) -> BagReplay:
    """Open a recording for replay (recovering it first if a crash cut it short)."""
    return BagReplay(path, **options)
