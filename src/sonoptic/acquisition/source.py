"""The source interface: one thread per stream, bounded queues, latest frame, health.

A :class:`Source` owns a capture thread that opens the stream, grabs frames, stamps each
with the wall-clock time at capture (``time.time_ns()``, unless the stream carries its own
time) and publishes it as a :class:`Sample`:

* to :meth:`Source.latest` (the freshest sample, for live views), and
* to every :class:`FrameQueue` made by :meth:`Source.subscribe` (bounded; when a consumer
  falls behind the *oldest* sample is dropped and counted, so capture never blocks).

When a live stream is lost (open fails, a read fails or returns nothing) the source
reconnects with exponential back-off (``backoff_initial_s`` doubling up to
``backoff_max_s``); a finite stream (a file without ``loop``) ends in state
``"finished"``. :meth:`Source.health` reports frames/s, the age of the last frame, the
error count and the last error.

Subclasses implement three hooks, all called on the capture thread:

``_open()``
    Open the device / stream / file (raise on failure).
``_grab() -> (timestamp_ns, data) | None``
    Block until the next frame; ``None`` means the stream ended (finite sources) or was
    lost (live sources). Raise on errors.
``_close()``
    Release the stream (must not raise).

:func:`register_source_type` adds a new ``type:`` for rig YAML files (the extension point
for vendor SDKs, see ``docs/acquisition.md``).
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import numpy as np
from numpy.typing import NDArray

from sonoptic.acquisition.errors import AcquisitionError
from sonoptic.sonar.frame import SonarFrame

__all__ = [
    "SOURCE_TYPES",
    "FrameQueue",
    "Sample",
    "SourceSet",
    "Source",
    "SourceHealth",
    "SourceState",
    "register_source_type",
]

SourceState = Literal["idle", "starting", "running", "reconnecting", "finished", "failed",
                      "stopped"]
Kind = Literal["camera", "sonar"]


@dataclass(frozen=True)
class Sample:
    """One captured frame of one stream.

    Attributes
    ----------
    source : str
        Name of the source (``"camera1"``, ``"sonar"``); also the recorder's topic stem.
    kind : {"camera", "sonar"}
    seq : int
        Running number of the frame in this source (0, 1, ...; restarts never).
    timestamp_ns : int
        Capture time, ns since the Unix epoch (wall clock at capture; replayed and
        simulated streams carry their own time).
    data : ndarray or SonarFrame
        Camera: RGB uint8 ``(H, W, 3)``. Sonar: a :class:`~sonoptic.sonar.frame.SonarFrame`.
    meta : mapping
        Extra facts, e.g. ``"jpeg"`` (the encoded bytes when the stream delivered JPEG,
        so the recorder need not re-encode), ``"original_timestamp_ns"``.
    """

    source: str
    kind: Kind
    seq: int
    timestamp_ns: int
    data: NDArray[np.uint8] | SonarFrame
    meta: Mapping[str, Any] = field(default_factory=dict)

    @property
    def image(self) -> NDArray[np.uint8]:
        """The RGB image of a camera sample (``TypeError`` for sonar)."""
        if not isinstance(self.data, np.ndarray):
            raise TypeError(f"sample of {self.source!r} is a {self.kind} sample, not an image")
        return self.data

    @property
    def frame(self) -> SonarFrame:
        """The sonar frame of a sonar sample (``TypeError`` for cameras)."""
        if not isinstance(self.data, SonarFrame):
            raise TypeError(f"sample of {self.source!r} is a {self.kind} sample, not sonar")
        return self.data


@dataclass(frozen=True)
class SourceHealth:
    """Health of one source (a snapshot; see :meth:`Source.health`).

    Attributes
    ----------
    name, kind : str
    state : str
        ``idle``, ``starting``, ``running``, ``reconnecting``, ``finished``, ``failed``
        or ``stopped``.
    fps : float
        Frames per second over the last ~2 s (0 when none).
    last_frame_age_s : float or None
        Seconds since the last frame was captured (``None`` before the first).
    frames : int
        Frames captured in total.
    dropped : int
        Samples dropped from the source's subscriber queues because a consumer was slow.
    errors : int
        Errors seen (failed opens, failed reads, lost streams).
    last_error : str or None
    reconnects : int
        Successful re-openings after a loss.
    """

    name: str
    kind: str
    state: str
    fps: float
    last_frame_age_s: float | None
    frames: int
    dropped: int
    errors: int
    last_error: str | None
    reconnects: int

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly form."""
        return dict(self.__dict__)


