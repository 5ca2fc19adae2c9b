"""``sonoptic info FILE [--json]``: what a recording holds."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from sonoptic.errors import SonarFormatError
from sonoptic.io import VIDEO_EXTENSIONS, detect_format, is_optical, open_sonar

__all__ = ["describe", "register", "run"]

_ORDER = ("format", "frames", "n_beams", "n_ranges", "range_min_m", "range_max_m",
          "bearing_min_deg", "bearing_max_deg", "sound_speed_mps", "frequency_hz")


def describe(path: str | Path, *, topic: str | None = None) -> dict[str, Any]:
    """Info dictionary for a sonar recording or an optical image/video.

    For a ROS 2 bag with several sonar topics and no ``topic``, the first topic's
    geometry is reported and ``topics`` lists every sonar topic with its own.
    """
    p = Path(path)
    if is_optical(p):
        from sonoptic.io import optical

        if p.suffix.lower() in VIDEO_EXTENSIONS:
            info = optical.video_info(p)
            info.setdefault("format", "video")
        else:
            info = optical.image_info(p)
            info.setdefault("format", "image")
        info.setdefault("kind", "optical")
        info["file"] = str(p)
        return info
    if detect_format(p) == "ros2bag":
        from sonoptic.io.rosbag import sonar_topics

        topics = [topic] if topic is not None else sonar_topics(p)
        if not topics:
            raise SonarFormatError(p, "the bag has no ProjectedSonarImage topic")
        infos = []
        for t in topics:
            with open_sonar(p, topic=t) as src:
                infos.append({"topic": t, **src.info()})
        out = dict(infos[0])
        if len(infos) > 1:
            out["topics"] = infos
        return out
    if topic is not None:
        raise ValueError(f"--topic is only for ROS 2 bags; {p} is {detect_format(p)}")
    with open_sonar(p) as src:
        return src.info()


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("info", help="describe a sonar recording or an optical image/video",
                       description="Print the format, frame count and geometry of FILE.")
    p.add_argument("file", metavar="FILE")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--topic", default=None, help="sonar topic of a ROS 2 bag (default: all)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    info = describe(args.file, topic=args.topic)
    if args.json:
        print(json.dumps(info, indent=2, default=str))
        return 0
    keys = [k for k in _ORDER if k in info] + [k for k in info if k not in _ORDER and k != "file"]
    print(info["file"])
    for k in keys:
        v = info[k]
        if k == "topics":
            v = ", ".join(t["topic"] for t in v)
        if isinstance(v, float):
            v = f"{v:.6g}"
        print(f"  {k:<16} {v}")
    return 0
