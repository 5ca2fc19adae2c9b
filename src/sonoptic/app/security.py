"""Security helpers of the GUI server: token, origin, rate limit, safe file names.

* Every stream and control needs the session token (query ``token=``, header
  ``X-Sonoptic-Token`` or, for the page's own requests, the ``sonoptic_token`` cookie
  set when the page was opened with a valid token). Tokens are compared in constant time.
* WebSocket handshakes must come from the server's own origin.
* Actuator commands pass a token bucket per kind (lights, tilt): a runaway client or a
  held-down key cannot flood the servos.
* Files are created only inside the configured output folder, under names made of
  letters, digits, ``-``, ``_`` and ``.`` (no separators, no leading dot), and the
  resolved path is checked to stay inside the folder.
"""

from __future__ import annotations

import hmac
import re
import secrets
import threading
import time
from pathlib import Path

from sonoptic.errors import SonopticError

__all__ = ["RateLimiter", "SecurityError", "check_origin", "new_token", "safe_child",
           "token_ok"]

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$")


class SecurityError(SonopticError, ValueError):
    """A request refused for security reasons (bad name, path outside the folder)."""


def new_token() -> str:
    """A fresh URL-safe random token (32 bytes of entropy)."""
    return secrets.token_urlsafe(32)


def token_ok(given: str | None, expected: str) -> bool:
    """Constant-time token comparison (None or empty never matches)."""
    if not given:
        return False
    return hmac.compare_digest(given.encode("utf-8", "replace"), expected.encode("utf-8"))


def check_origin(origin: str | None, host_header: str | None, allowed: set[str]) -> bool:
    """Whether a WebSocket ``Origin`` is the page's own (``http://<Host>``) or allowed.

    A missing Origin (non-browser clients, which must still hold the token) is accepted;
    browsers always send one, so cross-site pages are refused.
    """
    if origin is None:
        return True
    if origin in allowed:
        return True
    if host_header and origin in (f"http://{host_header}", f"https://{host_header}"):
        return True
    return False


def safe_child(folder: Path, name: str) -> Path:
    """``folder / name`` after checking ``name`` is a plain file name staying in ``folder``."""
    if not isinstance(name, str) or not _NAME.match(name) or ".." in name:
        raise SecurityError(f"bad file name {name!r}: use 1-100 letters, digits, '-', '_' "
                            "or '.', starting with a letter or digit")
    root = folder.resolve()
    path = (root / name).resolve()
    if path.parent != root:
        raise SecurityError(f"file name {name!r} leaves the output folder {str(root)!r}")
    return path


class RateLimiter:
    """Token buckets per key: ``rate`` commands a second, bursts of ``burst``."""

    def __init__(self, rate: float = 20.0, burst: int = 10) -> None:
        self.rate = float(rate)
        self.burst = float(burst)
        self._state: dict[str, tuple[float, float]] = {}
        self._lock = threading.Lock()

    def allow(self, key: str) -> bool:
        """Take one token from bucket ``key``; False when it is empty."""
        now = time.monotonic()
        with self._lock:
            level, last = self._state.get(key, (self.burst, now))
            level = min(self.burst, level + (now - last) * self.rate)
            if level < 1.0:
                self._state[key] = (level, now)
                return False
            self._state[key] = (level - 1.0, now)
            return True
