"""``sonoptic reproduce --out DIR [--rig RIG.yaml] [--water ...] [--seed N]``: the article's
experiment end to end on the simulator (simulate the 28 poses, detect, calibrate, enhance,
fuse, score), with ``DIR/report.html`` and ``DIR/results.json``.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["register", "run", "run_reproduction"]


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("reproduce", help="the article's experiment, simulated and scored",
                       description=__doc__)
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--rig", metavar="RIG.yaml", help="rig file (default: the article's rig)")
    p.add_argument("--water", metavar="WATER", default="tank",
                   help="water file or preset: tank (default), clear, turbid")
    p.add_argument("--seed", type=int, default=0, help="simulator seed (default 0)")
    p.add_argument("--poses", metavar="POSES", default="article",
                   help="'article' (the 28 of Table 3, default) or a poses YAML/JSON file")
    p.add_argument("--size", metavar="WxH", help="camera resolution (default: the rig's)")
    p.add_argument("--methods", default="stereo,article,plane",
                   help="fusion methods scored (comma list of stereo, article, plane, arc)")
    p.add_argument("--corners", choices=["detected", "picked"], default="detected",
                   help="corners of the headline calibration: detected (default) or the exact "
                        "corners plus picking noise; the other kind is scored beside it")
    p.add_argument("--no-bar", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run_reproduction(out: Path, *, rig: str | None = None, water: str = "tank", seed: int = 0,
                     poses: str | Sequence[Any] = "article", size: str | None = None,
                     methods: str = "stereo,article,plane", bar: bool = True,
                     corners: str = "detected") -> dict[str, Any]:
    """Run, write ``results.json`` and ``report.html`` into ``out``, print the summary."""
    from sonoptic.commands.simulate import parse_size
    from sonoptic.reproduce import reproduce
    from sonoptic.reproduce_report import summary_lines, write_report
    from sonoptic.sim import Scene, load_poses, load_rig, load_water

    scene = Scene(water=load_water(water))
    if rig:
        scene = Scene(scene.tank, scene.water, load_rig(rig), scene.phantom)
    meth = [m.strip() for m in methods.split(",") if m.strip()]
    pose_list = load_poses(poses) if isinstance(poses, str) else list(poses)
    res = reproduce(out, scene=scene, seed=seed, poses=pose_list,
                    camera_size=parse_size(size), methods=meth, bar=bar, corners=corners)
    res["water"] = water

    def clean(o: Any) -> Any:
        if isinstance(o, float) and not math.isfinite(o):
            return None
        if isinstance(o, dict):
            return {str(k): clean(v) for k, v in o.items()}
        if isinstance(o, list | tuple):
            return [clean(v) for v in o]
        if hasattr(o, "item") and not isinstance(o, str | bytes):
            return clean(o.item())
        return o

    res = clean(res)
    (out / "results.json").write_text(json.dumps(res, indent=1, allow_nan=False))
    write_report(out, res)
    print("\n".join(summary_lines(res)))
    print(f"report: {out / 'report.html'}  results: {out / 'results.json'}")
    return res


def run(args: argparse.Namespace) -> int:
    run_reproduction(Path(args.out), rig=args.rig, water=args.water, seed=args.seed,
                     poses=args.poses, size=args.size, methods=args.methods,
                     bar=not args.no_bar, corners=args.corners)
    return 0
