"""The GUI's web server (Starlette): page, MJPEG streams, WebSocket controls, HTTP API.

Routes
------
``GET /``                 the page (needs the token; sets a same-site cookie for the rest)
``GET /static/...``       page assets (plain HTML/JS/CSS shipped in the package)
``GET /stream/{pane}``    MJPEG (``multipart/x-mixed-replace``) of one pane; ``?w=&h=``:
                          the box the pane is shown in (device px), so the server
                          renders and sends it at that size
``GET /api/frame/{pane}`` the newest JPEG of one pane
``GET /api/status``       the telemetry message as JSON
``POST /api/command``     one control message (JSON), same as over the WebSocket
``WS /ws``                controls in, replies and telemetry (every 0.5 s) out

Every route but ``/static`` needs the token; the WebSocket also needs the page's own
Origin; with the default 127.0.0.1 binding the Host header must name the loopback host
(defeats DNS rebinding).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import secrets
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from starlette.applications import Starlette
from starlette.middleware import Middleware
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.requests import HTTPConnection, Request
from starlette.responses import (
    HTMLResponse,
    JSONResponse,
    PlainTextResponse,
    Response,
    StreamingResponse,
)
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from sonoptic.app.engine import Engine
from sonoptic.app.security import check_origin, token_ok
from sonoptic.app.views import PANES

__all__ = ["ServerConfig", "create_app"]

_BOUNDARY = "sonopticframe"
_HEADERS = {
    "Cache-Control": "no-store",
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",
}
_CSP = ("default-src 'self'; img-src 'self' data: blob:; connect-src 'self' ws: wss:; "
        "style-src 'self'; script-src 'self'; frame-ancestors 'none'")


@dataclass
class ServerConfig:
    """What the app needs besides the engine."""

    token: str
    port: int
    allow_remote: bool = False
    allowed_origins: set[str] = field(default_factory=set)
    status_period_s: float = 0.5


#: Largest display box a stream may ask for (pixels per side).
MAX_BOX_PX = 8192


def _box(w: str | None, h: str | None) -> tuple[int, int] | None | str:
    """The ``w``/``h`` query of a stream as a box, None when absent, or the error text."""
    if w is None and h is None:
        return None
    try:
        bw, bh = int(w or ""), int(h or "")
    except ValueError:
        return f"'w' and 'h' must both be integers (pixels), got w={w!r}, h={h!r}"
    if not (16 <= bw <= MAX_BOX_PX and 16 <= bh <= MAX_BOX_PX):
        return f"'w' and 'h' must be within 16..{MAX_BOX_PX} pixels, got w={bw}, h={bh}"
    return bw, bh


def _static_dir() -> Path:
    return Path(str(resources.files("sonoptic.app") / "static"))


def create_app(engine: Engine, config: ServerConfig) -> Starlette:
    """The Starlette application serving ``engine``."""
    cookie = f"sonoptic_token_{config.port}"

    def token_of(conn: HTTPConnection) -> str | None:
        return (conn.query_params.get("token") or conn.headers.get("x-sonoptic-token")
                or conn.cookies.get(cookie))

    def authorised(conn: HTTPConnection) -> bool:
        return token_ok(token_of(conn), config.token)

    def refuse() -> Response:
        return PlainTextResponse("403: a valid token is needed (open the URL printed by "
                                 "'sonoptic serve', which carries ?token=...)\n", 403,
                                 headers=_HEADERS)

    async def index(request: Request) -> Response:
        if not authorised(request):
            return refuse()
        html = (_static_dir() / "index.html").read_text(encoding="utf-8")
        resp = HTMLResponse(html, headers={**_HEADERS, "Content-Security-Policy": _CSP})
        resp.set_cookie(cookie, config.token, httponly=True, samesite="strict")
        return resp

    async def stream(request: Request) -> Response:
        if not authorised(request):
            return refuse()
        pane = request.path_params["pane"]
        if pane not in PANES:
            return PlainTextResponse(f"404: no pane {pane!r}; panes: {list(PANES)}\n", 404)

        box = _box(request.query_params.get("w"), request.query_params.get("h"))
        if isinstance(box, str):
            return PlainTextResponse(f"400: {box}\n", 400, headers=_HEADERS)

        async def parts() -> AsyncIterator[bytes]:
            last = 0
            with engine.hub.watch(pane, box):  # counted while the client reads
                while True:
                    fr = await engine.hub.next(pane, last, timeout=1.0)
                    if fr is None:
                        continue
                    last = fr.seq
                    head = (f"--{_BOUNDARY}\r\nContent-Type: image/jpeg\r\n"
                            f"Content-Length: {len(fr.jpeg)}\r\nX-Frame-Seq: {fr.seq}"
                            "\r\n\r\n")
                    yield head.encode("ascii") + fr.jpeg + b"\r\n"

        return StreamingResponse(parts(), media_type=f"multipart/x-mixed-replace; "
                                                     f"boundary={_BOUNDARY}",
                                 headers=_HEADERS)

    async def frame(request: Request) -> Response:
        if not authorised(request):
            return refuse()
        pane = request.path_params["pane"]
        if pane not in PANES:
            return PlainTextResponse(f"404: no pane {pane!r}; panes: {list(PANES)}\n", 404)
        engine.hub.touch(pane)
        fr = engine.hub.latest(pane)
        if fr is None:
            return PlainTextResponse(f"503: no frame yet on pane {pane!r}\n", 503)
        return Response(fr.jpeg, media_type="image/jpeg",
                        headers={**_HEADERS, "X-Frame-Seq": str(fr.seq)})

    async def status(request: Request) -> Response:
        if not authorised(request):
            return refuse()
        return JSONResponse(engine.status(), headers=_HEADERS)

    async def command(request: Request) -> Response:
        # no cookie for state-changing HTTP requests: the token must come explicitly
        given = request.headers.get("x-sonoptic-token") or request.query_params.get("token")
        if not token_ok(given, config.token):
            return refuse()
        try:
            body = json.loads(await request.body())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            return JSONResponse({"type": "reply", "ok": False,
                                 "error": f"body is not JSON: {exc}"}, 400)
        reply = await asyncio.to_thread(engine.command, body, client="http")
        return JSONResponse(reply, 200 if reply["ok"] else 400, headers=_HEADERS)

    async def ws(websocket: WebSocket) -> None:
        host = websocket.headers.get("host")
        if not check_origin(websocket.headers.get("origin"), host, config.allowed_origins):
            await websocket.close(code=1008, reason="origin not allowed")
            return
        if not authorised(websocket):
            await websocket.close(code=1008, reason="token needed")
            return
        await websocket.accept()
        client = secrets.token_hex(4)
        lock = asyncio.Lock()

        async def send(msg: dict[str, Any]) -> None:
            async with lock:
                await websocket.send_text(json.dumps(msg, default=str))

        async def telemetry() -> None:
            while True:
                await send(engine.status())
                await asyncio.sleep(config.status_period_s)

        task = asyncio.create_task(telemetry())
        try:
            while True:
                text = await websocket.receive_text()
                if len(text) > 16384:
                    await send({"type": "reply", "ok": False, "error": "message too long"})
                    continue
                try:
                    msg = json.loads(text)
                except json.JSONDecodeError as exc:
                    await send({"type": "reply", "ok": False, "error": f"not JSON: {exc}"})
                    continue
                reply = await asyncio.to_thread(engine.command, msg, client=client)
                await send(reply)
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task

    @contextlib.asynccontextmanager
    async def lifespan(app: Starlette) -> AsyncIterator[None]:
        engine.hub.bind(asyncio.get_running_loop())
        engine.start()
        try:
            yield
        finally:
            await asyncio.to_thread(engine.close)

    routes = [
        Route("/", index),
        Route("/stream/{pane}", stream),
        Route("/api/frame/{pane}", frame),
        Route("/api/status", status),
        Route("/api/command", command, methods=["POST"]),
        WebSocketRoute("/ws", ws),
        Mount("/static", app=StaticFiles(directory=_static_dir()), name="static"),
    ]
    middleware = []
    if not config.allow_remote:
        middleware.append(Middleware(TrustedHostMiddleware,
                                     allowed_hosts=["127.0.0.1", "localhost", "[::1]"]))
    return Starlette(routes=routes, middleware=middleware, lifespan=lifespan)
