"""Real OpenCV VideoCapture: a video file written here, and an HTTP MJPEG stream served on
loopback that stops and comes back (the source reconnects)."""

import socket
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import cv2
import numpy as np
import pytest

from sonoptic.acquisition import CameraSource, parse_camera_url


def _frame(k: int, w: int = 160, h: int = 120) -> np.ndarray:
    img = np.zeros((h, w, 3), np.uint8)
    img[:, : (k * 7) % w] = (200, 40, 40)  # a bar that grows frame by frame (RGB)
    return img


def test_video_file(tmp_path):
    path = tmp_path / "clip.avi"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (160, 120))
    assert vw.isOpened()
    for k in range(20):
        vw.write(cv2.cvtColor(_frame(k), cv2.COLOR_RGB2BGR))
    vw.release()
    src = CameraSource("cam", str(path), realtime=False)
    q = src.subscribe(maxsize=64)
    src.start()
    src.join(10.0)
    assert src.state == "finished"
    got = []
    while (s := q.get_nowait()) is not None:
        got.append(s)
    assert len(got) == 20
    stamps = [s.timestamp_ns for s in got]
    assert stamps == sorted(stamps) and abs(stamps[0] - time.time_ns()) < 30e9
    img = got[10].image
    assert img.shape == (120, 160, 3) and img.dtype == np.uint8
    # RGB order: the bar is red, 70 px wide in frame 10
    assert img[60, 30, 0] > 150 and img[60, 30, 2] < 90 and img[60, 120].max() < 60
    h = src.health()
    assert h.frames == 20 and h.errors == 0


def test_video_file_realtime_pacing(tmp_path):
    path = tmp_path / "clip.avi"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 20.0, (64, 48))
    for k in range(10):
        vw.write(cv2.cvtColor(_frame(k, 64, 48), cv2.COLOR_RGB2BGR))
    vw.release()
    src = CameraSource("cam", str(path))
    t0 = time.monotonic()
    src.start()
    src.join(10.0)
    assert 0.35 < time.monotonic() - t0 < 8.0  # 10 frames at the file's 20 fps ~ 0.45 s


class _Mjpeg:
    """An MJPEG-over-HTTP camera on 127.0.0.1 that can be switched off and on."""

    def __init__(self, port: int = 0) -> None:
        self.live = threading.Event()
        self.live.set()
        self.sent = 0
        owner = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self):  # noqa: N802 - http.server API
                self.send_response(200)
                self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
                self.end_headers()
                k = 0
                while owner.live.is_set():
                    ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(_frame(k), cv2.COLOR_RGB2BGR))
                    data = jpg.tobytes()
                    try:
                        self.wfile.write(b"--frame\r\nContent-Type: image/jpeg\r\n"
                                         b"Content-Length: %d\r\n\r\n" % len(data) + data
                                         + b"\r\n")
                    except OSError:
                        return
                    owner.sent += 1
                    k += 1
                    time.sleep(0.04)
                self.close_connection = True

            def log_message(self, *args):
                pass

        ThreadingHTTPServer.allow_reuse_address = True
        self.server = ThreadingHTTPServer(("127.0.0.1", port), Handler)
        self.server.daemon_threads = True
        self.port = self.server.server_address[1]
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def stop(self) -> None:
        self.live.clear()
        self.server.shutdown()
        self.server.server_close()


def _wait(pred, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.05)
    return False


def test_http_mjpeg_stream_and_reconnect():
    cam = _Mjpeg()
    port = cam.port
    src = CameraSource("ipcam", f"http://127.0.0.1:{port}/video.mjpg", open_timeout_s=2.0,
                       read_timeout_s=1.0, backoff_initial_s=0.2, backoff_max_s=0.5)
    try:
        src.start()
        assert _wait(lambda: src.health().frames >= 10, 10.0)
        s = src.latest()
        assert s is not None and s.image.shape == (120, 160, 3)
        assert src.health().fps > 2
        n_before = src.health().frames
        cam.stop()  # the camera goes away
        assert _wait(lambda: src.state == "reconnecting", 10.0)
        assert src.health().errors >= 1 and src.health().last_error
        cam = _Mjpeg(port)  # ... and comes back on the same address
        assert _wait(lambda: src.health().frames >= n_before + 10, 15.0)
        h = src.health()
        assert h.reconnects >= 1 and h.state == "running"
        assert h.last_frame_age_s is not None and h.last_frame_age_s < 3.0
    finally:
        src.stop()
        cam.stop()


def test_unreachable_stream_backs_off():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again: nothing listens there
    src = CameraSource("ipcam", f"http://127.0.0.1:{port}/x.mjpg", open_timeout_s=0.5,
                       backoff_initial_s=0.1, backoff_max_s=0.4)
    src.start()
    try:
        assert _wait(lambda: src.health().errors >= 3, 10.0)
        assert src.state == "reconnecting" and "cannot open" in src.health().last_error
    finally:
        src.stop()


@pytest.mark.parametrize("url, match", [
    ("ftp://host/x", "unknown scheme 'ftp'"), ("rtsp://", "no host"),
    ("http://cam:99999/x", "bad port"), ("/no/such/video.mp4", "does not exist"), (-1, ">= 0"),
])
def test_bad_camera_urls(url, match):
    with pytest.raises(ValueError, match=match):
        parse_camera_url(url)


def test_corrupt_video_file_fails_instead_of_looping(tmp_path):
    path = tmp_path / "broken.avi"
    path.write_bytes(b"RIFF\x00\x00\x00\x00AVI garbage" * 10)
    src = CameraSource("cam", str(path), backoff_initial_s=0.05, backoff_max_s=0.1)
    src.start()
    src.join(10)
    h = src.health()
    assert h.frames == 0 and h.errors >= 1
    assert src.state == "failed" and "cannot open" in h.last_error
    src.stop()
