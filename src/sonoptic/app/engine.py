"""The GUI's core, independent of the web layer: render thread, metrics, commands.

:class:`Engine` takes frame sets from a :class:`~sonoptic.app.source.RigSource`, renders
the panes under the current :class:`~sonoptic.app.views.ViewSettings`, encodes each as
JPEG once (shared by every client) and hands it to the :class:`~sonoptic.app.hub.FrameHub`.
Only panes someone watches are rendered (all of them while nobody streams, for the HTTP
API), each at the largest size a viewer shows it (the box its stream names), and a
render always starts from the newest frame set, so nothing stale is queued. The render
runs on its own thread (OpenCV releases the GIL), never on the server's event loop.
A second thread computes the image-quality figures (UIQM, UCIQE of the camera panes,
CNR of the sonar pane) at a low rate from the newest images, off the frame path.
:meth:`Engine.command` validates and executes one control message (the same for the
WebSocket and HTTP).
"""

from __future__ import annotations

import json
import math
import threading
import time
import warnings
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from sonoptic.app.fusion_view import StereoPlaneFitter
from sonoptic.app.hub import EncodedFrame, FrameHub
from sonoptic.app.security import RateLimiter, SecurityError, safe_child
from sonoptic.app.source import TILT_LIMIT_DEG, FrameSet, RigSource, SourceError
from sonoptic.app.views import (
    PANES,
    ControlError,
    ViewSettings,
    camera_work_image,
    render_panes,
)

__all__ = ["Engine", "stamp_code", "read_stamp"]

#: Per enhancement preset: the sliders to show and its values (sent with the telemetry).
_PRESETS = ViewSettings.presets()

_STAMP_BITS = 24
_STAMP_CELL = 6


