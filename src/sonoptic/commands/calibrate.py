"""``sonoptic calibrate DATASET -o rig_calibration.yaml``: camera-sonar calibration.

DATASET is a folder as ``sonoptic simulate`` writes it (``manifest.json`` with frames,
camera images, ``sonar.npz``; layout in ``docs/calibration.md``). Corners are found
automatically; ``--points`` gives hand-picked ones (CSV/JSON) instead for the frames
and sensors it covers; ``--intrinsics`` uses given camera intrinsics (rig calibration,
ROS camera_info or OpenCV YAML) instead of calibrating them from the views. Writes the
rig calibration YAML and, beside it, ``<camera>.camera_info.yaml`` and
``<camera>.opencv.yaml`` per camera; prints a per-view table (or, with ``--json``, one
JSON object).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("calibrate", help="calibrate the cameras and the sonar from phantom views",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dataset", metavar="DATASET", help="dataset folder (manifest.json)")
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
    p.set_defaults(func=run)


def _clean(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_clean(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def run(args: argparse.Namespace) -> int:
    from sonoptic.calibration.io import save_camera_info, save_opencv_yaml, save_rig_calibration
    from sonoptic.calibration.pipeline import calibrate_dataset

    if args.no_detect and not args.points:
        raise ValueError("--no-detect needs --points FILE")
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
