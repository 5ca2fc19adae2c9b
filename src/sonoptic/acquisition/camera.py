"""Camera sources through OpenCV ``VideoCapture``: device index, RTSP/HTTP URL, video file.

IP cameras such as the article's (Otaq Eagle IPZ/4000) stream RTSP (H.264) or HTTP
MJPEG; USB cameras are device indices (``0``) or ``/dev/videoN``; a video file plays
back at its own frame rate (``realtime``), looping on request. Every frame is stamped
with the wall clock right after ``VideoCapture.read`` returns it.

References
----------
.. [1] OpenCV ``cv::VideoCapture`` (FFmpeg backend: ``CAP_PROP_OPEN_TIMEOUT_MSEC``,
       ``CAP_PROP_READ_TIMEOUT_MSEC``).
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import cv2
import numpy as np

from sonoptic.acquisition.source import Source

__all__ = ["STREAM_SCHEMES", "CameraSource", "parse_camera_url"]

#: URL schemes handed to OpenCV's FFmpeg backend.
STREAM_SCHEMES = ("rtsp", "rtsps", "rtmp", "http", "https", "udp", "tcp")


def parse_camera_url(url: str | int) -> str | int:
    """Check a camera address: a device index, ``/dev/videoN``, a stream URL or a file.

    Returns
    -------
    int or str
        The index, or the URL / path as given.

    Raises
    ------
    ValueError
        For a negative index, a URL with an unknown scheme or no host, or a file that does
        not exist; the message quotes the value.
    """
    if isinstance(url, bool):
        raise ValueError(f"camera url must be a device index, URL or file, got {url!r}")
    if isinstance(url, int):
        if url < 0:
            raise ValueError(f"camera device index must be >= 0, got {url}")
        return url
    if not isinstance(url, str) or not url.strip():
        raise ValueError(f"camera url must be a device index, URL or file, got {url!r}")
    text = url.strip()
    if text.isdigit():
        return int(text)
    parts = urlsplit(text)
    if parts.scheme and len(parts.scheme) > 1:  # 1 letter: a Windows drive
        if parts.scheme == "file":
            text = parts.path
        elif parts.scheme not in STREAM_SCHEMES:
            raise ValueError(f"camera url {url!r}: unknown scheme {parts.scheme!r} (expected "
                             f"{', '.join(STREAM_SCHEMES)}, a device index or a file)")
        else:
            if not parts.hostname:
                raise ValueError(f"camera url {url!r}: no host name")
            try:
                _ = parts.port
            except ValueError:
                raise ValueError(f"camera url {url!r}: bad port") from None
            return text
    if text.startswith("/dev/"):
        return text
    if not Path(text).exists():
        raise ValueError(f"camera file {url!r} does not exist")
    return text


class CameraSource(Source):
    """A camera read through OpenCV ``VideoCapture``.

    Parameters
    ----------
    name : str
        Stream name (``"camera1"``).
    url : int or str
        Device index, ``/dev/videoN``, stream URL (``rtsp://``, ``http://`` MJPEG, ...)
        or video file; checked by :func:`parse_camera_url`.
    width, height : int, optional
        Requested capture size (devices only; streams and files keep theirs).
    fps : float, optional
        Requested device frame rate; for files the playback rate (default: the file's).
    loop : bool
        Video files: start again at the end instead of finishing.
    realtime : bool
        Video files: pace frames at ``fps`` (default True); False reads as fast as possible.
    open_timeout_s, read_timeout_s : float
        Network streams: give up opening / waiting for a frame after this long (the source
        then reconnects with back-off).
    **kwargs
        Passed to :class:`~sonoptic.acquisition.source.Source` (``queue_size``,
        ``reconnect``, ``backoff_initial_s``, ``backoff_max_s``).
    """

    kind = "camera"

    def __init__(self, name: str, url: str | int, *, width: int | None = None,
                 height: int | None = None, fps: float | None = None, loop: bool = False,
                 realtime: bool = True, open_timeout_s: float = 5.0,
                 read_timeout_s: float = 5.0, **kwargs: Any) -> None:
        super().__init__(name, **kwargs)
        self.url = parse_camera_url(url)
        self.width, self.height, self.fps = width, height, fps
        self.loop = bool(loop)
        self.realtime = bool(realtime)
        self.open_timeout_s = float(open_timeout_s)
        self.read_timeout_s = float(read_timeout_s)
        self.is_file = isinstance(self.url, str) and not self.url.startswith("/dev/") \
            and "://" not in self.url
        self.finite = self.is_file and not self.loop
        self._cap: Any = None
        self._period_s = 0.0
        self._next_t = 0.0

    def describe(self) -> str:
        return f"camera {self.name} ({self.url})"

    def _open(self) -> None:
        url = self.url
        if isinstance(url, str) and "://" in url:
            params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, int(self.open_timeout_s * 1000),
                      cv2.CAP_PROP_READ_TIMEOUT_MSEC, int(self.read_timeout_s * 1000)]
            cap = cv2.VideoCapture(url, cv2.CAP_FFMPEG, params)
        elif self.is_file:
            if not os.path.exists(str(url)):
                raise FileNotFoundError(f"{url}: no such video file")
            cap = cv2.VideoCapture(str(url))
        else:
            cap = cv2.VideoCapture(url)
        if not cap.isOpened():
            cap.release()
            raise OSError(f"OpenCV VideoCapture cannot open {url!r}")
        if not self.is_file:
            if self.width:
                cap.set(cv2.CAP_PROP_FRAME_WIDTH, float(self.width))
            if self.height:
                cap.set(cv2.CAP_PROP_FRAME_HEIGHT, float(self.height))
            if self.fps:
                cap.set(cv2.CAP_PROP_FPS, float(self.fps))
        rate = self.fps or cap.get(cv2.CAP_PROP_FPS) or 0.0
        self._period_s = 1.0 / rate if (self.is_file and self.realtime and rate > 0) else 0.0
        self._next_t = time.monotonic()
        self._cap = cap

    def _grab(self) -> tuple[int, Any] | None:
        cap = self._cap
        if cap is None:
            return None
        if self._period_s:
            delay = self._next_t - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            self._next_t = max(self._next_t + self._period_s, time.monotonic() - self._period_s)
        ok, bgr = cap.read()
        stamp = time.time_ns()
        if not ok or bgr is None:
            if self.is_file and self.loop:
                cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                ok, bgr = cap.read()
                stamp = time.time_ns()
            if not ok or bgr is None:
                return None
        if bgr.ndim == 2:
            rgb = cv2.cvtColor(bgr, cv2.COLOR_GRAY2RGB)
        else:
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        return stamp, np.ascontiguousarray(rgb)

    def _close(self) -> None:
        cap, self._cap = self._cap, None
        if cap is not None:
            cap.release()
