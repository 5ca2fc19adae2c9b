"""``sonoptic calibrate DATASET -o rig_calibration.yaml``: camera-sonar calibration.

DATASET is a folder as ``sonoptic simulate`` writes it (``manifest.json`` with frames,
camera images, ``sonar.npz``; layout in ``docs/calibration.md``) or a ROS 2 bag with camera
and sonar topics as ``sonoptic record`` writes it: camera frames are paired with sonar pings
by time and a view is taken each time the phantom stands still (``--select still``) or
every k-th pair (``--select every --every K``); the target is the article's phantom or
``--phantom FILE``. Corners are found automatically; ``--points`` gives hand-picked ones
(CSV/JSON) instead for the frames and sensors it covers; ``--intrinsics`` uses given
camera intrinsics (rig calibration, ROS camera_info or OpenCV YAML) instead of
calibrating them from the views. Writes the
rig calibration YAML and, beside it, ``<camera>.camera_info.yaml`` and
``<camera>.opencv.yaml`` per camera; prints a per-view table (or, with ``--json``, one
JSON object).

Planning the poses: spread the phantom across the sonar's fan (about -1, 0, +1 m to the
side) and in height (about -0.4, 0, +0.4 m) over the 4.5-6 m distances, a turned plate
offset to the side it faces; the article's straight-ahead poses at one depth leave the
sonar's yaw and x translation nearly confounded (``sonoptic simulate --poses spread``
is that plan; the numbers are in ``docs/calibration.md``, "Planning the poses").
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

__all__ = ["register", "run"]

# the same as sonoptic.calibration.bag's (a test checks), without importing it at start-up
SELECTIONS = ("still", "every")
DEFAULT_STILL_THRESHOLD = 3.0


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("calibrate", help="calibrate the cameras and the sonar from phantom views",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dataset", metavar="DATASET",
                   help="dataset folder (manifest.json) or ROS 2 bag (directory or .mcap/.db3)")
    p.add_argument("-o", "--output", metavar="YAML", default="rig_calibration.yaml",
                   help="rig calibration file to write (default rig_calibration.yaml)")
    p.add_argument("--method", choices=("article", "nonlinear"), default="nonlinear",
                   help="the article's projection-matrix method or the nonlinear one "
                        "(default)")
    p.add_argument("--points", metavar="FILE", help="hand-picked corners (CSV or JSON)")
    p.add_argument("--intrinsics", metavar="FILE",
                   help="camera intrinsics file (rig calibration, ROS camera_info, OpenCV)")
    p.add_argument("--no-detect", action="store_true",
                   help="use only --points, do not detect corners")
    p.add_argument("--rig-name", metavar="NAME", help="name of the rig recorded in the file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--reference", metavar="YAML",
                   help="rig calibration to report errors against (bags; a simulated "
                        "dataset folder carries its own ground truth)")
    b = p.add_argument_group("ROS 2 bag input (docs/calibration.md, 'ROS 2 bags')")
    b.add_argument("--phantom", metavar="FILE",
                   help="target description (YAML/JSON of the phantom's fields; default the "
                        "article's phantom)")
    b.add_argument("--camera-topic", metavar="[NAME=]TOPIC", action="append",
                   help="camera image topic (repeat per camera; default every Image / "
                        "CompressedImage topic, raw preferred, named by its first component)")
    b.add_argument("--sonar-topic", metavar="TOPIC",
                   help="ProjectedSonarImage topic (default the only one)")
    b.add_argument("--select", choices=SELECTIONS, default="still",
                   help="views: each time the target is still (default) or every k-th pair")
    b.add_argument("--every", metavar="K", type=int, default=10,
                   help="with --select every: take every K-th camera-sonar pair (default 10)")
    b.add_argument("--still-frames", metavar="N", type=int, default=3,
                   help="shortest run of still pairs that makes a view (default 3)")
    b.add_argument("--still-threshold", metavar="GREY", type=float,
                   default=DEFAULT_STILL_THRESHOLD,
                   help="difference to the first frame of a still segment below which a "
                        "frame still belongs to it, grey levels "
                        f"(default {DEFAULT_STILL_THRESHOLD:g})")
    b.add_argument("--sync-tolerance", metavar="S", type=float, default=0.05,
                   help="largest camera-sonar time difference of a pair, s (default 0.05)")
    b.add_argument("--sonar-tilt-deg", metavar="DEG", type=float,
                   help="sonar tilt for the sonar corner detector (default from /rig/tilt)")
    p.set_defaults(func=run)


_BAG_OPTIONS = {"phantom": None, "camera_topic": None, "sonar_topic": None, "select": "still",
                "every": 10, "still_frames": 3, "still_threshold": DEFAULT_STILL_THRESHOLD,
                "sync_tolerance": 0.05, "sonar_tilt_deg": None, "reference": None}


def _camera_topics(items: list[str] | None) -> dict[str, str] | list[str] | None:
    if not items:
        return None
    if all("=" not in i for i in items):
        return items
    out: dict[str, str] = {}
    for i in items:
        name, sep, topic = i.partition("=")
        if not sep or not name or not topic:
            raise ValueError(f"--camera-topic: expected NAME=TOPIC (or all plain topics), "
                             f"got {i!r}")
        out[name] = topic
    return out


def _clean(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_clean(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def run(args: argparse.Namespace) -> int:
    from sonoptic.calibration.bag import calibrate_bag, is_bag
    from sonoptic.calibration.io import save_camera_info, save_opencv_yaml, save_rig_calibration
    from sonoptic.calibration.pipeline import calibrate_dataset

    if args.no_detect and not args.points:
        raise ValueError("--no-detect needs --points FILE")
    if is_bag(args.dataset):
        res = calibrate_bag(
            args.dataset, method=args.method, points=args.points, intrinsics=args.intrinsics,
            rig_name=args.rig_name, detect=not args.no_detect, progress=True,
            reference=args.reference, phantom=args.phantom,
            camera_topics=_camera_topics(args.camera_topic), sonar_topic=args.sonar_topic,
            select=args.select, every=args.every, still_frames=args.still_frames,
            still_threshold=args.still_threshold, sync_tolerance_s=args.sync_tolerance,
            sonar_tilt_deg=args.sonar_tilt_deg)
    else:
        given = [f"--{k.replace('_', '-')}" for k, d in _BAG_OPTIONS.items()
                 if getattr(args, k, d) != d]
        if given:
            raise ValueError(f"{args.dataset}: {', '.join(given)} apply to ROS 2 bags only; "
                             "a dataset folder's manifest.json describes its phantom, views "
                             "and ground truth")
        res = calibrate_dataset(args.dataset, method=args.method, points=args.points,
                                intrinsics=args.intrinsics, rig_name=args.rig_name,
                                detect=not args.no_detect, progress=True)
    out = save_rig_calibration(args.output, res.rig)
    base = Path(out).with_suffix("")
    for name, cam in res.rig.cameras.items():
        save_camera_info(f"{base}.{name}.camera_info.yaml", cam.intrinsics, camera_name=name)
        save_opencv_yaml(f"{base}.{name}.opencv.yaml", cam.intrinsics,
                         camera_to_sonar=cam.camera_to_sonar, camera_name=name)
    if args.json:
        doc = res.to_json()
        doc["output"] = str(out)
        print(json.dumps(_clean(doc), indent=1, allow_nan=False))
    else:
        print(res.table())
        for name, e in res.summary["camera_to_sonar"].items():
            ang = e["rotation_deg"]
            sig = e["sigma"]
            line = (f"{name} -> sonar: t = [{', '.join(f'{v:+.4f}' for v in e['translation_m'])}]"
                    f" m, roll {ang['roll']:+.3f} pitch {ang['pitch']:+.3f} yaw "
                    f"{ang['yaw']:+.3f} deg")
            if sig:
                line += (f" (1 sigma: {', '.join(f'{v:.4f}' for v in sig['translation_m'])} m; "
                         f"{sig['rotation_deg']['roll']:.3f}, {sig['rotation_deg']['pitch']:.3f}"
                         f", {sig['rotation_deg']['yaw']:.3f} deg)")
            if "error" in e:
                er = e["error"]
                line += (f"; error vs truth {er['translation_m'] * 100:.2f} cm, "
                         f"{er['rotation_deg']['roll']:.3f}/{er['rotation_deg']['pitch']:.3f}/"
                         f"{er['rotation_deg']['yaw']:.3f} deg")
            print(line)
        print(f"wrote {out}", file=sys.stderr)
    return 0
