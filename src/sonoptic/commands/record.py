"""``sonoptic record [--rig RIG.yaml] -o BAG [--duration S]``: record a rig to a ROS 2 bag."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from typing import Any

from sonoptic.acquisition.errors import RecorderError

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "record", help="record cameras, sonar and device states to a ROS 2 bag (MCAP)",
        description="Record every source of the rig (default: the simulated rig) and the "
                    "light / tilt states to a new ROS 2 bag directory BAG, until --duration "
                    "seconds have passed or Ctrl-C. A bag cut short by a crash is recovered "
                    "by `sonoptic replay` (or sonoptic.acquisition.recover_bag).")
    p.add_argument("--rig", metavar="RIG.yaml", help="rig file (default: the simulated rig)")
    p.add_argument("-o", "--output", required=True, metavar="BAG", help="bag directory to create")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--images", choices=("jpeg", "raw", "both"),
                   help="camera storage (default: the rig file's, else jpeg)")
    p.add_argument("--split-size-mb", type=float, metavar="MB", help="new file every MB")
    p.add_argument("--split-duration", type=float, metavar="S", help="new file every S seconds")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--json", action="store_true", help="print the final status as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sonoptic.acquisition import Rig

    if args.duration is not None and not args.duration > 0:
        raise ValueError(f"--duration must be > 0, got {args.duration!r}")
    options: dict[str, Any] = {}
    if args.images:
        options["images"] = args.images
    if args.split_size_mb is not None:
        options["split_size_mb"] = args.split_size_mb
    if args.split_duration is not None:
        options["split_duration_s"] = args.split_duration
    stop = threading.Event()
    previous = signal.getsignal(signal.SIGTERM)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
    rig = Rig.open(args.rig)
    try:
        rig.start()
        if not rig.wait_ready(15.0):
            late = [n for n, h in rig.health().items() if h.frames == 0]
            errors = {n: h.last_error for n, h in rig.health().items() if h.last_error}
            print(f"sonoptic: warning: no frame yet from {', '.join(late)} "
                  f"{errors or ''}; recording anyway", file=sys.stderr)
        rec = rig.start_recording(args.output, **options)
        t0 = time.monotonic()
        last = t0
        try:
            while not stop.is_set():
                if args.duration is not None and time.monotonic() - t0 >= args.duration:
                    break
                if rec.error is not None:
                    break
                stop.wait(0.1)
                if not args.quiet and time.monotonic() - last >= 1.0:
                    last = time.monotonic()
                    st = rec.status()
                    print(f"recording {st.elapsed_s:6.1f} s  {sum(st.messages.values()):6d} "
                          f"msgs  {st.bytes_written / 1e6:8.1f} MB  {st.write_rate_mbps:5.1f} "
                          f"MB/s  dropped {st.dropped}", file=sys.stderr)
        except KeyboardInterrupt:
            pass
        status = rig.stop_recording()
    finally:
        rig.close()
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, previous)
    assert status is not None
    out = status.as_dict()
    out["sources"] = {n: h.as_dict() for n, h in rig.health().items()}
    if args.json:
        print(json.dumps(out, indent=2, default=str))
    else:
        print(f"{status.path}: {sum(status.messages.values())} messages, "
              f"{status.bytes_written / 1e6:.1f} MB in {status.elapsed_s:.1f} s "
              f"({status.write_rate_mbps:.1f} MB/s), dropped {status.dropped}, "
              f"files {', '.join(status.files) or 'none'}")
        for topic, n in sorted(status.messages.items()):
            print(f"  {topic}: {n}")
    if status.error:
        raise RecorderError(status.error)
    return 0
