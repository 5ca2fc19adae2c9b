"""Security of the GUI server: token, origin, host, rate limits, file names, --host."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import httpx
import pytest
import websockets

from sonoptic.app.security import RateLimiter, SecurityError, check_origin, safe_child, token_ok

from .conftest import TOKEN, RunningServer


@pytest.mark.parametrize("path", ["/", "/stream/camera1", "/api/frame/sonar", "/api/status"])
def test_requests_without_or_with_a_wrong_token_are_refused(gui_server: RunningServer,
                                                           path: str) -> None:
    with httpx.Client(base_url=gui_server.url, timeout=10) as c:
        assert c.get(path).status_code == 403
        assert c.get(path, params={"token": "wrong" + TOKEN}).status_code == 403
        assert c.get(path, headers={"X-Sonoptic-Token": TOKEN[:-1]}).status_code == 403


def test_the_token_opens_the_api(gui_server: RunningServer) -> None:
    with httpx.Client(base_url=gui_server.url, timeout=10) as c:
        r = c.get("/api/status", params={"token": TOKEN})
        assert r.status_code == 200
        assert r.json()["devices"]["mode"] == "live"
        r = c.get("/api/frame/camera1", headers={"X-Sonoptic-Token": TOKEN})
        assert r.status_code == 200 and r.content[:2] == b"\xff\xd8"  # a JPEG
        page = c.get("/", params={"token": TOKEN})
        assert page.status_code == 200 and "SONOPTIC" in page.text
        assert "frame-ancestors 'none'" in page.headers["content-security-policy"]
        # the page's cookie carries the token for its own streams
        assert c.get("/api/status").status_code == 200


def test_http_commands_need_the_token_explicitly(gui_server: RunningServer) -> None:
    cmd = {"cmd": "lights", "intensity": 0.5}
    with httpx.Client(base_url=gui_server.url, timeout=10) as c:
        assert c.post("/api/command", json=cmd).status_code == 403
        c.get("/", params={"token": TOKEN})  # sets the cookie
        assert c.post("/api/command", json=cmd).status_code == 403  # a cookie is not enough
        r = c.post("/api/command", json=cmd, headers={"X-Sonoptic-Token": TOKEN})
        assert r.status_code == 200 and r.json()["ok"]
        bad = c.post("/api/command", content=b"{not json", headers={"X-Sonoptic-Token": TOKEN})
        assert bad.status_code == 400 and "not JSON" in bad.json()["error"]
        # the server still serves after the bad request
        assert c.get("/api/status", params={"token": TOKEN}).status_code == 200


def test_host_header_must_be_loopback(gui_server: RunningServer) -> None:
    with httpx.Client(base_url=gui_server.url, timeout=10) as c:
        r = c.get("/api/status", params={"token": TOKEN}, headers={"Host": "evil.example"})
        assert r.status_code == 400


def _ws(gui_server: RunningServer, *, token: str | None, origin: str | None) -> str:
    async def go() -> str:
        url = f"ws://127.0.0.1:{gui_server.port}/ws"
        if token is not None:
            url += f"?token={token}"
        try:
            async with websockets.connect(url, origin=origin, open_timeout=10) as ws:
                await ws.send(json.dumps({"cmd": "tilt", "sensor": "camera1", "deg": 99}))
                for _ in range(20):
                    msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
                    if msg["type"] == "reply":
                        return "reply:" + msg["error"]
                return "no reply"
        except websockets.exceptions.InvalidStatus as exc:
            return f"refused:{exc.response.status_code}"
        except websockets.exceptions.ConnectionClosed as exc:
            return f"closed:{exc.rcvd.code if exc.rcvd else None}"

    return asyncio.run(go())


def test_websocket_needs_token_and_own_origin(gui_server: RunningServer) -> None:
    own = gui_server.url
    assert _ws(gui_server, token=None, origin=own).startswith(("refused:403", "closed:1008"))
    assert _ws(gui_server, token=TOKEN, origin="http://evil.example").startswith(
        ("refused:403", "closed:1008"))
    out = _ws(gui_server, token=TOKEN, origin=own)
    assert out.startswith("reply:") and "-45..45" in out  # a bad value is refused, named


def test_safe_child_keeps_files_in_the_folder(tmp_path: Path) -> None:
    assert safe_child(tmp_path, "rec_01.bag") == (tmp_path / "rec_01.bag").resolve()
    for bad in ["../x", "a/b", "/etc/passwd", ".hidden", "", "a" * 101, "x\\..\\y", "..",
                "a\x00b"]:
        with pytest.raises(SecurityError):
            safe_child(tmp_path, bad)


def test_token_and_origin_helpers() -> None:
    assert token_ok("abc", "abc") and not token_ok(None, "abc") and not token_ok("", "abc")
    assert check_origin("http://127.0.0.1:8600", "127.0.0.1:8600", set())
    assert not check_origin("http://127.0.0.1:9999", "127.0.0.1:8600", set())
    assert check_origin("http://ops.example", "127.0.0.1:8600", {"http://ops.example"})


def test_rate_limiter_refuses_bursts() -> None:
    lim = RateLimiter(rate=1.0, burst=3)
    assert [lim.allow("tilt") for _ in range(5)] == [True, True, True, False, False]
    assert lim.allow("lights")  # buckets are separate


def test_actuator_floods_are_rate_limited(gui_server: RunningServer) -> None:
    replies = [gui_server.engine.command({"cmd": "tilt", "sensor": "sonar", "deg": -17},
                                         client="flood") for _ in range(30)]
    refused = [r for r in replies if not r["ok"]]
    assert refused and "too many" in refused[0]["error"]
    assert replies[0]["ok"]


def test_serve_refuses_a_remote_host_without_allow_remote(
        capsys: pytest.CaptureFixture[str]) -> None:
    from sonoptic.cli import main

    assert main(["serve", "--host", "0.0.0.0", "--port", "1"]) == 1
    err = capsys.readouterr().err
    assert "--allow-remote" in err and "0.0.0.0" in err


def test_token_sources(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from sonoptic.commands.serve import token_from

    monkeypatch.delenv("SONOPTIC_TOKEN", raising=False)
    tok, origin = token_from(None)
    assert len(tok) >= 32 and origin == "generated"
    rig = tmp_path / "rig.yaml"
    rig.write_text("gui:\n  token: rig-file-token-0123456789\n")
    assert token_from(rig) == ("rig-file-token-0123456789", f"rig file {rig}")
    monkeypatch.setenv("SONOPTIC_TOKEN", "env-token-0123456789")
    assert token_from(rig)[0] == "env-token-0123456789"
    monkeypatch.setenv("SONOPTIC_TOKEN", "short")
    with pytest.raises(ValueError, match="16 characters"):
        token_from(None)
