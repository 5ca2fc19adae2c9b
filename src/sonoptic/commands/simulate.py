"""``sonoptic simulate --out DIR``: the article's tank experiment, rendered with ground truth.

Writes camera images, sonar frames (native NPZ, and a ROS 2 bag with ``--bag``), masks
and ``manifest.json`` (schema in :data:`sonoptic.sim.dataset.MANIFEST_SCHEMA`).
``--print-defaults`` prints the default tank, water, rig and phantom YAML documents to
edit and pass back with ``--tank``, ``--water``, ``--rig`` and ``--phantom``.
"""

from __future__ import annotations

import argparse
import sys

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("simulate", help="simulate the article's tank experiment with ground truth",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", metavar="DIR", help="output folder (created)")
    p.add_argument("--rig", metavar="RIG.yaml", help="rig file (cameras, sonar, lights)")
    p.add_argument("--water", metavar="WATER.yaml", default="tank",
                   help="water file or preset: tank (default), clear, turbid")
    p.add_argument("--tank", metavar="TANK.yaml", help="tank file")
    p.add_argument("--phantom", metavar="PHANTOM.yaml", help="phantom file")
    p.add_argument("--poses", metavar="article|spread|FILE", default="article",
                   help="'article' (the 28 poses of Table 3, default), 'spread' (the same "
                        "distances and rotations spread -1/0/+1 m across the sonar's fan "
                        "and -0.4/0/+0.4 m in depth: the plan to follow in the water, it "
                        "separates the sonar's yaw from tx and tz from the pitch; see "
                        "docs/calibration.md) or a YAML/JSON list")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="random seed (default 0)")
    p.add_argument("--size", metavar="WxH", help="camera resolution (default: the rig's, "
                                                 "1920x1080)")
    p.add_argument("--bag", action="store_true", help="also write a ROS 2 bag (MCAP)")
    p.add_argument("--no-npz", action="store_true", help="do not write sonar.npz")
    p.add_argument("--sheet", action="store_true",
                   help="write sheet.png: camera 1, camera 2, sonar fan for every pose")
    p.add_argument("--print-defaults", action="store_true",
                   help="print the default tank, water, rig and phantom YAML and exit")
    p.set_defaults(func=run)


def parse_size(text: str | None) -> tuple[int, int] | None:
    """``--size WxH`` as ``(width, height)`` (``None`` stays ``None``)."""
    if text is None:
        return None
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--size must look like 1280x720, got {text!r}") from None
    if w < 8 or h < 8:
        raise ValueError(f"--size must be at least 8x8, got {text!r}")
    return w, h


def default_yaml() -> str:
    """The default scene as four commented YAML documents."""
    import yaml

    from sonoptic.sim.config import to_mapping
    from sonoptic.sim.scene import Scene

    scene = Scene()
    parts = []
    for name, obj in (("tank", scene.tank), ("water", scene.water), ("rig", scene.rig),
                      ("phantom", scene.phantom)):
        body = yaml.safe_dump(to_mapping(obj), sort_keys=False, default_flow_style=None)
        parts.append(f"# --- {name}: save as {name}.yaml and pass --{name} {name}.yaml\n{body}")
    return "---\n".join(parts)


def run(args: argparse.Namespace) -> int:
    from sonoptic.sim.config import SceneConfigError
    from sonoptic.sim.dataset import validate_poses, write_dataset
    from sonoptic.sim.scene import (
        POSE_PLANS,
        Phantom,
        Rig,
        Scene,
        Tank,
        load_phantom,
        load_poses,
        load_rig,
        load_tank,
        load_water,
    )

    if args.print_defaults:
        sys.stdout.write(default_yaml())
        return 0
    if not args.out:
        raise ValueError("--out DIR is required (or use --print-defaults)")
    if args.seed < 0:
        raise ValueError(f"--seed must be >= 0, got {args.seed}")
    tank = load_tank(args.tank) if args.tank else Tank()
    rig = load_rig(args.rig) if args.rig else Rig()
    try:
        scene = Scene(tank=tank, water=load_water(args.water), rig=rig,
                      phantom=load_phantom(args.phantom) if args.phantom else Phantom())
    except SceneConfigError as exc:  # rig vs tank: name the files involved
        files = " / ".join(f for f in (args.rig, args.tank) if f)
        raise SceneConfigError(exc.key, exc.reason, source=files or None) from None
    poses = load_poses(args.poses)
    try:
        validate_poses(scene, poses)
    except SceneConfigError as exc:
        src = None if args.poses in POSE_PLANS else str(args.poses)
        raise SceneConfigError(exc.key, exc.reason, source=src) from None
    manifest = write_dataset(args.out, scene, poses, seed=args.seed,
                             camera_size=parse_size(args.size),
                             npz=not args.no_npz, bag=args.bag, sheet=args.sheet,
                             progress=sys.stderr.isatty())
    print(f"simulated {len(poses)} poses -> {manifest}")
    return 0
