"""``sonoptic info FILE [--json]``: what a recording holds."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from sonoptic.io import VIDEO_EXTENSIONS, is_optical, open_sonar

__all__ = ["describe", "register", "run"]

_ORDER = ("format", "frames", "n_beams", "n_ranges", "range_min_m", "range_max_m",
          "bearing_min_deg", "bearing_max_deg", "sound_speed_mps", "frequency_hz")


def describe(path: str | Path) -> dict[str, Any]:
    """Info dictionary for a sonar recording or an optical image/video."""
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
    with open_sonar(p) as src:
        return src.info()


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("info", help="describe a sonar recording or an optical image/video",
                       description="Print the format, frame count and geometry of FILE.")
    p.add_argument("file", metavar="FILE")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    info = describe(args.file)
    if args.json:
        print(json.dumps(info, indent=2, default=str))
        return 0
    keys = [k for k in _ORDER if k in info] + [k for k in info if k not in _ORDER and k != "file"]
    print(info["file"])
    for k in keys:
        v = info[k]
        if isinstance(v, float):
            v = f"{v:.6g}"
        print(f"  {k:<16} {v}")
    return 0
