"""Calibrate from a ROS 2 bag: camera and sonar topics, paired by time, still views chosen.

:func:`calibrate_bag` is what ``sonoptic calibrate BAG`` runs on a bag (a directory with
``metadata.yaml`` and ``.mcap`` / ``.db3`` files, or one such file) as ``sonoptic record``
writes it; :func:`load_bag_views` gives the same observations
(:class:`~sonoptic.calibration.pipeline.View`) the dataset-folder path builds, so both
methods, hand-picked points and given intrinsics work alike.

Topics
------
Cameras: every ``sensor_msgs/msg/Image`` or ``CompressedImage`` topic, the camera named
by the topic's first component (``/camera1/image_raw/compressed`` -> ``camera1``); when a
camera has both, the raw (lossless) one is read. The sonar: the bag's only
``marine_acoustic_msgs/msg/ProjectedSonarImage`` topic (``/sonar/image`` -> ``sonar``).
``camera_topics`` / ``sonar_topic`` choose others. The sonar's tilt (the vertical the
automatic sonar corner detector needs) is read from ``/rig/tilt`` (the joint of the
tilt device whose ``sensor`` is the sonar in ``/rig/description``, else
``tilt_<sonar>``) at each ping, unless ``sonar_tilt_deg`` is given.

Pairing and views
-----------------
Every sonar ping is a candidate view; each camera contributes its frame nearest in time
(``header.stamp``) within ``sync_tolerance_s``. Views are chosen by ``select``:

``"still"`` (default)
    The phantom must stand still while a view is taken (sonar and cameras are not
    triggered together, and a moving target would smear a ping). Each camera's frames
    are cut into still segments: a frame belongs to the current segment while its
    difference to the segment's first frame stays below ``still_threshold`` (the 99th
    percentile of the absolute difference of grey images reduced by 1, 2, 4 or 8 to
    about 480 px, Gaussian blur of 1 px, in grey levels 0-255), so slow drift breaks a
    segment as soon as it adds up, not only a jump between two frames. Consecutive pairs
    whose camera frames lie in the same segments of every camera form a run; of every run
    of at least ``still_frames`` pairs the middle one is taken.
``"every"``
    Every ``every``-th pair (a target that moves slowly, or a bag cut to the views).

The view index is the sonar ping's index in the bag (0, 1, ...), which is the ``frame``
of a hand-picked points file; pings a points file names are views too.

References
----------
.. [1] ROS 2 ``rosbag2`` (``metadata.yaml``, MCAP and sqlite3 storage), read with the
       ``rosbags`` package.
.. [2] apl-ocean-engineering/marine_msgs, ``marine_acoustic_msgs/ProjectedSonarImage``.
"""

from __future__ import annotations

import bisect
import json
import math
import os
import sys
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from sonoptic.calibration.model import (
    CalibrationError,
    CameraIntrinsics,
    RigCalibration,
    SonarCalibration,
)
from sonoptic.calibration.pipeline import (
    METHODS,
    CalibrationResult,
    CameraView,
    SonarView,
    View,
    calibrate_observations,
)
from sonoptic.io.rosbag import header_stamp_ns
from sonoptic.sim.scene import Phantom

__all__ = ["BagViews", "calibrate_bag", "is_bag", "load_bag_views", "load_phantom",
           "pair_by_time", "record_phantom_bag", "select_still", "DEFAULT_STILL_THRESHOLD"]

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
SONAR_TYPES = ("marine_acoustic_msgs/msg/ProjectedSonarImage",
               "acoustic_msgs/msg/ProjectedSonarImage")
TILT_TOPIC = "/rig/tilt"
DESCRIPTION_TOPIC = "/rig/description"
SELECTIONS = ("still", "every")
#: Motion score (grey levels, 99th percentile of the frame difference) below which a
#: camera frame counts as still.
DEFAULT_STILL_THRESHOLD = 3.0


