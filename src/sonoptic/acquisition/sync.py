"""Pairing camera and sonar frames by timestamp.

One stream is the *reference* (by default the sonar: every set is built around one
ping); for each reference sample at time ``t`` the synchronizer picks one sample of every
other stream. Policies:

``"nearest"``
    The sample nearest to ``t`` (before or after) within ``tolerance_s``. The set waits
    until a sample at or after ``t + tolerance_s`` has arrived on every stream (so no
    nearer one can still come), or until ``max_wait_s`` of wall time has passed. A
    reference sample with no partner within the tolerance on some stream is dropped
    (``stats.dropped_reference``). One camera frame may serve several pings.
``"drop"``
    Like ``"nearest"``, but strictly one-to-one: a sample is used at most once, and
    samples that were passed over are dropped (``stats.unused``). Use it to make pairs
    for calibration or training data.
``"hold"``
    Zero-order hold for live views: the latest sample at or before ``t`` of every
    stream, emitted at once (never waits). A partner older than ``tolerance_s`` is kept
    but the set lists it in ``stale`` (``stats.stale``); a set is dropped only when a
    stream has delivered nothing yet.

Counters (:class:`SyncStats`): ``emitted``, ``dropped_reference`` (per stream that had
no partner), ``unused`` (non-reference samples never used), ``stale``.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

from sonoptic.acquisition.source import FrameQueue, Sample, Source

__all__ = ["POLICIES", "SyncStats", "SyncedSet", "Synchronizer"]

Policy = Literal["nearest", "drop", "hold"]
POLICIES = ("nearest", "drop", "hold")


@dataclass(frozen=True)
class SyncedSet:
    """One synchronized set: a reference sample and one partner per other stream.

    Attributes
    ----------
    timestamp_ns : int
        Time of the reference sample.
    samples : dict
        ``{stream name: Sample}``, the reference included.
    offsets_s : dict
        ``{stream name: partner time - reference time}`` in seconds.
    stale : tuple of str
        Streams whose partner is older than the tolerance (``"hold"`` only).
    """

    timestamp_ns: int
    samples: dict[str, Sample]
    offsets_s: dict[str, float]
    stale: tuple[str, ...] = ()


@dataclass
class SyncStats:
    """Counters of a :class:`Synchronizer` (see the module notes)."""

    emitted: int = 0
    dropped_reference: dict[str, int] = field(default_factory=dict)
    unused: dict[str, int] = field(default_factory=dict)
    stale: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, object]:
        return {"emitted": self.emitted, "dropped_reference": dict(self.dropped_reference),
                "unused": dict(self.unused), "stale": dict(self.stale)}


class _Buffered:
    __slots__ = ("sample", "used")

    def __init__(self, sample: Sample) -> None:
        self.sample = sample
        self.used = False


class Synchronizer:
    """Pair the samples of several streams by timestamp (see the module notes).

    Parameters
    ----------
    streams : sequence of str
        Stream names, the reference among them.
    reference : str
        The stream each set is built around.
    tolerance_s : float
        Largest accepted time difference (default 0.05 s).
    policy : {"nearest", "drop", "hold"}
    max_wait_s : float
        ``"nearest"`` / ``"drop"``: wall time a set may wait for late streams before it
        is decided with what has arrived (default 0.5 s).
    buffer_s : float
        How much history of each stream is kept.
    queue_size : int
        Capacity of the output queue read by :meth:`get`.

    Examples
    --------
    >>> sync = Synchronizer(["camera1", "sonar"], reference="sonar")  # doctest: +SKIP
    >>> sync.attach({"camera1": cam, "sonar": son}).start()          # doctest: +SKIP
    >>> sync.latest()            # the newest SyncedSet, or None      # doctest: +SKIP
    """

    def __init__(self, streams: Sequence[str], *, reference: str, tolerance_s: float = 0.05,
                 policy: Policy = "nearest", max_wait_s: float = 0.5, buffer_s: float = 2.0,
                 queue_size: int = 8) -> None:
        names = list(streams)
        if reference not in names:
            raise ValueError(f"reference {reference!r} is not one of the streams {names}")
        if len(set(names)) != len(names):
            raise ValueError(f"stream names must be unique, got {names}")
        if policy not in POLICIES:
            raise ValueError(f"policy must be one of {POLICIES}, got {policy!r}")
        if not tolerance_s >= 0:
            raise ValueError(f"tolerance_s must be >= 0, got {tolerance_s!r}")
        self.streams = names
        self.reference = reference
        self.others = [n for n in names if n != reference]
        self.tolerance_ns = int(round(tolerance_s * 1e9))
        self.policy: Policy = policy
        self.max_wait_ns = int(round(max_wait_s * 1e9))
        self.buffer_ns = int(round(buffer_s * 1e9))
        self.stats = SyncStats(dropped_reference=dict.fromkeys(self.others, 0),
                               unused=dict.fromkeys(self.others, 0),
                               stale=dict.fromkeys(self.others, 0))
        self._buf: dict[str, collections.deque[_Buffered]] = {n: collections.deque()
                                                             for n in self.others}
        self._pending: collections.deque[tuple[Sample, int]] = collections.deque()
        self._last_ts: dict[str, int] = {}
        self._lock = threading.RLock()
        self._out = FrameQueue(queue_size, name="sync")
        self._latest: SyncedSet | None = None
        self._sources: dict[str, Source] = {}
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    # ------------------------------------------------------------- pure logic
    def reset(self) -> None:
        """Forget buffered and waiting samples (after a seek in a replay); counters stay."""
        with self._lock:
            for buf in self._buf.values():
                buf.clear()
            self._pending.clear()

    def push(self, sample: Sample, *, now_ns: int | None = None) -> list[SyncedSet]:
        """Add one sample; returns the sets it completed (also queued for :meth:`get`)."""
        now = time.time_ns() if now_ns is None else int(now_ns)
        with self._lock:
            last = self._last_ts.get(sample.source)
            if last is not None and sample.timestamp_ns < last - self.buffer_ns:
                # time jumped back (a replay seeked): older history no longer applies
                for buf in self._buf.values():
                    buf.clear()
                self._pending.clear()
                self._last_ts.clear()
            self._last_ts[sample.source] = sample.timestamp_ns
            if sample.source == self.reference:
                if self.policy == "hold":
                    out = [s for s in [self._hold(sample)] if s is not None]
                    return self._emit(out)
                self._pending.append((sample, now))
            elif sample.source in self._buf:
                self._buf[sample.source].append(_Buffered(sample))
            else:
                return []
            out = self._resolve(now)
            self._prune(sample.timestamp_ns)
            return self._emit(out)

    def tick(self, *, now_ns: int | None = None) -> list[SyncedSet]:
        """Decide sets that waited longer than ``max_wait_s`` (called by the thread)."""
        now = time.time_ns() if now_ns is None else int(now_ns)
        with self._lock:
            return self._emit(self._resolve(now))

    def flush(self) -> list[SyncedSet]:
        """Decide every pending set with what has arrived (end of a stream)."""
        with self._lock:
            return self._emit(self._resolve(None))

    def _emit(self, sets: list[SyncedSet]) -> list[SyncedSet]:
        for s in sets:
            self.stats.emitted += 1
            self._latest = s
            self._out.put(s)
        return sets

    def _hold(self, ref: Sample) -> SyncedSet | None:
        t = ref.timestamp_ns
        samples = {self.reference: ref}
        offsets = {self.reference: 0.0}
        stale = []
        for name in self.others:
            cand = [b for b in self._buf[name] if b.sample.timestamp_ns <= t]
            if not cand:
                self.stats.dropped_reference[name] += 1
                return None
            b = cand[-1]
            b.used = True
            samples[name] = b.sample
            offsets[name] = (b.sample.timestamp_ns - t) / 1e9
            if t - b.sample.timestamp_ns > self.tolerance_ns:
                stale.append(name)
                self.stats.stale[name] += 1
        self._prune(t)
        return SyncedSet(t, samples, offsets, tuple(stale))

    def _resolve(self, now: int | None) -> list[SyncedSet]:
        out: list[SyncedSet] = []
        while self._pending:
            ref, arrived = self._pending[0]
            t = ref.timestamp_ns
            timed_out = now is None or now - arrived >= self.max_wait_ns
            ready = all(self._buf[n] and self._buf[n][-1].sample.timestamp_ns >= t
                        + self.tolerance_ns for n in self.others)
            if not (ready or timed_out):
                break
            self._pending.popleft()
            samples = {self.reference: ref}
            offsets = {self.reference: 0.0}
            chosen: list[_Buffered] = []
            missing = None
            for name in self.others:
                best: _Buffered | None = None
                for b in self._buf[name]:
                    if self.policy == "drop" and b.used:
                        continue
                    dt = abs(b.sample.timestamp_ns - t)
                    if dt <= self.tolerance_ns and (best is None or dt < abs(
                            best.sample.timestamp_ns - t)):
                        best = b
                if best is None:
                    missing = name
                    break
                chosen.append(best)
                samples[name] = best.sample
                offsets[name] = (best.sample.timestamp_ns - t) / 1e9
            if missing is not None:
                self.stats.dropped_reference[missing] += 1
                continue
            for b in chosen:
                b.used = True
            if self.policy == "drop":
                # one-to-one: everything up to a used sample can no longer be used
                for name, b in zip(self.others, chosen, strict=True):
                    buf = self._buf[name]
                    while buf and buf[0] is not b:
                        old = buf.popleft()
                        if not old.used:
                            self.stats.unused[name] += 1
                    if buf:
                        buf.popleft()
            out.append(SyncedSet(t, samples, offsets))
        return out

    def _prune(self, newest_ns: int) -> None:
        horizon = newest_ns - self.buffer_ns
        if self._pending:
            horizon = min(horizon, self._pending[0][0].timestamp_ns - self.tolerance_ns)
        for name, buf in self._buf.items():
            while len(buf) > 1 and buf[0].sample.timestamp_ns < horizon:
                old = buf.popleft()
                if not old.used:
                    self.stats.unused[name] += 1

    # ------------------------------------------------------------- threaded use
    def attach(self, sources: Mapping[str, Source]) -> Synchronizer:
        """Take samples from these sources (by stream name) once :meth:`start` is called."""
        for name in sources:
            if name not in self.streams:
                raise ValueError(f"source {name!r} is not one of the streams {self.streams}")
        self._sources = dict(sources)
        return self

    def start(self) -> Synchronizer:
        """Listen to the attached sources and decide waiting sets on a timer thread."""
        for src in self._sources.values():
            src.add_listener(self._on_sample)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="synchronizer", daemon=True)
        self._thread.start()
        return self

    def _on_sample(self, sample: Sample) -> None:
        if not self._stop.is_set():
            self.push(sample)

    def _run(self) -> None:
        while not self._stop.wait(0.05):
            self.tick()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        self._out.close()

    def latest(self) -> SyncedSet | None:
        """The newest set."""
        with self._lock:
            return self._latest

    def get(self, timeout: float | None = None) -> SyncedSet | None:
        """The next set from the output queue (oldest dropped when a reader is slow)."""
        item = self._out.get(timeout)
        return item if isinstance(item, SyncedSet) else None

    @property
    def dropped_output(self) -> int:
        """Sets dropped from the output queue because nobody read them in time."""
        return self._out.dropped