class FrameQueue:
    """A bounded, thread-safe FIFO that drops its *oldest* item when full.

    Parameters
    ----------
    maxsize : int
        Capacity (>= 1).
    name : str, optional
        For messages.

    Attributes
    ----------
    dropped : int
        Items discarded because the queue was full.
    """

    def __init__(self, maxsize: int = 8, *, name: str = "") -> None:
        if int(maxsize) < 1:
            raise ValueError(f"maxsize must be >= 1, got {maxsize!r}")
        self.maxsize = int(maxsize)
        self.name = name
        self.dropped = 0
        self._items: collections.deque[Any] = collections.deque()
        self._cond = threading.Condition()
        self._closed = False

    def put(self, item: Any) -> bool:
        """Append ``item`` (never blocks). Returns False when an old item was dropped."""
        with self._cond:
            ok = True
            if len(self._items) >= self.maxsize:
                self._items.popleft()
                self.dropped += 1
                ok = False
            self._items.append(item)
            self._cond.notify()
            return ok

    def get(self, timeout: float | None = None) -> Any | None:
        """The oldest item, waiting up to ``timeout`` s (``None``: forever); ``None`` when
        the wait timed out or the queue was closed and is empty."""
        with self._cond:
            if not self._cond.wait_for(lambda: self._items or self._closed, timeout):
                return None
            return self._items.popleft() if self._items else None

    def get_nowait(self) -> Any | None:
        """The oldest item or ``None``."""
        with self._cond:
            return self._items.popleft() if self._items else None

    def close(self) -> None:
        """Wake every waiter; later :meth:`get` calls return what is left, then ``None``."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def reopen(self) -> None:
        """Accept waiters again after :meth:`close` (a restarted source)."""
        with self._cond:
            self._closed = False

    @property
    def closed(self) -> bool:
        return self._closed

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)


class Source:
    """Base class of every live or replayed stream (see the module notes).

    Parameters
    ----------
    name : str
        Stream name (unique in a rig).
    queue_size : int
        Capacity of the default queue read by :meth:`get` (and of new subscriptions).
    reconnect : bool
        Reopen a lost live stream (default True); False ends in state ``"failed"``.
    backoff_initial_s, backoff_max_s : float
        First wait before reopening and its cap (the wait doubles after each failure).

    Examples
    --------
    A consumer (a GUI, a recorder) uses a source like this:

    >>> src = SomeSource("camera1")            # doctest: +SKIP
    >>> src.start()                            # doctest: +SKIP
    >>> src.latest()                           # freshest Sample or None  # doctest: +SKIP
    >>> q = src.subscribe(maxsize=32)          # every sample, bounded  # doctest: +SKIP
    >>> s = q.get(timeout=1.0)                 # doctest: +SKIP
    >>> src.health().fps                       # doctest: +SKIP
    >>> src.stop()                             # doctest: +SKIP
    """

    kind: ClassVar[Kind] = "camera"
    #: Whether the end of the stream is final (files) rather than a loss (live streams).
    finite: bool = False

    def __init__(self, name: str, *, queue_size: int = 8, reconnect: bool = True,
                 backoff_initial_s: float = 0.5, backoff_max_s: float = 5.0) -> None:
        if not isinstance(name, str) or not name:
            raise ValueError(f"source name must be a non-empty string, got {name!r}")
        if backoff_initial_s <= 0 or backoff_max_s < backoff_initial_s:
            raise ValueError("need 0 < backoff_initial_s <= backoff_max_s, got "
                             f"{backoff_initial_s!r}, {backoff_max_s!r}")
        self.name = name
        self.queue_size = int(queue_size)
        self.reconnect = bool(reconnect)
        self.backoff_initial_s = float(backoff_initial_s)
        self.backoff_max_s = float(backoff_max_s)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._subscribers: list[FrameQueue] = []
        self._queue: FrameQueue | None = None  # made by the first get()
        self._latest: Sample | None = None
        self._latest_cond = threading.Condition(self._lock)
        self._state: SourceState = "idle"
        self._seq = 0
        self._times: collections.deque[float] = collections.deque(maxlen=256)
        self._last_mono: float | None = None
        self._errors = 0
        self._last_error: str | None = None
        self._reconnects = 0
        self._listeners: list[Callable[[Sample], None]] = []

    # ------------------------------------------------------------- subclass hooks
    def _open(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def _grab(self) -> tuple[int, Any] | tuple[int, Any, Mapping[str, Any]] | None:
        raise NotImplementedError  # pragma: no cover - overridden

    def _close(self) -> None:  # pragma: no cover - overridden
        pass

    def describe(self) -> str:
        """What the source reads (for messages and listings)."""
        return self.name

    # ------------------------------------------------------------- consumers
    def subscribe(self, maxsize: int | None = None) -> FrameQueue:
        """A new bounded queue that receives every later sample (oldest dropped when full)."""
        q = FrameQueue(self.queue_size if maxsize is None else maxsize, name=self.name)
        with self._lock:
            self._subscribers.append(q)
        return q

    def unsubscribe(self, queue: FrameQueue) -> None:
        """Stop feeding ``queue`` (and close it)."""
        with self._lock:
            if queue in self._subscribers:
                self._subscribers.remove(queue)
        queue.close()

    def add_listener(self, callback: Callable[[Sample], None]) -> None:
        """Call ``callback(sample)`` on the capture thread for every sample (keep it quick)."""
        with self._lock:
            self._listeners.append(callback)

    def latest(self) -> Sample | None:
        """The freshest sample (``None`` before the first)."""
        with self._lock:
            return self._latest

    def wait_latest(self, *, after_seq: int = -1, timeout: float | None = None) -> Sample | None:
        """Wait until a sample with ``seq > after_seq`` exists and return the latest one."""
        with self._latest_cond:
            self._latest_cond.wait_for(
                lambda: (self._latest is not None and self._latest.seq > after_seq)
                or self._state in ("finished", "failed", "stopped"), timeout)
            s = self._latest
            return s if s is not None and s.seq > after_seq else None

    def get(self, timeout: float | None = None) -> Sample | None:
        """The next sample of the default queue (``None`` on timeout or after the end).

        The default queue exists from the first call on (samples before it are not kept).
        """
        with self._lock:
            if self._queue is None:
                q = FrameQueue(self.queue_size, name=self.name)
                self._subscribers.append(q)
                self._queue = q
        item = self._queue.get(timeout)
        return item if isinstance(item, Sample) else None

    @property
    def state(self) -> SourceState:
        return self._state

    def health(self) -> SourceHealth:
        """A snapshot of the source's health."""
        with self._lock:
            now = time.monotonic()
            times = [t for t in self._times if now - t <= 2.0]
            fps = 0.0
            if len(times) >= 2 and times[-1] > times[0]:
                fps = (len(times) - 1) / (times[-1] - times[0])
            age = None if self._last_mono is None else now - self._last_mono
            dropped = sum(q.dropped for q in self._subscribers)
            return SourceHealth(self.name, self.kind, self._state, fps, age, self._seq,
                                dropped, self._errors, self._last_error, self._reconnects)

    # ------------------------------------------------------------- life cycle
    def start(self) -> Source:
        """Start the capture thread (idempotent); returns ``self``."""
        if self._thread is not None and self._thread.is_alive():
            return self
        self._stop.clear()
        with self._lock:
            for q in self._subscribers:
                q.reopen()
        self._set_state("starting")
        self._thread = threading.Thread(target=self._run, name=f"source-{self.name}",
                                        daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the capture thread and close the stream (idempotent)."""
        self._stop.set()
        self._interrupt()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout)
        self._thread = None
        self._close_stream()

    close = stop

    def _close_stream(self) -> None:
        """Mark the stream stopped (unless it ended on its own) and close every subscriber."""
        if self._state not in ("finished", "failed"):
            self._set_state("stopped")
        with self._lock:
            subs = list(self._subscribers)
        for q in subs:
            q.close()

    def _interrupt(self) -> None:
        """Wake a blocked :meth:`_grab` (subclasses override when they can)."""

    def __enter__(self) -> Source:
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def join(self, timeout: float | None = None) -> None:
        """Wait for the capture thread to end (a finite source reaching its end)."""
        t = self._thread
        if t is not None:
            t.join(timeout)

    # ------------------------------------------------------------- internals
    def _set_state(self, state: SourceState) -> None:
        with self._latest_cond:
            self._state = state
            self._latest_cond.notify_all()

    def _error(self, text: str) -> None:
        with self._lock:
            self._errors += 1
            self._last_error = text

    def publish(self, timestamp_ns: int, data: Any, meta: Mapping[str, Any] | None = None
                ) -> Sample:
        """Stamp and distribute one frame (called by the capture thread)."""
        with self._latest_cond:
            sample = Sample(self.name, self.kind, self._seq, int(timestamp_ns), data,
                            dict(meta or {}))
            self._seq += 1
            now = time.monotonic()
            self._times.append(now)
            self._last_mono = now
            self._latest = sample
            subs = list(self._subscribers)
            listeners = list(self._listeners)
            self._latest_cond.notify_all()
        for q in subs:
            q.put(sample)
        for cb in listeners:
            cb(sample)
        return sample

    def _run(self) -> None:
        backoff = self.backoff_initial_s
        opened_before = False
        while not self._stop.is_set():
            try:
                self._open()
            except Exception as exc:
                self._error(f"cannot open {self.describe()}: {exc}")
                if not self.reconnect or self.finite:  # a file does not come back
                    self._set_state("failed")
                    return
                self._set_state("reconnecting")
                self._stop.wait(backoff)
                backoff = min(2 * backoff, self.backoff_max_s)
                continue
            if opened_before:
                with self._lock:
                    self._reconnects += 1
            opened_before = True
            self._set_state("running")
            lost = False
            got_frame = False
            try:
                while not self._stop.is_set():
                    try:
                        item = self._grab()
                    except Exception as exc:
                        if self._stop.is_set():
                            break
                        self._error(f"read from {self.describe()} failed: {exc}")
                        lost = True
                        break
                    if item is None:
                        if self._stop.is_set():
                            break
                        if self.finite:
                            self._set_state("finished")
                            return
                        self._error(f"stream {self.describe()} lost (no frame)")
                        lost = True
                        break
                    got_frame = True
                    self.publish(*item)
            finally:
                try:
                    self._close()
                except Exception as exc:  # noqa: BLE001 - closing must not kill the thread
                    self._error(f"closing {self.describe()} failed: {exc}")
            if lost:
                if not self.reconnect or self.finite:  # a broken file would replay again
                    self._set_state("failed")
                    return
                if got_frame:
                    backoff = self.backoff_initial_s
                self._set_state("reconnecting")
                self._stop.wait(backoff)
                backoff = min(2 * backoff, self.backoff_max_s)


#: Rig YAML ``type:`` -> factory ``(name, options mapping, key path) -> Source``.
SOURCE_TYPES: dict[str, Callable[[str, Mapping[str, Any], str], Source]] = {}


def register_source_type(type_name: str,
                         factory: Callable[[str, Mapping[str, Any], str], Source]) -> None:
    """Make ``type: <type_name>`` usable in rig YAML files (e.g. a vendor SDK sonar).

    Parameters
    ----------
    type_name : str
        The value of ``sources[i].type``.
    factory : callable
        ``factory(name, options, key)`` returning a :class:`Source`; ``options`` is the
        source's YAML mapping without ``name`` and ``type``, ``key`` its key path (raise
        :class:`~sonoptic.acquisition.errors.RigConfigError` with it for bad options).

    Raises
    ------
    AcquisitionError
        If ``type_name`` is taken already.
    """
    if not isinstance(type_name, str) or not type_name:
        raise ValueError(f"type_name must be a non-empty string, got {type_name!r}")
    if type_name in SOURCE_TYPES:
        raise AcquisitionError(f"source type {type_name!r} is registered already")
    SOURCE_TYPES[type_name] = factory


class SourceSet:
    """Named streams of a rig or a replay: ``sources`` maps names to :class:`Source`."""

    sources: dict[str, Source]

    @property
    def cameras(self) -> list[str]:
        return [n for n, s in self.sources.items() if s.kind == "camera"]

    @property
    def sonars(self) -> list[str]:
        return [n for n, s in self.sources.items() if s.kind == "sonar"]

    def latest(self, name: str) -> Sample | None:
        """The freshest sample of source ``name``."""
        try:
            return self.sources[name].latest()
        except KeyError:
            raise KeyError(f"no source {name!r}; sources: {', '.join(self.sources)}") from None

    def latest_all(self) -> dict[str, Sample | None]:
        return {n: s.latest() for n, s in self.sources.items()}

    def health(self) -> dict[str, SourceHealth]:
        return {n: s.health() for n, s in self.sources.items()}
