"""``sonoptic serve``: the operator GUI in the browser (live rig, simulated by default)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

__all__ = ["build_server", "register", "run", "token_from"]

DEFAULT_PORT = 8600


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "serve", help="operator GUI in the browser (cameras, sonar fan, fusion, controls)",
        description="Serve the operator GUI: live camera, sonar fan and fused views with "
                    "lights, tilt, enhancement, recording and replay. Without --rig it runs "
                    "the simulated tank. Prints the URL to open (it carries the access token).")
    p.add_argument("--rig", type=Path, metavar="RIG.yaml",
                   help="rig file (default: the simulated rig); an optional 'gui: {token: ...}' "
                        "section sets the token")
    p.add_argument("--recording", type=Path, metavar="BAG", help="replay this bag instead")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to bind (default 127.0.0.1; others need --allow-remote)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"port (default {DEFAULT_PORT})")
    p.add_argument("--allow-remote", action="store_true",
                   help="allow binding another address than loopback (anyone who can reach "
                        "the port and holds the token controls the rig)")
    p.add_argument("--output-dir", type=Path, default=Path("sonoptic-data"),
                   help="the only folder recordings and snapshots are written to "
                        "(default ./sonoptic-data)")
    p.add_argument("--camera-size", default="1280x720", metavar="WxH",
                   help="simulated camera size (default 1280x720)")
    p.add_argument("--fps", type=float, default=25.0, help="simulated frame rate (default 25)")
    p.set_defaults(func=run)


def _loopback(host: str) -> bool:
    return host in ("127.0.0.1", "localhost", "::1")


def token_from(rig: Path | None) -> tuple[str, str]:
    """The token and where it came from: env SONOPTIC_TOKEN, the rig's gui.token, or new."""
    from sonoptic.app.security import new_token
    from sonoptic.sim.config import load_yaml

    env = os.environ.get("SONOPTIC_TOKEN")
    if env:
        if len(env) < 16:
            raise ValueError("SONOPTIC_TOKEN must be at least 16 characters long")
        return env, "environment (SONOPTIC_TOKEN)"
    if rig is not None:
        data = load_yaml(rig) or {}
        gui = data.get("gui") if isinstance(data, dict) else None
        if isinstance(gui, dict) and gui.get("token") is not None:
            tok = str(gui["token"])
            if len(tok) < 16:
                raise ValueError(f"{rig}: gui.token must be at least 16 characters long")
            return tok, f"rig file {rig}"
    return new_token(), "generated"


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--camera-size must be WIDTHxHEIGHT, got {text!r}") from None
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise ValueError(f"--camera-size must be within 16..4096 a side, got {text!r}")
    return w, h


def build_server(args: argparse.Namespace, token: str) -> tuple[Any, Any]:
    """The engine and the Starlette app for parsed ``serve`` arguments."""
    from sonoptic.app.engine import Engine
    from sonoptic.app.server import ServerConfig, create_app
    from sonoptic.app.source import RigSource

    w, h = _size(args.camera_size)
    source = RigSource(rig_path=args.rig, recording=args.recording, camera_size=(w, h),
                       fps=args.fps)
    engine = Engine(source, args.output_dir, fan_height=h)
    app = create_app(engine, ServerConfig(token=token, port=args.port,
                                          allow_remote=args.allow_remote))
    return engine, app


def run(args: argparse.Namespace) -> int:
    import uvicorn

    if not _loopback(args.host) and not args.allow_remote:
        raise ValueError(f"--host {args.host} would expose the rig controls to the network; "
                         "add --allow-remote to do so on purpose")
    if not 1 <= args.port <= 65535:
        raise ValueError(f"--port must be within 1..65535, got {args.port}")
    token, origin = token_from(args.rig)
    _, app = build_server(args, token)
    shown = "127.0.0.1" if args.host in ("0.0.0.0", "::") else args.host
    if not _loopback(args.host):
        print(f"sonoptic: warning: serving on {args.host}:{args.port}, reachable from the "
              "network; anyone with the token controls the lights and servos", file=sys.stderr)
    print(f"sonoptic GUI: open http://{shown}:{args.port}/?token={token}", flush=True)
    print(f"  token from {origin}; output folder {args.output_dir.resolve()}", flush=True)
    uvicorn.run(app, host=args.host, port=args.port, log_level="warning")
    return 0
