"""``sonoptic devices [--rig RIG.yaml] [list | light NAME VALUE | tilt NAME DEG]``."""

from __future__ import annotations

import argparse
import json
from typing import Any

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "devices", help="list the rig's lights and tilt servos, switch / dim / tilt them",
        description="Without an action: list the devices and their read-back states. "
                    "`light NAME on|off|LEVEL` switches or dims a light (LEVEL 0..1; NAME "
                    "'all' for every light); `tilt NAME DEG|centre` tilts a servo within its "
                    "soft limits. Default: the simulated rig.")
    p.add_argument("--rig", metavar="RIG.yaml", help="rig file (default: the simulated rig)")
    p.add_argument("--json", action="store_true", help="print the states as JSON")
    acts = p.add_subparsers(dest="action", metavar="ACTION")
    acts.add_parser("list", help="list devices (the default)")
    lp = acts.add_parser("light", help="switch or dim a light")
    lp.add_argument("name")
    lp.add_argument("value", help="on, off or a level 0..1")
    tp = acts.add_parser("tilt", help="tilt a servo")
    tp.add_argument("name")
    tp.add_argument("angle", help="degrees (within the soft limits) or 'centre'")
    tp.add_argument("--wait", action="store_true", help="wait until the servo gets there")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sonoptic.acquisition import Rig

    rig = Rig.open(args.rig, initialize_devices=False)  # listing must not move anything
    try:
        action = args.action or "list"
        if action == "light":
            v = args.value.lower()
            if v in ("on", "off"):
                rig.set_light(args.name, on=v == "on")
            else:
                try:
                    level = float(v)
                except ValueError:
                    raise ValueError(f"light value must be on, off or a level 0..1, got "
                                     f"{args.value!r}") from None
                rig.set_light(args.name, level=level)
        elif action == "tilt":
            if args.angle.lower() in ("centre", "center"):
                rig.centre_tilt(args.name, wait=args.wait)
            else:
                try:
                    angle = float(args.angle)
                except ValueError:
                    raise ValueError(f"tilt angle must be degrees or 'centre', got "
                                     f"{args.angle!r}") from None
                rig.set_tilt(args.name, angle, wait=args.wait)
        states = rig.refresh_devices()
        rows: dict[str, Any] = {}
        for n, s in states.items():
            dev = rig.devices[n]
            rows[n] = {**s.as_dict(), "port": dev.driver.port, "channel": dev.channel}
    finally:
        rig.close()
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        for n, r in rows.items():
            if r["kind"] == "light":
                what = (f"{'on ' if r['on'] else 'off'} level {r['value']:.2f} "
                        f"(set {r['target']:.2f})")
            else:
                what = f"{r['value']:+6.1f} deg (target {r['target']:+.1f})"
            err = f"  ERROR {r['error']}" if r["error"] else ""
            print(f"{n:14s} {r['kind']:5s} {r['port']}:{r['channel']:<2d} {what} "
                  f"{r['pulse_us']:.0f} us{err}")
    return 0
