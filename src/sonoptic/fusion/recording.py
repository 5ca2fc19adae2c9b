"""Rig recordings for fusion: a simulated dataset folder or a ROS 2 bag, read as
synchronous rig frames (every camera's image paired with a sonar ping by timestamp).

:func:`open_recording` checks the recording against a calibration (the rig it was made
with when the recording says, every calibrated camera's stream present, the sonar
stream present) and returns a :class:`Recording` to iterate.
"""

from __future__ import annotations

import json
import os
import queue
import threading
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from sonoptic.calibration.model import RigCalibration
from sonoptic.fusion.geometry import FusionError
from sonoptic.sonar.frame import SonarFrame

__all__ = ["RigFrame", "Recording", "VideoSink", "open_recording", "prefetch"]


@dataclass
class RigFrame:
    """One synchronous rig frame: the sonar ping and each camera's nearest image."""

    index: int
    timestamp_ns: int
    images: dict[str, NDArray[np.uint8]]
    sonar: SonarFrame
    dt_s: dict[str, float]


@dataclass
class Recording:
    """An opened recording: ``len()`` rig frames (the sonar pings), iterate for frames."""

    path: Path
    kind: str
    cameras: list[str]
    n_frames: int
    _iter: Any
    rig_name: str | None = None

    def __len__(self) -> int:
        return self.n_frames

    def __iter__(self) -> Iterator[RigFrame]:
        return iter(self._iter())