def stamp_code(img: NDArray[np.uint8], value: int) -> None:
    """Paint ``value`` (24 bits) as black/white cells in the top-left corner, in place.

    Used only by the benchmark (``Engine(stamp=True)``) to find which frame a browser
    displays; :func:`read_stamp` decodes it.
    """
    c = _STAMP_CELL
    h = min(img.shape[0], 2 * c)
    img[:h, : (_STAMP_BITS + 2) * c] = 0
    for i in range(_STAMP_BITS):
        if (value >> i) & 1:
            img[c // 2: c // 2 + c, (i + 1) * c: (i + 2) * c] = 255


def read_stamp(img: NDArray[np.uint8]) -> int:
    """Decode :func:`stamp_code` (from an RGB or grey image)."""
    c = _STAMP_CELL
    g = img if img.ndim == 2 else img.mean(axis=2)
    v = 0
    for i in range(_STAMP_BITS):
        cell = g[c // 2 + 1: c // 2 + c - 1, (i + 1) * c + 1: (i + 2) * c - 1]
        if float(cell.mean()) > 127:
            v |= 1 << i
    return v


class _Rate:
    """Frames/s and latency over the last few seconds."""

    def __init__(self) -> None:
        self.times: deque[float] = deque(maxlen=120)
        self.lat_ms: deque[float] = deque(maxlen=120)

    def add(self, t: float, latency_ms: float) -> None:
        self.times.append(t)
        self.lat_ms.append(latency_ms)

    def fps(self, now: float) -> float:
        recent = [t for t in self.times if now - t <= 2.0]
        if len(recent) < 2:
            return 0.0
        span = max(now - recent[0], recent[-1] - recent[0])
        return (len(recent) - 1) / span if span > 0 else 0.0

    def latency(self) -> float | None:
        if not self.lat_ms:
            return None
        return float(np.median(list(self.lat_ms)[-25:]))


class Engine:
    """Render, encode and serve the panes of one rig source.

    Parameters
    ----------
    source : RigSource
        Frames and devices.
    output_dir : Path
        The only folder the server writes to (recordings, snapshots).
    fan_height : int
        Height of the sonar and fused fan images in pixels.
    stamp : bool
        Paint the frame number into each pane (benchmark only).
    metrics_period_s : float
        Seconds between two quality-figure updates.
    """

    def __init__(self, source: RigSource, output_dir: Path, *, fan_height: int = 720,
                 stamp: bool = False, metrics_period_s: float = 2.0) -> None:
        self.source = source
        self.output_dir = Path(output_dir)
        self.output_dir.mkdir(parents=True, exist_ok=True)
        self.fan_height = int(fan_height)
        self.stamp = stamp
        self.metrics_period_s = float(metrics_period_s)
        self.hub = FrameHub(PANES)
        self.settings = ViewSettings()
        self._settings_lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._rates = {p: _Rate() for p in PANES}
        self._rgb: dict[str, NDArray[np.uint8]] = {}
        self._raw: dict[str, NDArray[np.uint8]] = {}
        self._work: dict[str, NDArray[np.uint8]] = {}
        self._polar: NDArray[Any] | None = None
        self._polar_mask: NDArray[np.bool_] | None = None
        self._fan: dict[str, Any] | None = None
        self._sonar_max_m: float | None = None
        self.metrics: dict[str, dict[str, float | None]] = {}
        self.render_error: str | None = None
        self.pane_errors: dict[str, str] = {}
        self.pane_notes: dict[str, str] = {}
        self.limiter = RateLimiter(rate=15.0, burst=8)
        self.events: deque[dict[str, Any]] = deque(maxlen=50)
        self.capture_log: dict[int, int] = {}
        self._pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="sonoptic-jpeg")
        self.stereo = StereoPlaneFitter()
        self._render_lock = threading.Lock()  # the loop's and a snapshot's render
        self._timings: deque[dict[str, float]] = deque(maxlen=50)
        self.watched: tuple[str, ...] = PANES

    # ----------------------------------------------------------------- lifecycle
    def start(self) -> None:
        self.source.start()
        for target, name in ((self._render_loop, "sonoptic-render"),
                             (self._metrics_loop, "sonoptic-metrics")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=5)
        self._threads.clear()
        self._pool.shutdown(wait=True)
        self.stereo.close()
        self.source.close()

    # ----------------------------------------------------------------- render
    def _render_loop(self) -> None:
        seq = 0
        while not self._stop.is_set():
            fs = self.source.wait_next(seq, timeout=0.5)
            if fs is None:
                continue
            seq = fs.seq
            try:
                self._render(fs)
                self.render_error = None
            except Exception as exc:  # a bad frame must not end the view
                self.render_error = f"{type(exc).__name__}: {exc}"
                time.sleep(0.05)

    def _targets(self) -> tuple[tuple[str, ...], dict[str, tuple[int, int] | None]]:
        """The panes to render and the box each is shown in (None: full size)."""
        viewers = self.hub.viewers()
        if not viewers:  # nobody streams: every pane at full size (HTTP API, tests)
            return PANES, {}
        display: dict[str, tuple[int, int] | None] = {}
        for pane, boxes in viewers.items():
            known = [b for b in boxes if b is not None]
            display[pane] = (None if len(known) < len(boxes) else
                             (max(b[0] for b in known), max(b[1] for b in known)))
        return tuple(p for p in PANES if p in viewers), display

    def _render(self, fs: FrameSet) -> None:
        with self._settings_lock:
            s = self.settings
        want, display = self._targets()
        self.watched = want
        t_start = time.perf_counter()
        with self._render_lock:
            # (no executor: the camera and sonar enhancements already split their rows
            # over two threads; running the panes at once measured no faster)
            panes = render_panes(fs, s, fan_height=self.fan_height, stereo=self.stereo,
                                 panes=want, display=display)
        t_render = time.perf_counter()
        params = [cv2.IMWRITE_JPEG_QUALITY, s.jpeg_quality]
        if self.stamp:
            self.capture_log[fs.seq] = fs.capture_wall_ns

        def encode(item: tuple[str, NDArray[np.uint8]]) -> tuple[str, NDArray[np.uint8],
                                                                   bytes | None]:
            name, rgb = item
            if self.stamp:
                rgb = np.ascontiguousarray(rgb).copy()
                stamp_code(rgb, fs.seq)
            ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params)
            return name, rgb, buf.tobytes() if ok else None

        # JPEG once per pane and frame; large panes two at a time (OpenCV releases the
        # GIL), small ones (< 0.5 MP each, ~0.5 ms) right here: handing them to a pool
        # thread costs more than the encode on a busy machine
        items = list(panes.images.items())
        big = any(rgb.shape[0] * rgb.shape[1] > 500_000 for _, rgb in items)
        for name, rgb, jpeg in (self._pool.map(encode, items) if big else map(encode, items)):
            if jpeg is None:
                continue
            if name == "fused":  # the camera panes' figures: see _metrics_loop
                self._rgb[name] = rgb
            self.hub.publish(name, EncodedFrame(fs.seq, jpeg, rgb, fs.capture_wall_ns,
                                                fs.timestamp_ns))
            self._rates[name].add(time.monotonic(), (time.time_ns() - fs.capture_wall_ns) / 1e6)
        t_end = time.perf_counter()
        self._timings.append({**panes.timings, "render": (t_render - t_start) * 1e3,
                              "encode": (t_end - t_render) * 1e3,
                              "total": (t_end - t_start) * 1e3,
                              "age_at_start": (time.time_ns() - fs.capture_wall_ns) / 1e6
                              - (t_end - t_start) * 1e3})
        if self.stamp:
            if len(self.capture_log) > 5000:
                for k in sorted(self.capture_log)[:1000]:
                    del self.capture_log[k]
        self._raw = fs.images
        self._work = panes.work
        self.pane_errors = panes.errors
        self.pane_notes = panes.notes
        if fs.sonar is not None:
            self._sonar_max_m = float(fs.sonar.range_max_m)
        if panes.sonar_polar is None and fs.sonar is not None:
            return  # the fan was not rendered (nobody watches it): keep the last one
        self._polar = panes.sonar_polar
        mask = fs.sonar_mask
        if mask is not None and panes.sonar_polar is not None:
            mask = mask[: panes.sonar_polar.shape[0]]
        self._polar_mask = mask
        g = panes.fan_geometry
        self._fan = None if g is None else {
            "width": g.shape[1], "height": g.shape[0], "x0_m": g.x0_m, "ytop_m": g.ytop_m,
            "metres_per_pixel": g.metres_per_pixel,
            "bearing_edges_deg": [math.degrees(b) for b in g.bearing_edges_rad],
            "range_edges_m": list(g.range_edges_m)}

    # ----------------------------------------------------------------- metrics
    def _metrics_loop(self) -> None:
        from sonoptic.metrics import cnr, uciqe, uiqm
        from sonoptic.sim.dataset import cnr_rois

        while not self._stop.wait(self.metrics_period_s):
            out: dict[str, dict[str, float | None]] = {}
            watched = self.watched
            with self._settings_lock:
                s = self.settings
            for name in ("camera1", "camera2", "fused"):
                if self.hub.latest(name) is None:
                    continue
                if name not in watched:  # nobody looks: keep the last figures
                    if name in self.metrics:
                        out[name] = self.metrics[name]
                    continue
                # a camera's figures come from its image at the working size, so they do
                # not depend on how large a viewer shows the pane
                img = self._work.get(name) if name != "fused" else self._rgb.get(name)
                if img is None and name in self._raw:
                    try:
                        img = camera_work_image(self._raw[name], s)
                    except Exception:
                        img = None
                if img is None:
                    continue
                try:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        out[name] = {"uiqm": round(float(uiqm(img).uiqm), 3),
                                     "uciqe": round(float(uciqe(img).uciqe), 3)}
                except Exception:
                    out[name] = {"uiqm": None, "uciqe": None}
            polar, mask = self._polar, self._polar_mask
            if polar is not None:
                val: float | None = None
                if mask is not None and mask.shape == polar.shape and mask.any():
                    try:
                        t, b = cnr_rois(mask)
                        val = round(cnr(polar, t, b), 3)
                    except ValueError:
                        val = None
                out["sonar"] = {"cnr": val}
            self.metrics = out

    # ----------------------------------------------------------------- status
    def status(self) -> dict[str, Any]:
        """The telemetry message (JSON-ready)."""
        now = time.monotonic()
        panes = {}
        for p in PANES:
            fr = self.hub.latest(p)
            r = self._rates[p]
            age = None if not r.times else now - r.times[-1]
            panes[p] = {"fps": round(r.fps(now), 1),
                        "latency_ms": None if r.latency() is None else round(r.latency() or 0, 1),
                        "live": fr is not None and age is not None and age < 2.0,
                        "width": None if fr is None else int(fr.rgb.shape[1]),
                        "height": None if fr is None else int(fr.rgb.shape[0]),
                        "seq": None if fr is None else fr.seq,
                        "error": self.pane_errors.get(p),
                        "note": self.pane_notes.get(p),
                        "watched": p in self.watched}
        with self._settings_lock:
            current = self.settings
        return {"type": "status", "time": datetime.now(UTC).isoformat(timespec="seconds"),
                "panes": panes, "metrics": self.metrics, "devices": self.source.status(),
                "settings": current.to_dict(), "enhancement": current.enhancement_summary(),
                "presets": _PRESETS, "fan": self._fan, "render_error": self.render_error,
                "sonar_max_range_m": self._sonar_max_m, "stage_ms": self.stage_ms()}

    def stage_ms(self) -> dict[str, float]:
        """Median milliseconds per render stage over the last 50 frame sets.

        Keys: the :func:`~sonoptic.app.views.render_panes` stages (``camera_resize``,
        ``camera_enhance``, ``sonar_prepare``, ``fan``, ``overlay``, ``fusion``,
        ``display_resize``), ``render`` (all of them), ``encode`` (JPEG of the watched
        panes and hand-off), ``total``, and ``age_at_start`` (how old the frame set was
        when its render started: capture, synchronisation and waiting).
        """
        rows = list(self._timings)
        if not rows:
            return {}
        return {k: round(float(np.median([r.get(k, 0.0) for r in rows])), 2) for k in rows[-1]}

    # ----------------------------------------------------------------- commands
    def command(self, msg: Any, *, client: str = "") -> dict[str, Any]:
        """Validate and run one control message; returns the reply (``ok`` or ``error``)."""
        try:
            result = self._dispatch(msg, client)
            reply = {"type": "reply", "ok": True, "cmd": msg.get("cmd"), **result}
        except (ControlError, SourceError, SecurityError) as exc:
            reply = {"type": "reply", "ok": False, "cmd": msg.get("cmd") if isinstance(
                msg, dict) else None, "error": str(exc)}
        except Exception as exc:  # e.g. a device or disk failure: reported, never fatal
            reply = {"type": "reply", "ok": False,
                     "cmd": msg.get("cmd") if isinstance(msg, dict) else None,
                     "error": f"{type(exc).__name__}: {exc}"}
        if "id" in (msg if isinstance(msg, dict) else {}):
            reply["id"] = msg["id"]
        self.events.append({"time": time.time(), **{k: v for k, v in reply.items()
                                                      if k in ("cmd", "ok", "error", "file")}})
        return reply

    def _rate(self, kind: str, client: str) -> None:
        if not self.limiter.allow(f"{kind}:{client}") or not self.limiter.allow(f"{kind}:*"):
            raise ControlError(f"{kind}: too many commands, slow down (limit "
                               f"{self.limiter.rate:g}/s)")

    def _dispatch(self, msg: Any, client: str) -> dict[str, Any]:
        if not isinstance(msg, dict):
            raise ControlError(f"a command must be a JSON object, got {msg!r:.80}")
        cmd = msg.get("cmd")
        if cmd == "lights":
            self._rate("lights", client)
            on = msg.get("on")
            level = msg.get("intensity")
            if on is not None and not isinstance(on, bool):
                raise ControlError(f"lights: 'on' must be true or false, got {on!r}")
            if level is not None and (isinstance(level, bool) or not isinstance(
                    level, int | float) or not math.isfinite(level) or not 0 <= level <= 1):
                raise ControlError(f"lights: 'intensity' must be a number within 0..1, "
                                   f"got {level!r}")
            if on is None and level is None:
                raise ControlError("lights: give 'on' and/or 'intensity'")
            self.source.set_lights(on=on, intensity=None if level is None else float(level))
            return {}
        if cmd == "tilt":
            self._rate("tilt", client)
            sensor, deg = msg.get("sensor"), msg.get("deg")
            if not isinstance(sensor, str):
                raise ControlError(f"tilt: 'sensor' must be a sensor name, got {sensor!r}")
            if isinstance(deg, bool) or not isinstance(deg, int | float) or not math.isfinite(
                    deg) or abs(deg) > TILT_LIMIT_DEG:
                raise ControlError(f"tilt: 'deg' must be a number within -45..45, got {deg!r}")
            self.source.set_tilt(sensor, float(deg))
            return {}
        if cmd == "settings":
            values = msg.get("values")
            if not isinstance(values, dict):
                raise ControlError(f"settings: 'values' must be an object of name: value, "
                                   f"got {values!r:.80}")
            with self._settings_lock:
                self.settings = self.settings.updated(values)  # validates every key first
            return {}
        if cmd == "record":
            action = msg.get("action")
            if action == "start":
                name = msg.get("name") or datetime.now(UTC).strftime("rec_%Y%m%d_%H%M%S")
                path = safe_child(self.output_dir, name)
                if path.exists():
                    raise SecurityError(f"recording {name!r} exists already in the output "
                                        "folder; choose another name")
                self.source.start_recording(path)
                return {"file": path.name}
            if action == "stop":
                return self.source.stop_recording()
            raise ControlError(f"record: 'action' must be 'start' or 'stop', got {action!r}")
        if cmd == "snapshot":
            return self.snapshot(msg.get("name"))
        if cmd == "marker":
            label = msg.get("label", "")
            if not isinstance(label, str) or len(label) > 200:
                raise ControlError(f"marker: 'label' must be a string of <= 200 characters, "
                                   f"got {label!r:.80}")
            payload: dict[str, Any] = {"label": label, "wall_time": time.time()}
            for key, lo, hi in (("bearing_deg", -180, 180), ("range_m", 0, 1000)):
                v = msg.get(key)
                if v is not None:
                    if isinstance(v, bool) or not isinstance(v, int | float) or not (
                            math.isfinite(v) and lo <= v <= hi):
                        raise ControlError(f"marker: {key!r} must be within {lo}..{hi}, "
                                           f"got {v!r}")
                    payload[key] = float(v)
            pane = msg.get("pane")
            if pane is not None and pane not in PANES:
                raise ControlError(f"marker: unknown pane {pane!r}; panes: {list(PANES)}")
            payload["pane"] = pane
            self.source.add_marker(payload)
            return {"marker": payload}
        if cmd == "replay":
            action = msg.get("action")
            if action not in ("play", "pause", "seek", "speed"):
                raise ControlError(f"replay: 'action' must be play, pause, seek or speed, "
                                   f"got {action!r}")
            pos, speed = msg.get("position_s"), msg.get("speed")
            for key, v in (("position_s", pos), ("speed", speed)):
                if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)
                                      or not math.isfinite(v)):
                    raise ControlError(f"replay: {key!r} must be a number, got {v!r}")
            return self.source.replay_command(action=action, position_s=pos, speed=speed)
        raise ControlError(f"unknown command {cmd!r}; commands: lights, tilt, settings, "
                           "record, snapshot, marker, replay")

    # ----------------------------------------------------------------- snapshot
    def snapshot(self, name: Any = None) -> dict[str, Any]:
        """PNG of every pane plus ``metrics.json`` into a new folder of the output folder."""
        if name is None:
            name = datetime.now(UTC).strftime("snapshot_%Y%m%d_%H%M%S_%f")
        folder = safe_child(self.output_dir, name)
        if folder.exists():
            raise SecurityError(f"snapshot {name!r} exists already in the output folder")
        folder.mkdir()
        files = []
        fs = self.source.latest()
        full: dict[str, NDArray[np.uint8]] = {}
        if fs is not None:  # every pane of the newest frame set at full size
            with self._settings_lock:
                s = self.settings
            try:
                with self._render_lock:
                    full = render_panes(fs, s, fan_height=self.fan_height,
                                        stereo=self.stereo).images
            except Exception:  # the panes as last shown, then
                full = {}
        for pane in PANES:
            img = full.get(pane)
            if img is None:
                fr = self.hub.latest(pane)
                if fr is None:
                    continue
                img = fr.rgb
            path = folder / f"{pane}.png"
            cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
            files.append(path.name)
        status = self.status()
        meta = {"time": status["time"], "metrics": self.metrics, "panes": status["panes"],
                "settings": status["settings"], "enhancement": status["enhancement"],
                "devices": status["devices"]}
        (folder / "metrics.json").write_text(json.dumps(meta, indent=2, default=str))
        files.append("metrics.json")
        return {"file": folder.name, "files": files}