@dataclass
class BagViews:
    """Observations read from a bag (see :func:`load_bag_views`).

    Attributes
    ----------
    views : list of View
    phantom : Phantom
    image_sizes : dict
        ``{camera: (width, height)}``.
    sonar : SonarCalibration
        Name, vertical aperture (``ping_info.tx_beamwidths``), beams and fan width.
    rig_name : str
        ``name`` of ``/rig/description``, else ``"rig"``.
    topics : dict
        ``{"cameras": {camera: topic}, "sonar": topic}``.
    pairs : int
        Sonar pings that found a partner in at least one camera.
    selected : list of int
        Ping indices of the views.
    motion : dict
        ``{camera: [motion score per frame]}``: the difference to the first frame of its
        still segment (``nan`` for the first frame of the bag).
    segments : dict
        ``{camera: [still segment per frame]}``.
    warnings : list of str
        E.g. no sonar tilt known (``/rig/tilt`` absent, no ``sonar_tilt_deg``).
    """

    views: list[View]
    phantom: Phantom
    image_sizes: dict[str, tuple[int, int]]
    sonar: SonarCalibration
    rig_name: str
    topics: dict[str, Any]
    pairs: int
    selected: list[int]
    motion: dict[str, list[float]] = field(default_factory=dict)
    segments: dict[str, list[int]] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)


