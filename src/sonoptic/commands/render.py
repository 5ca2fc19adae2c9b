"""``sonoptic render FILE -o OUT.png``: draw one sonar frame as a fan image."""

from __future__ import annotations

import argparse

from sonoptic.io import open_sonar
from sonoptic.sonar.fan import COLORMAPS, render

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("render", help="render a sonar frame as a Cartesian fan image",
                       description="Render frame N of a sonar recording to an image file.")
    p.add_argument("file", metavar="FILE")
    p.add_argument("-o", "--output", required=True, metavar="OUT.png")
    p.add_argument("--frame", type=int, default=0, metavar="N", help="frame index (default 0; "
                   "negative counts from the end)")
    p.add_argument("--colormap", default="gray", choices=sorted(COLORMAPS), metavar="NAME",
                   help=f"one of {', '.join(sorted(COLORMAPS))} (default gray)")
    p.add_argument("--rings", action="store_true", help="draw range rings and bearing lines")
    p.add_argument("--height", type=int, default=1000, help="image height in px (default 1000)")
    p.add_argument("--mpp", type=float, default=None, metavar="M",
                   help="metres per pixel (instead of --height)")
    p.add_argument("--nearest", action="store_true", help="nearest-neighbour sampling")
    p.add_argument("--topic", default=None, help="sonar topic of a ROS 2 bag")
    p.add_argument("--vmin", type=float, default=None, help="intensity shown as black")
    p.add_argument("--vmax", type=float, default=None, help="intensity shown as white")
    p.add_argument("--auto-range", dest="auto_range", action="store_true", default=None,
                   help="display range from the data's 0.5/99.5 percentiles (default for "
                        "float and 32/64-bit data)")
    p.add_argument("--full-range", dest="auto_range", action="store_false",
                   help="display the dtype's full range (default for 8/16-bit data)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sonoptic.io.optical import write_image

    if args.mpp is not None and not args.mpp > 0:
        raise ValueError(f"--mpp must be > 0, got {args.mpp!r}")
    options = {} if args.topic is None else {"topic": args.topic}
    with open_sonar(args.file, **options) as src:
        n = len(src)
        if not -n <= args.frame < n:
            raise ValueError(f"--frame {args.frame} out of range: {args.file} has {n} frames")
        frame = src[args.frame]
    size = {"metres_per_pixel": args.mpp} if args.mpp is not None else {"height": args.height}
    img = render(frame, colormap=args.colormap, rings=args.rings, bearing_lines=args.rings,
                 interpolation="nearest" if args.nearest else "bilinear", vmin=args.vmin,
                 vmax=args.vmax, auto_range=args.auto_range, **size)
    write_image(args.output, img)
    print(f"wrote {args.output} ({img.shape[1]}x{img.shape[0]}, frame {args.frame % n} of {n})")
    return 0