def _dataset(path: Path, calib: RigCalibration, cameras: Sequence[str]) -> Recording:
    from sonoptic.calibration.truth import rig_name_for
    from sonoptic.io.native import open_npz
    from sonoptic.io.optical import read_image

    mpath = path / "manifest.json" if path.is_dir() else path
    try:
        man = json.loads(mpath.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise FusionError(f"{mpath}: cannot read the dataset manifest: {exc}") from None
    root = mpath.parent
    frames = man.get("frames")
    if not isinstance(frames, list) or not frames:
        raise FusionError(f"{mpath}: key 'frames': expected a non-empty list")
    rig = man.get("scene", {}).get("rig")
    rig_name = str(man.get("rig_name") or (rig_name_for(rig) if rig else "")) or None
    if rig_name and calib.rig_name not in ("rig", rig_name):
        raise FusionError(f"{mpath}: the recording is from rig {rig_name!r} but the "
                          f"calibration is for rig {calib.rig_name!r}")
    for c in cameras:
        if c not in frames[0].get("files", {}):
            have = sorted(k for k in frames[0].get("files", {}) if "_" not in k)
            raise FusionError(f"{mpath}: no camera stream {c!r} in the recording (it has "
                              f"{have}); the calibration needs {list(cameras)}")
    sf = man.get("sonar_file")
    if not sf or not (root / sf).exists():
        raise FusionError(f"{mpath}: the recording has no sonar stream (no 'sonar_file' / "
                          f"{root / (sf or 'sonar.npz')} missing)")
    src = open_npz(root / sf)
    n = min(len(src), len(frames))

    def it() -> Iterator[RigFrame]:
        try:
            for k in range(n):
                fr = frames[k]
                son = src[k]
                imgs = {c: read_image(root / fr["files"][c]) for c in cameras}
                yield RigFrame(k, int(son.timestamp_ns), imgs, son, {c: 0.0 for c in cameras})
        finally:
            src.close()

    return Recording(path, "dataset", list(cameras), n, it, rig_name)


def _camera_topic(topics: dict[str, str], camera: str, path: Path) -> str:
    from sonoptic.io.rosbag import COMPRESSED_IMAGE_MSGTYPE, IMAGE_MSGTYPE

    imgs = [t for t, m in topics.items() if m in (IMAGE_MSGTYPE, COMPRESSED_IMAGE_MSGTYPE)]
    mine = [t for t in imgs if camera in t.strip("/").split("/")]
    if not mine:
        raise FusionError(f"{path}: no image topic for camera {camera!r} (a topic such as "
                          f"/{camera}/image_raw); image topics: {sorted(imgs) or 'none'}")
    return sorted(mine)[0]


def _nearest(stream: Iterator[tuple[int, NDArray[np.uint8]]]
             ) -> Any:
    """A lookup ``f(t) -> (t_img, img)`` over a time-ordered image stream (forward only)."""
    buf: list[tuple[int, NDArray[np.uint8]]] = []
    done = [False]

    def pull() -> bool:
        if done[0]:
            return False
        try:
            buf.append(next(stream))
            return True
        except StopIteration:
            done[0] = True
            return False

    def at(t: int) -> tuple[int, NDArray[np.uint8]] | None:
        while (not buf or buf[-1][0] < t) and pull():
            pass
        while len(buf) > 2 and buf[1][0] <= t:
            buf.pop(0)
        if not buf:
            return None
        return min(buf, key=lambda x: abs(x[0] - t))

    return at


def _bag(path: Path, calib: RigCalibration, cameras: Sequence[str], max_dt_s: float,
         sonar_topic: str | None) -> Recording:
    from sonoptic.io.rosbag import bag_topics, open_rosbag, read_images, sonar_topics

    topics = bag_topics(path)
    stopics = sonar_topics(path)
    if sonar_topic is None:
        if not stopics:
            raise FusionError(f"{path}: the bag has no sonar stream (ProjectedSonarImage); "
                              f"topics: {sorted(topics)}")
        sonar_topic = stopics[0]
    elif sonar_topic not in stopics:
        raise FusionError(f"{path}: no sonar topic {sonar_topic!r}; sonar topics: {stopics}")
    cam_topics = {c: _camera_topic(topics, c, path) for c in cameras}
    src = open_rosbag(path, topic=sonar_topic)
    n = len(src)

    def it() -> Iterator[RigFrame]:
        finders = {c: _nearest(read_images(path, t)) for c, t in cam_topics.items()}
        try:
            for k in range(n):
                son = src[k]
                imgs: dict[str, NDArray[np.uint8]] = {}
                dts: dict[str, float] = {}
                for c, f in finders.items():
                    hit = f(int(son.timestamp_ns))
                    if hit is None:
                        raise FusionError(f"{path}: camera stream {cam_topics[c]!r} has no "
                                          "image")
                    dt = abs(hit[0] - int(son.timestamp_ns)) / 1e9
                    if dt > max_dt_s:
                        raise FusionError(
                            f"{path}: sonar ping {k} at t={son.timestamp_ns} ns has no image of "
                            f"{c!r} within {max_dt_s:g} s (nearest {dt:.3f} s away); raise "
                            "--max-dt or check the recording's clocks")
                    imgs[c], dts[c] = hit[1], dt
                yield RigFrame(k, int(son.timestamp_ns), imgs, son, dts)
        finally:
            src.close()

    return Recording(path, "bag", list(cameras), n, it)


def open_recording(path: str | os.PathLike[str], calibration: RigCalibration, *,
                   cameras: Sequence[str] | None = None, max_dt_s: float = 0.1,
                   sonar_topic: str | None = None) -> Recording:
    """Open a dataset folder (``manifest.json``) or a ROS 2 bag for fusion.

    Parameters
    ----------
    path : path
        Dataset folder / its manifest, or a bag directory / ``.mcap`` file.
    calibration : RigCalibration
    cameras : sequence of str, optional
        Cameras to read (default: every calibrated camera).
    max_dt_s : float
        Largest accepted time between a sonar ping and its paired image.
    sonar_topic : str, optional
        The bag's sonar topic when it has several.

    Raises
    ------
    FusionError
        A calibration for another rig, a missing camera or sonar stream, unpaired frames.
    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such recording")
    cams = list(calibration.cameras) if cameras is None else list(cameras)
    for c in cams:
        calibration.camera(c)
    if (p / "manifest.json").exists() or p.name == "manifest.json":
        return _dataset(p, calibration, cams)
    if p.suffix in (".mcap", ".db3") or (p / "metadata.yaml").exists() or (
            p.is_dir() and any(p.glob("*.mcap"))):
        return _bag(p, calibration, cams, max_dt_s, sonar_topic)
    raise FusionError(f"{p}: not a recording sonoptic can fuse (a dataset folder with "
                      "manifest.json, or a ROS 2 bag)")


def prefetch(iterator: Iterator[Any], depth: int = 2) -> Iterator[Any]:
    """Run ``iterator`` in a helper thread, ``depth`` items ahead (reading or simulating
    the next frame while this one is processed: two cores). Errors reach the consumer."""
    q: queue.Queue[tuple[str, Any]] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def work() -> None:
        try:
            for item in iterator:
                while not stop.is_set():
                    try:
                        q.put(("item", item), timeout=0.2)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            q.put(("end", None))
        except BaseException as exc:  # handed to the consumer
            q.put(("error", exc))

    th = threading.Thread(target=work, name="sonoptic-sim", daemon=True)
    th.start()
    try:
        while True:
            kind, val = q.get()
            if kind == "end":
                return
            if kind == "error":
                raise val
            yield val
    finally:
        stop.set()
        th.join(timeout=5)


class VideoSink:
    """A video file written by a helper thread (encoding overlaps the fusion of the next
    frame). ``write`` takes RGB uint8 frames of one size; ``close`` flushes and raises
    any error of the writer."""

    def __init__(self, path: str | os.PathLike[str], fps: float, *, depth: int = 4) -> None:
        self.path = Path(path)
        fourcc = {".mp4": "mp4v", ".avi": "MJPG", ".mkv": "mp4v"}.get(self.path.suffix.lower())
        if fourcc is None:
            raise FusionError(f"{self.path}: expected a .mp4, .avi or .mkv video file")
        if not fps > 0:
            raise FusionError(f"fps: expected > 0, got {fps!r}")
        self.fourcc, self.fps = fourcc, float(fps)
        self._q: queue.Queue[NDArray[np.uint8] | None] = queue.Queue(maxsize=depth)
        self._error: BaseException | None = None
        self._writer: Any = None
        self.frames = 0
        self._th = threading.Thread(target=self._run, name="sonoptic-video", daemon=True)
        self._th.start()

    def _run(self) -> None:
        while True:
            img = self._q.get()
            if img is None:
                break
            if self._error is not None:
                continue
            try:
                if self._writer is None:
                    h, w = img.shape[:2]
                    self._writer = cv2.VideoWriter(str(self.path),
                                                   cv2.VideoWriter.fourcc(*self.fourcc),
                                                   self.fps, (w, h))
                    if not self._writer.isOpened():
                        raise OSError(f"{self.path}: cannot open a {self.fourcc} video writer")
                self._writer.write(np.ascontiguousarray(img[..., ::-1]))
            except BaseException as exc:  # reported by write()/close()
                self._error = exc
        if self._writer is not None:
            self._writer.release()

    def write(self, rgb: NDArray[np.uint8]) -> None:
        if self._error is not None:
            raise self._error
        self._q.put(rgb)
        self.frames += 1

    def close(self) -> None:
        self._q.put(None)
        self._th.join()
        if self._error is not None:
            raise self._error
