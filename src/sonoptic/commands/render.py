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
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sonoptic.io.optical import write_image

    with open_sonar(args.file) as src:
        n = len(src)
        if not -n <= args.frame < n:
            raise ValueError(f"--frame {args.frame} out of range: {args.file} has {n} frames")
        frame = src[args.frame]
    size = {"metres_per_pixel": args.mpp} if args.mpp else {"height": args.height}
    img = render(frame, colormap=args.colormap, rings=args.rings, bearing_lines=args.rings,
                 interpolation="nearest" if args.nearest else "bilinear", **size)
    write_image(args.output, img)
    print(f"wrote {args.output} ({img.shape[1]}x{img.shape[0]}, frame {args.frame % n} of {n})")
    return 0
