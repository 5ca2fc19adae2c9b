"""``sonoptic replay BAG [--speed X]``: play a recording back through the live streams."""

from __future__ import annotations

import argparse
import json
import sys
import time

__all__ = ["register", "run"]


def _speed(text: str) -> float:
    if text.lower() in ("max", "inf", "fast"):
        return float("inf")
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"speed must be a number or 'max', got {text!r}"
                                         ) from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"speed must be > 0, got {text!r}")
    return v


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "replay", help="play a recorded bag back (1x, Nx or as fast as possible)",
        description="Play BAG back into the same frame streams as live data and report what "
                    "each stream delivered. A bag cut short by a crash is recovered first.")
    p.add_argument("bag", metavar="BAG")
    p.add_argument("--speed", type=_speed, default=1.0, metavar="X",
                   help="playback speed: 1 (real time), N, or 'max' (default 1)")
    p.add_argument("--seek", type=float, default=0.0, metavar="S",
                   help="start S seconds into the bag")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sonoptic.acquisition.replay import BagReplay

    replay = BagReplay(args.bag, speed=args.speed)
    try:
        if replay.recovery is not None and replay.recovery.recovered_files:
            print(f"sonoptic: warning: {args.bag} was cut short; recovered "
                  f"{replay.recovery.total_messages} messages from "
                  f"{', '.join(replay.recovery.recovered_files)}", file=sys.stderr)
        if args.seek:
            replay.seek(args.seek)
        t0 = time.monotonic()
        replay.start()
        last = t0
        while not replay.wait(0.2):
            if not args.quiet and time.monotonic() - last >= 1.0:
                last = time.monotonic()
                print(f"replay {replay.position_s:7.2f} / {replay.duration_s:.2f} s",
                      file=sys.stderr)
        wall = time.monotonic() - t0
        streams = {n: {"kind": s.kind, "frames": s.health().frames,
                       "topic": getattr(s, "topic", "")} for n, s in replay.sources.items()}
        summary = {
            "bag": str(replay.path),
            "duration_s": replay.duration_s,
            "wall_s": wall,
            "speed": replay.speed,
            "streams": streams,
            "sync": replay.synchronizer.stats.as_dict(),
            "devices": {n: d.as_dict() for n, d in replay.device_states().items()},
            "error": replay.error,
        }
    finally:
        replay.close()
    if args.json:
        print(json.dumps(summary, indent=2, default=str))
    else:
        print(f"{summary['bag']}: {summary['duration_s']:.2f} s of recording played in "
              f"{wall:.2f} s")
        for n, s in streams.items():
            print(f"  {n} ({s['kind']}, {s['topic']}): {s['frames']} frames")
        print(f"  synchronized sets: {replay.synchronizer.stats.emitted}")
    return 0