def is_bag(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a ROS 2 bag: a directory with ``metadata.yaml`` or bag files, or
    one ``.mcap`` / ``.db3`` file."""
    p = Path(path)
    if p.is_file():
        return p.suffix in (".mcap", ".db3")
    if not p.is_dir() or (p / "manifest.json").is_file():
        return False
    return (p / "metadata.yaml").is_file() or any(
        q.suffix in (".mcap", ".db3") for q in p.iterdir())


def load_phantom(path: str | os.PathLike[str] | None) -> Phantom:
    """The target description of a YAML/JSON file (``None``: the article's phantom).

    The file holds the fields of :class:`sonoptic.sim.scene.Phantom` (``frame_size_m``,
    ``plate_size_m``, ``layout``, ``materials``, ...) as a manifest's ``scene.phantom``
    does, or a mapping with such a ``phantom`` key (a scene file).
    """
    if path is None:
        return Phantom()
    from sonoptic.sim.config import SceneConfigError, from_mapping, load_yaml

    p = Path(path)
    if not p.is_file():
        raise CalibrationError(f"{p}: no such phantom file")
    try:
        data = load_yaml(p)  # YAML reads JSON too
        if isinstance(data, Mapping) and "phantom" in data:
            return from_mapping(Phantom, data["phantom"], path="phantom")
        return from_mapping(Phantom, data if data is not None else {})
    except SceneConfigError as exc:
        raise CalibrationError(f"{p}: {exc}") from None


# --------------------------------------------------------------------------- pure helpers
def pair_by_time(reference_ns: Sequence[int], others: Mapping[str, Sequence[int]], *,
                 tolerance_ns: int) -> list[dict[str, int]]:
    """For every reference stamp, the index of the nearest stamp of each other stream.

    Parameters
    ----------
    reference_ns : sequence of int
        Reference stamps (the sonar pings).
    others : mapping
        ``{stream: sorted stamps}``.
    tolerance_ns : int
        Largest accepted ``|t_other - t_ref|``.

    Returns
    -------
    list of dict
        Per reference stamp ``{stream: index}`` of the streams that have a partner
        within the tolerance (ties go to the earlier frame).
    """
    out: list[dict[str, int]] = []
    for t in reference_ns:
        row: dict[str, int] = {}
        for name, ts in others.items():
            j = bisect.bisect_left(ts, t)
            best = None
            for k in (j - 1, j):
                if 0 <= k < len(ts) and abs(ts[k] - t) <= tolerance_ns and (
                        best is None or abs(ts[k] - t) < abs(ts[best] - t)):
                    best = k
            if best is not None:
                row[name] = best
        out.append(row)
    return out


def select_still(keys: Sequence[Hashable | None], *, min_run: int) -> list[int]:
    """Middle index of every run of at least ``min_run`` consecutive equal keys.

    ``None`` (a pair without partner) is never part of a run.
    """
    out: list[int] = []
    start = 0
    for i in range(1, len(keys) + 1):
        if i == len(keys) or keys[i] != keys[start] or keys[i] is None:
            if keys[start] is not None and i - start >= min_run:
                out.append(start + (i - start - 1) // 2)
            start = i
    return out


#: Motion is measured on grey images reduced by 1, 2, 4 or 8 (JPEG's fast reduced
#: decodes) to about this many pixels on the longer side, or more.
MOTION_SIDE_PX = 480
_REDUCED = {1: cv2.IMREAD_GRAYSCALE, 2: cv2.IMREAD_REDUCED_GRAYSCALE_2,
            4: cv2.IMREAD_REDUCED_GRAYSCALE_4, 8: cv2.IMREAD_REDUCED_GRAYSCALE_8}


def _reduction(size: tuple[int, int]) -> int:
    f = 1
    while f < 8 and max(size) / (2 * f) >= MOTION_SIDE_PX:
        f *= 2
    return f


def _grey_small(img: NDArray[np.uint8], factor: int) -> NDArray[np.float32]:
    g = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    h, w = g.shape
    if factor > 1:
        g = cv2.resize(g, (-(-w // factor), -(-h // factor)), interpolation=cv2.INTER_AREA)
    return _blur(g)


def _blur(g: NDArray[Any]) -> NDArray[np.float32]:
    return np.asarray(cv2.GaussianBlur(g.astype(np.float32), (0, 0), 1.0), dtype=np.float32)


def _motion(a: NDArray[np.float32] | None, b: NDArray[np.float32]) -> float:
    if a is None or a.shape != b.shape:
        return math.nan
    return float(np.percentile(np.abs(b - a), 99.0))


# --------------------------------------------------------------------------- bag reading
def _camera_name(topic: str) -> str:
    parts = [p for p in topic.split("/") if p]
    return parts[0] if parts else topic


def _choose_topics(path: Path, topics: Mapping[str, str],
                   camera_topics: Mapping[str, str] | Sequence[str] | None,
                   sonar_topic: str | None) -> tuple[dict[str, str], str, str]:
    listing = ", ".join(f"{t} ({m})" for t, m in sorted(topics.items())) or "none"
    cams: dict[str, str] = {}
    if camera_topics:
        items = (camera_topics.items() if isinstance(camera_topics, Mapping)
                 else [(_camera_name(t), t) for t in camera_topics])
        for name, t in items:
            if t not in topics:
                raise CalibrationError(f"{path}: no camera topic {t!r} in the bag; topics: "
                                       f"{listing}")
            if topics[t] not in IMAGE_TYPES:
                raise CalibrationError(f"{path}: camera topic {t!r} carries {topics[t]}, not "
                                       f"{' or '.join(IMAGE_TYPES)}")
            if name in cams:
                raise CalibrationError(f"{path}: two topics for camera {name!r}: "
                                       f"{cams[name]} and {t}")
            cams[name] = t
    else:
        for t in sorted(t for t, m in topics.items() if m in IMAGE_TYPES):
            name = _camera_name(t)
            # prefer the raw (lossless) topic of a camera that has both
            if name not in cams or topics[t] == IMAGE_TYPES[0]:
                cams[name] = t
    if not cams:
        raise CalibrationError(f"{path}: no camera image topic in the bag; topics: {listing}")
    if sonar_topic is None:
        sonars = sorted(t for t, m in topics.items() if m in SONAR_TYPES)
        if not sonars:
            raise CalibrationError(f"{path}: no ProjectedSonarImage topic in the bag; topics: "
                                   f"{listing}")
        if len(sonars) > 1:
            raise CalibrationError(f"{path}: several sonar topics, choose one (--sonar-topic): "
                                   f"{', '.join(sonars)}")
        sonar_topic = sonars[0]
    elif sonar_topic not in topics:
        raise CalibrationError(f"{path}: no sonar topic {sonar_topic!r} in the bag; topics: "
                               f"{listing}")
    elif topics[sonar_topic] not in SONAR_TYPES:
        raise CalibrationError(f"{path}: sonar topic {sonar_topic!r} carries "
                               f"{topics[sonar_topic]}, not {SONAR_TYPES[0]}")
    return cams, _camera_name(sonar_topic), sonar_topic


def _stamp(msg: Any, log_ns: int) -> int:
    hdr = getattr(msg, "header", None)
    if hdr is None:
        return int(log_ns)
    ns = header_stamp_ns(hdr)
    return ns if ns > 0 else int(log_ns)


def _decode_image(msg: Any, msgtype: str, where: str, *, reduced: int = 0
                  ) -> NDArray[np.uint8]:
    from sonoptic.io.optical import to_rgb8
    from sonoptic.io.rosbag import _decode_raw_image

    if msgtype == IMAGE_TYPES[0]:
        try:
            return _decode_raw_image(msg, where)
        except Exception as exc:  # OpticalFormatError and friends
            raise CalibrationError(str(exc)) from None
    buf = np.asarray(msg.data, dtype=np.uint8)
    flag = _REDUCED[reduced] if reduced else cv2.IMREAD_COLOR
    img = cv2.imdecode(buf, flag) if buf.size else None
    if img is None:
        raise CalibrationError(f"{where}: cannot decode the {msg.format!r} image "
                               f"({buf.size} bytes)")
    if reduced:
        return np.asarray(img, dtype=np.uint8)
    return to_rgb8(img, source=where)


def _tilt_joint(description: Mapping[str, Any], sonar: str) -> str:
    devices = description.get("devices")
    if isinstance(devices, Mapping):
        for name, d in devices.items():
            if isinstance(d, Mapping) and d.get("kind") == "tilt" and d.get("sensor") == sonar:
                return str(name)
    return f"tilt_{sonar}"


def load_bag_views(
    path: str | os.PathLike[str],
    *,
    phantom: Phantom | str | os.PathLike[str] | None = None,
    camera_topics: Mapping[str, str] | Sequence[str] | None = None,
    sonar_topic: str | None = None,
    select: str = "still",
    every: int = 10,
    still_frames: int = 3,
    still_threshold: float = DEFAULT_STILL_THRESHOLD,
    sync_tolerance_s: float = 0.05,
    sonar_tilt_deg: float | None = None,
    points: str | os.PathLike[str] | None = None,
    detect: bool = True,
    progress: bool = False,
) -> BagViews:
    """Calibration views of a ROS 2 bag (see the module notes for topics and selection).

    Parameters
    ----------
    path : path
        Bag directory (``metadata.yaml`` + ``.mcap``/``.db3``) or one bag file.
    phantom : Phantom or path, optional
        Target description (a :class:`~sonoptic.sim.scene.Phantom` or a file for
        :func:`load_phantom`); default the article's phantom.
    camera_topics : mapping or sequence, optional
        ``{camera: topic}`` or topics (camera named by the first component).
    sonar_topic : str, optional
    select : {"still", "every"}
    every : int
        Take every ``every``-th pair (``select="every"``).
    still_frames : int
        Shortest run of still pairs that makes a view (``select="still"``).
    still_threshold : float
        Difference (grey levels, see the module notes) to the first frame of a still
        segment below which a frame still belongs to it.
    sync_tolerance_s : float
        Largest camera-sonar time difference of a pair.
    sonar_tilt_deg : float, optional
        Sonar tilt for the sonar corner detector (default: from ``/rig/tilt``).
    points : path, optional
        Hand-picked points (``frame`` = ping index); they replace the detections of the
        (frame, sensor) pairs they cover.
    detect : bool
        Detect corners automatically (otherwise only ``points`` are used).
    progress : bool
        Progress bars on stderr.

    Returns
    -------
    BagViews

    Raises
    ------
    CalibrationError
        A missing or wrong topic, no pair or no view, a bad option, mismatched image
        sizes, an undecodable image; the message names the bag and topic.
    """
    from sonoptic.calibration.optical_corners import detect_optical_corners
    from sonoptic.calibration.points import read_points
    from sonoptic.calibration.sonar_corners import detect_sonar_corners
    from sonoptic.errors import SonarFormatError
    from sonoptic.io.rosbag import _messages, _open_reader, message_to_frame

    p = Path(path)
    if select not in SELECTIONS:
        raise CalibrationError(f"select: expected one of {list(SELECTIONS)}, got {select!r}")
    if int(every) < 1:
        raise CalibrationError(f"every: expected an integer >= 1, got {every!r}")
    if int(still_frames) < 1:
        raise CalibrationError(f"still_frames: expected an integer >= 1, got {still_frames!r}")
    if not still_threshold > 0:
        raise CalibrationError(f"still_threshold: expected > 0, got {still_threshold!r}")
    if not sync_tolerance_s >= 0:
        raise CalibrationError(f"sync_tolerance_s: expected >= 0, got {sync_tolerance_s!r}")
    ph = phantom if isinstance(phantom, Phantom) else load_phantom(phantom)
    try:
        reader = _open_reader(p)
    except SonarFormatError as exc:
        raise CalibrationError(str(exc)) from None
    try:
        topics = {c.topic: c.msgtype for c in reader.connections}
        cams, sonar_name, son_topic = _choose_topics(p, topics, camera_topics, sonar_topic)
        cam_of = {t: c for c, t in cams.items()}
        # ---- pass 1: stamps, motion scores, tilt, description
        stamps: dict[str, list[int]] = {c: [] for c in cams}
        motion: dict[str, list[float]] = {c: [] for c in cams}
        segments: dict[str, list[int]] = {c: [] for c in cams}
        anchor: dict[str, NDArray[np.float32] | None] = {c: None for c in cams}
        sizes: dict[str, tuple[int, int]] = {}
        son_stamps: list[int] = []
        tilts: list[tuple[int, dict[str, float]]] = []
        description: dict[str, Any] = {}
        want = set(cams.values()) | {son_topic, TILT_TOPIC, DESCRIPTION_TOPIC}
        conns = [c for c in reader.connections if c.topic in want]
        counts = {t: 0 for t in want}
        what = ", ".join(sorted({*cams.values(), son_topic}))
        it: Any = _messages(reader, conns, p, what)
        if progress:
            from tqdm import tqdm

            total = sum(c.msgcount for c in conns if c.topic in cam_of or c.topic == son_topic)
            it = tqdm(it, total=total, desc="scan bag", unit="msg", file=sys.stderr)
        for conn, log_ns, raw in it:
            t = conn.topic
            where = f"{p}: message {counts[t]} on topic {t}"
            counts[t] += 1
            try:
                msg: Any = reader.deserialize(raw, conn.msgtype)
            except Exception as exc:  # rosbags' CDR decoder raises plain exceptions
                raise CalibrationError(f"{where}: cannot deserialize: {exc}") from None
            if t in cam_of:
                c = cam_of[t]
                stamps[c].append(_stamp(msg, log_ns))
                full = None
                if c not in sizes or conn.msgtype == IMAGE_TYPES[0]:
                    full = _decode_image(msg, conn.msgtype, where)
                    sizes.setdefault(c, (full.shape[1], full.shape[0]))
                factor = _reduction(sizes[c])
                if conn.msgtype == IMAGE_TYPES[0]:
                    assert full is not None
                    small = _grey_small(full, factor)
                else:  # JPEG/PNG decoded at the reduced size directly (fast)
                    small = _blur(_decode_image(msg, conn.msgtype, where, reduced=factor))
                score = _motion(anchor[c], small)
                if not score < still_threshold:  # a new still segment starts here
                    anchor[c] = small
                    segments[c].append(len(segments[c]) and segments[c][-1] + 1)
                else:
                    segments[c].append(segments[c][-1])
                motion[c].append(score)
            elif t == son_topic:
                son_stamps.append(_stamp(msg, log_ns))
            elif t == TILT_TOPIC:
                tilts.append((_stamp(msg, log_ns),
                              {str(n): math.degrees(float(v))
                               for n, v in zip(msg.name, msg.position, strict=False)}))
            elif t == DESCRIPTION_TOPIC and not description:
                try:
                    d = json.loads(str(msg.data))
                except ValueError:
                    d = None
                description = d if isinstance(d, dict) else {"text": str(msg.data)}
        for c, ts in stamps.items():
            if not ts:
                raise CalibrationError(f"{p}: camera topic {cams[c]} has no messages")
        if not son_stamps:
            raise CalibrationError(f"{p}: sonar topic {son_topic} has no messages")
        # pair on sorted stamps, then map back to message indices
        order = {c: np.argsort(np.asarray(ts, dtype=np.int64), kind="stable")
                 for c, ts in stamps.items()}
        pairs = [{c: int(order[c][j]) for c, j in row.items()}
                 for row in pair_by_time(son_stamps, {c: sorted(ts) for c, ts in stamps.items()},
                                         tolerance_ns=int(round(sync_tolerance_s * 1e9)))]
        paired = [k for k, row in enumerate(pairs) if row]
        if not paired:
            raise CalibrationError(
                f"{p}: no sonar ping has a camera frame within {sync_tolerance_s:g} s "
                "(sync_tolerance_s)")
        picked = read_points(points, sonar_name=sonar_name) if points is not None else []
        known = set(cams) | {sonar_name}
        for pt in picked:
            if pt.sensor not in known:
                raise CalibrationError(f"{points}: frame {pt.frame}: unknown sensor "
                                       f"{pt.sensor!r}; the bag has {sorted(known)}")
            if not 0 <= pt.frame < len(son_stamps):
                raise CalibrationError(f"{points}: frame {pt.frame}: no such sonar ping; the "
                                       f"bag has pings 0..{len(son_stamps) - 1}")
        if select == "every":
            chosen = paired[::int(every)]
        else:
            # a run: pairs in the same still segment of every camera; a ping without
            # partner breaks it
            keys = [tuple(sorted((c, segments[c][j]) for c, j in row.items())) if row else None
                    for row in pairs]
            chosen = select_still(keys, min_run=int(still_frames))
        chosen = sorted(set(chosen) | {pt.frame for pt in picked})
        if not chosen:
            raise CalibrationError(
                f"{p}: no calibration view: {len(paired)} camera-sonar pairs, none in a run of "
                f"{still_frames} still pairs (motion below {still_threshold:g} grey levels); "
                "hold the target still for longer, raise the threshold (--still-threshold) or "
                "select every k-th pair (--select every)")
        # ---- pass 2: decode and detect the chosen frames only
        need: dict[tuple[str, int], list[int]] = {}
        for k in chosen:
            need.setdefault((son_topic, k), []).append(k)
            for c, j in pairs[k].items():
                need.setdefault((cams[c], j), []).append(k)
        views = {k: View(k, f"t{(son_stamps[k] - son_stamps[0]) / 1e9:.2f}s") for k in chosen}
        joint = _tilt_joint(description, sonar_name)
        warn: list[str] = []
        if detect and sonar_tilt_deg is None and not any(joint in st for _, st in tilts):
            warn.append(f"{p}: no sonar tilt recorded ({TILT_TOPIC} joint {joint!r}); the sonar "
                        "corner detector assumes a level sonar: give --sonar-tilt-deg")
        tilts.sort(key=lambda x: x[0])
        tilt_t = [ts for ts, _ in tilts]
        sonar_cal: SonarCalibration | None = None
        counts = {t: 0 for t in want}
        conns2 = [c for c in reader.connections if c.topic in cam_of or c.topic == son_topic]
        it2: Any = _messages(reader, conns2, p, what)
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(need), desc="corners", unit="frame", file=sys.stderr)
        for conn, _log_ns, raw in it2:
            t = conn.topic
            j = counts[t]
            counts[t] += 1
            ks = need.get((t, j))
            if not ks:
                continue
            where = f"{p}: message {j} on topic {t}"
            msg = reader.deserialize(raw, conn.msgtype)
            if t in cam_of:
                c = cam_of[t]
                mine = [q for q in picked if q.sensor == c and q.frame in ks]
                img = _decode_image(msg, conn.msgtype, where) if detect else None
                if img is not None and (img.shape[1], img.shape[0]) != sizes[c]:
                    raise CalibrationError(f"{where}: image size {img.shape[1]}x{img.shape[0]} "
                                           f"differs from the other {c} images "
                                           f"({sizes[c][0]}x{sizes[c][1]})")
                det = detect_optical_corners(img, ph) if img is not None else None
                for k in ks:
                    own = [q for q in mine if q.frame == k]
                    if own:
                        views[k].cameras[c] = CameraView(
                            [q.id for q in own], np.array([[q.u_px, q.v_px] for q in own], float),
                            np.array([q.sigma_px or 0.5 for q in own]))
                    elif det is not None:
                        views[k].cameras[c] = CameraView(det.ids, det.uv, det.sigma_px,
                                                         len(det.ids) + len(det.missing))
            else:
                try:
                    frame = message_to_frame(msg, path=p, where=f"message {j} on topic {t}")
                except SonarFormatError as exc:
                    raise CalibrationError(str(exc)) from None
                if sonar_cal is None:
                    b = np.asarray(frame.bearings_rad, dtype=float)
                    ap = frame.vertical_aperture_rad
                    sonar_cal = SonarCalibration(
                        name=sonar_name,
                        vertical_aperture_rad=float(ap) if ap else math.radians(20.0),
                        n_beams=int(b.size), fov_rad=float(abs(b[-1] - b[0])))
                k = ks[0]
                own_s = [q for q in picked if q.sensor == sonar_name and q.frame == k]
                if own_s:
                    views[k].sonar = SonarView(
                        [q.id for q in own_s],
                        np.radians([float(q.bearing_deg or 0.0) for q in own_s]),
                        np.array([q.range_m for q in own_s], float),
                        np.radians([q.sigma_bearing_deg or 0.2 for q in own_s]),
                        np.array([q.sigma_range_m or 0.01 for q in own_s]))
                elif detect:
                    tilt = sonar_tilt_deg
                    if tilt is None and tilts:
                        i = max(bisect.bisect_right(tilt_t, son_stamps[k]) - 1, 0)
                        tilt = tilts[i][1].get(joint)
                    sres = detect_sonar_corners(frame, phantom=ph, tilt_deg=tilt)
                    if sres.found:
                        views[k].sonar = SonarView.from_detection(sres, frame=frame)
            if bar is not None:
                bar.update(1)
        if bar is not None:
            bar.close()
    except SonarFormatError as exc:  # a damaged bag file, named with the topic and index
        raise CalibrationError(str(exc)) from None
    finally:
        reader.close()
    name = description.get("name") if isinstance(description.get("name"), str) else None
    return BagViews([views[k] for k in chosen], ph, sizes,
                    sonar_cal or SonarCalibration(name=sonar_name), str(name or "rig"),
                    {"cameras": dict(cams), "sonar": son_topic}, len(paired), list(chosen),
                    motion, segments, warn)


def calibrate_bag(
    path: str | os.PathLike[str],
    *,
    method: str = "nonlinear",
    points: str | os.PathLike[str] | None = None,
    intrinsics: str | os.PathLike[str] | Mapping[str, CameraIntrinsics] | None = None,
    rig_name: str | None = None,
    detect: bool = True,
    progress: bool = False,
    reference: RigCalibration | str | os.PathLike[str] | None = None,
    **options: Any,
) -> CalibrationResult:
    """Calibrate the rig recorded in a ROS 2 bag.

    Parameters
    ----------
    path : path
        The bag.
    method, points, intrinsics, rig_name, detect, progress
        As for :func:`~sonoptic.calibration.pipeline.calibrate_dataset` (``points``'
        ``frame`` is the sonar ping index; ``rig_name`` defaults to the name in
        ``/rig/description``).
    reference : RigCalibration or path, optional
        A calibration to report errors against (``camera_to_sonar.<camera>.error``), e.g.
        the simulator's ground truth.
    **options
        Passed to :func:`load_bag_views` (``phantom``, ``camera_topics``, ``sonar_topic``,
        ``select``, ``every``, ``still_frames``, ``still_threshold``,
        ``sync_tolerance_s``, ``sonar_tilt_deg``).

    Returns
    -------
    CalibrationResult
        Its summary also holds ``bag`` (topics, pairs, the views' ping indices).
    """
    from sonoptic.calibration.io import load_intrinsics, load_rig_calibration

    if method not in METHODS:
        raise CalibrationError(f"method: expected one of {list(METHODS)}, got {method!r}")
    ref = load_rig_calibration(reference) if isinstance(reference, str | os.PathLike) \
        else reference
    bv = load_bag_views(path, points=points, detect=detect, progress=progress, **options)
    intr_map: Mapping[str, CameraIntrinsics] | None
    if intrinsics is None or isinstance(intrinsics, Mapping):
        intr_map = intrinsics
    else:
        intr_map = load_intrinsics(intrinsics)
        if len(intr_map) == 1 and not set(intr_map) & set(bv.image_sizes):
            only = next(iter(intr_map.values()))
            intr_map = {c: only for c in bv.image_sizes}
    res = calibrate_observations(bv.views, bv.phantom, bv.image_sizes, method=method,
                                 intrinsics=intr_map, sonar=bv.sonar,
                                 rig_name=str(rig_name or bv.rig_name), truth=ref)
    res.summary["bag"] = {"path": str(path), "topics": bv.topics, "pairs": bv.pairs,
                          "views": bv.selected}
    if bv.warnings:
        import warnings

        res.summary["warnings"] = [*bv.warnings, *res.summary.get("warnings", [])]
        for w_ in bv.warnings:
            warnings.warn(w_, UserWarning, stacklevel=2)
    return res


# --------------------------------------------------------------------------- test bags
def record_phantom_bag(
    path: str | os.PathLike[str],
    poses: Sequence[Any],
    *,
    scene: Any = None,
    camera_size: tuple[int, int] = (1280, 720),
    fps: float = 10.0,
    hold_frames: int = 5,
    move_frames: int = 3,
    images: str = "raw",
    sonar_delay_s: float = 0.01,
    seed: int = 0,
    n_elevation_samples: int | None = None,
) -> Any:
    """Record a simulated calibration session with the rig recorder (for tests and demos).

    The live tank simulator (:class:`sonoptic.sim.live.LiveSimulator`) holds the phantom
    at each of ``poses`` for ``hold_frames`` frames and moves it to the next one over
    ``move_frames`` frames; every frame's camera images and sonar ping (stamped
    ``sonar_delay_s`` later, as an untriggered sonar would be) and the sonar tilt go
    through :class:`sonoptic.acquisition.recorder.Recorder`, i.e. in exactly the layout
    ``sonoptic record`` writes.

    Parameters
    ----------
    path : path
        Bag directory to create.
    poses : sequence of PhantomPose
    scene : Scene, optional
        Default :class:`sonoptic.sim.scene.Scene`.
    camera_size : (int, int)
    fps : float
        Simulated frame rate (stamps step by ``1 / fps``).
    hold_frames, move_frames : int
    images : {"raw", "jpeg", "both"}
        Camera storage (raw ``Image`` is lossless).
    sonar_delay_s : float
    seed : int
    n_elevation_samples : int, optional
        Sonar elevation rays per beam (default the sonar's own, 24: the live
        simulator's fast 8 make the footprint coarser than the detector's model).

    Returns
    -------
    RigCalibration
        The exact calibration of the simulated rig (the ground truth to score against).
    """
    import dataclasses
    import time

    from sonoptic.acquisition.devices import DeviceState
    from sonoptic.acquisition.recorder import Recorder
    from sonoptic.acquisition.source import Sample
    from sonoptic.calibration.truth import rig_calibration_from_truth
    from sonoptic.sim.dataset import ground_truth
    from sonoptic.sim.geometry import place_phantom
    from sonoptic.sim.live import LiveSimulator
    from sonoptic.sim.scene import PhantomPose, Scene

    if not poses:
        raise CalibrationError("record_phantom_bag: no poses")
    scene = scene or Scene()
    seg = int(hold_frames) + int(move_frames)
    n = seg * (len(poses) - 1) + int(hold_frames)

    def motion(t_s: float) -> PhantomPose:
        i = int(round(t_s * fps))
        k, r = divmod(i, seg)
        a = poses[min(k, len(poses) - 1)]
        if r < hold_frames or k + 1 >= len(poses):
            return PhantomPose(a.depth_m, a.distance_m, a.rotation_deg, a.lateral_m,
                               a.tilt_deg, name=a.name)
        b = poses[k + 1]
        w = (r - hold_frames + 1) / (move_frames + 1)

        def mix(x: float, y: float) -> float:
            return float(x + w * (y - x))

        return PhantomPose(mix(a.depth_m, b.depth_m), mix(a.distance_m, b.distance_m),
                           mix(a.rotation_deg, b.rotation_deg), mix(a.lateral_m, b.lateral_m),
                           mix(a.tilt_deg, b.tilt_deg), name=f"move{i}")

    sim = LiveSimulator(scene, camera_size=camera_size, fps=fps, motion=motion, seed=seed,
                        n_elevation_samples=int(n_elevation_samples
                                                or scene.rig.sonar.n_elevation_samples))
    son = scene.rig.sonar
    tilt_dev = f"tilt_{son.name}"
    rig_name = "simulated-phantom"
    desc: dict[str, Any] = {"name": rig_name, "sources": {
        **{c.name: {"kind": "camera", "what": "simulator"} for c in scene.rig.cameras},
        son.name: {"kind": "sonar", "what": "simulator"}},
        "devices": {tilt_dev: {"kind": "tilt", "sensor": son.name}}}
    rec = Recorder(path, images=images, description=desc, queue_size=512,  # type: ignore[arg-type]
                   fsync=False).start()
    t0 = time.time_ns()  # stamps on the wall clock, as a live recording has them
    try:
        for i in range(n):
            fr = sim.frame_at(i / fps, index=i)
            stamp = t0 + int(round(i / fps * 1e9))
            for name, img in fr.images.items():
                rec.write(Sample(name, "camera", i, stamp, img))
            ping = dataclasses.replace(fr.sonar,
                                       timestamp_ns=stamp + int(round(sonar_delay_s * 1e9)))
            rec.write(Sample(son.name, "sonar", i, ping.timestamp_ns, ping))
            rec.write_devices([DeviceState(tilt_dev, "tilt", son.mount.tilt_deg,
                                           son.mount.tilt_deg, True, 1500.0)],
                              timestamp_ns=stamp)
            while rec.status().queued > 64:  # do not outrun the encoder threads
                time.sleep(0.01)
    finally:
        status = rec.stop()
    if status.error or status.dropped:
        raise CalibrationError(f"{path}: recording failed ({status.error or ''}; "
                               f"{status.dropped} dropped)")
    cams = [c.scaled(*camera_size) for c in scene.rig.cameras]
    truth = ground_truth(scene, place_phantom(scene.phantom, poses[0], scene.rig), cams)
    b = np.asarray(fr.sonar.bearings_rad, dtype=float)
    ap = fr.sonar.vertical_aperture_rad
    return rig_calibration_from_truth(truth, rig_name=rig_name, sonar=SonarCalibration(
        son.name, float(ap) if ap else math.radians(20.0), n_beams=int(b.size),
        fov_rad=float(abs(b[-1] - b[0]))))
