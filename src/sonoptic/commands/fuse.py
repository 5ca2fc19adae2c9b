"""``sonoptic fuse``: camera colour on the sonar fan (or sonar range on the camera view).

One pair::

    sonoptic fuse --calibration RIG.yaml --camera IMG [--camera camera2=IMG2] \\
        --sonar FRAME -o OUT.png [--method stereo|plane|arc|article] [--overlay]

A whole recording (a ROS 2 bag or a simulated dataset folder; frames paired by
timestamp)::

    sonoptic fuse --calibration RIG.yaml RECORDING -o fused.mp4

``--camera`` takes ``IMG`` (the first calibrated camera) or ``NAME=IMG``; ``--sonar``
any sonar file sonoptic reads (``--frame N`` picks the ping). ``--overlay`` writes the
sonar returns drawn on the camera image, coloured by range, instead of the fan.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from sonoptic.fusion.geometry import FusionError, ScenePlane

__all__ = ["parse_plane", "register", "run"]


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("fuse", help="fuse camera images into sonar fans (or the reverse)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("recording", nargs="?", metavar="RECORDING",
                   help="ROS 2 bag or dataset folder (video mode)")
    p.add_argument("--calibration", required=True, metavar="RIG.yaml", help="rig calibration")
    p.add_argument("--camera", action="append", default=[], metavar="[NAME=]IMG",
                   help="camera image (repeat for the second camera)")
    p.add_argument("--sonar", metavar="FRAME", help="sonar file (one-pair mode)")
    p.add_argument("--frame", type=int, default=0, help="ping index in --sonar (default 0)")
    p.add_argument("-o", "--output", required=True, metavar="OUT",
                   help="output image (.png/.jpg) or video (.mp4/.avi)")
    p.add_argument("--method", default="auto",
                   choices=["auto", "stereo", "plane", "arc", "article"],
                   help="elevation choice (auto: stereo with two cameras, else article when "
                        "the calibration has homographies, else arc)")
    p.add_argument("--plane", metavar="NX,NY,NZ,D",
                   help="scene plane n.p = D in the sonar frame (x right, y forward, z up, m)")
    p.add_argument("--view", help="calibration view whose homography --method article uses")
    p.add_argument("--overlay", action="store_true",
                   help="write the sonar returns on the (first) camera image instead")
    p.add_argument("--opacity", type=float, default=0.6, help="camera opacity (default 0.6)")
    p.add_argument("--mode", choices=["blend", "modulate"], default="blend")
    p.add_argument("--fan-height", type=int, default=1000, help="fan image height (px)")
    p.add_argument("--colormap", default="gray", help="colormap of the sonar underneath")
    p.add_argument("--enhance", action="store_true",
                   help="enhance camera images and sonar (article presets) before fusing")
    p.add_argument("--ply", metavar="OUT.ply", help="also write the coloured 3-D returns")
    p.add_argument("--fps", type=float, default=10.0, help="video frame rate (default 10)")
    p.add_argument("--max-dt", type=float, default=0.1,
                   help="largest camera-sonar time offset paired, s (default 0.1)")
    p.add_argument("--stereo-every", type=int, default=30,
                   help="video: refit the stereo plane every N frames (default 30); the "
                        "maps are rebuilt only when the plane moved")
    p.add_argument("--no-bar", action="store_true", help="no progress bar (video)")
    p.set_defaults(func=run)


def parse_plane(text: str) -> ScenePlane:
    """``"nx,ny,nz,d"`` -> :class:`ScenePlane` (error names the option)."""
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != 4 or not all(math.isfinite(v) for v in vals):
        raise FusionError(f"--plane: expected four numbers NX,NY,NZ,D, got {text!r}")
    return ScenePlane(np.asarray(vals[:3]), vals[3])


def _method(args: argparse.Namespace, calib: Any, n_images: int) -> str:
    if args.method != "auto":
        return str(args.method)
    if args.plane:
        return "plane"
    if n_images >= 2 and len(calib.cameras) >= 2:
        return "stereo"
    if any(c.plane_homographies for c in calib.cameras.values()):
        return "article"
    return "arc"


def _enhance_images(images: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    from sonoptic.reproduce import enhance_for_reproduction

    return {k: enhance_for_reproduction(v) for k, v in images.items()}


def run(args: argparse.Namespace) -> int:
    from sonoptic.calibration.io import load_rig_calibration

    calib = load_rig_calibration(args.calibration)
    plane = parse_plane(args.plane) if args.plane else None
    if args.recording:
        if args.camera or args.sonar:
            raise FusionError("give either RECORDING or --camera/--sonar, not both")
        return _video(args, calib, plane)
    if not args.camera or not args.sonar:
        raise FusionError("one-pair mode needs --camera IMG and --sonar FRAME "
                          "(or give a RECORDING)")
    return _pair(args, calib, plane)


def _pair(args: argparse.Namespace, calib: Any, plane: ScenePlane | None) -> int:
    from sonoptic.fusion.fuser import Fuser
    from sonoptic.fusion.overlay import coloured_returns, sonar_overlay, write_ply
    from sonoptic.io import open_sonar
    from sonoptic.io.optical import read_image, write_image
    from sonoptic.sonar.enhance import enhance_sonar

    names = list(calib.cameras)
    images: dict[str, np.ndarray] = {}
    for k, spec in enumerate(args.camera):
        name, _, path = spec.rpartition("=")
        if not name:
            if k >= len(names):
                raise FusionError(f"--camera {spec!r}: the calibration has only {names}; "
                                  "name the camera (NAME=IMG)")
            name = names[k]
        calib.camera(name)
        images[name] = read_image(path)
    with open_sonar(args.sonar) as src:
        if not 0 <= args.frame < len(src):
            raise FusionError(f"--frame {args.frame}: {args.sonar} has {len(src)} pings")
        frame = src[args.frame]
    if args.enhance:
        images = _enhance_images(images)
        frame = enhance_sonar(frame)
    method = _method(args, calib, len(images))
    fuser = Fuser(calib, method=method, cameras=list(images) if method != "stereo" else
                  [n for n in names if n in images], plane=plane, view=args.view,
                  fan_height=args.fan_height, opacity=args.opacity, mode=args.mode,
                  colormap=args.colormap)
    fuser.check(images, frame)
    out = Path(args.output)
    fused = None
    if method == "stereo" or not args.overlay:
        fused = fuser.fuse(images, frame)
        plane = fused.plane if plane is None else plane
    if args.overlay:
        cam = next(iter(images))
        img = sonar_overlay(images[cam], frame, calib.camera(cam), plane=plane,
                            half_aperture_rad=fuser.half_aperture_rad,
                            bearing_model=calib.sonar.bearing_model)
        write_image(out, img)
    else:
        assert fused is not None
        write_image(out, fused.image)
        for n in fused.notes:
            print(f"sonoptic: note: {n}", file=sys.stderr)
    if args.ply:
        pts, col = coloured_returns(frame, images, [calib.camera(n) for n in images],
                                    plane=plane, half_aperture_rad=fuser.half_aperture_rad,
                                    bearing_model=calib.sonar.bearing_model)
        write_ply(args.ply, pts, col)
        print(f"{args.ply}: {pts.shape[0]} points")
    cov = ", ".join(f"{k} {m.coverage * 100:.1f} %" for k, m in (fused.maps.items()
                                                                  if fused else []))
    print(f"{out}: {method} fusion" + (f" (fan coverage {cov})" if cov else ""))
    return 0


def _video(args: argparse.Namespace, calib: Any, plane: ScenePlane | None) -> int:
    from sonoptic.fusion.fuser import Fuser
    from sonoptic.fusion.recording import VideoSink, open_recording, prefetch
    from sonoptic.sonar.enhance import enhance_sonar

    rec = open_recording(args.recording, calib, max_dt_s=args.max_dt)
    method = _method(args, calib, len(rec.cameras))
    fuser = Fuser(calib, method=method, plane=plane, view=args.view,
                  fan_height=args.fan_height, opacity=args.opacity, mode=args.mode,
                  colormap=args.colormap, stereo_every=args.stereo_every)
    out = Path(args.output)
    sink = VideoSink(out, args.fps)
    it: Any = prefetch(iter(rec))
    if not args.no_bar:
        from tqdm import tqdm

        it = tqdm(it, total=len(rec), desc="fuse", unit="frame", file=sys.stderr)
    try:
        for rf in it:
            images, son = rf.images, rf.sonar
            if args.enhance:
                images = _enhance_images(images)
                son = enhance_sonar(son)
            sink.write(fuser.fuse(images, son).image)
    finally:
        sink.close()
    print(f"{out}: {sink.frames} fused frames ({method}) from {rec.kind} {rec.path}")
    return 0
