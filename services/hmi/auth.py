"""Operator access: the PIN, HMAC-signed session tokens, and a small limit on wrong PINs."""
from __future__ import annotations

import hashlib
import hmac
import logging
import os
import re
import secrets
import threading
from collections import deque
from pathlib import Path

from services.runtime import clock

log = logging.getLogger("hmi.auth")

COOKIE = "hmi_session"
FAILURE_WINDOW = 60.0  # s over which wrong PINs are counted per client


def cookie_name(agent: str) -> str:
    """The session cookie of the HMI of `agent`: browsers send a host's cookies to every port,
    so the HMIs of two humans on one host must not share a cookie name."""
    return f"{COOKIE}_{re.sub(r'[^A-Za-z0-9_-]', '_', agent)}"


def load_secret(path: Path) -> bytes:
    """The signing secret, kept in the data dir (mode 0600) so sessions survive a restart."""
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        data = path.read_bytes()
        if len(data) >= 32:
            return data
        log.warning("session key too short; replacing it", extra={"path": str(path)})
    except FileNotFoundError:
        pass
    data = secrets.token_bytes(32)
    tmp = path.with_suffix(".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return data


class Auth:
    def __init__(self, pin: str, secret: bytes, session_seconds: float, attempts_per_window: int):
        self.pin = pin
        self.required = bool(pin.strip())
        # keyed by the PIN too: changing HRC_HMI_PIN ends every session
        self._key = hmac.new(secret, b"hmi-session\0" + pin.encode(), hashlib.sha256).digest()
        self.session_seconds = session_seconds
        self.attempts = attempts_per_window
        self._failures: dict[str, deque[float]] = {}
        self._lock = threading.Lock()

    # -- PIN -------------------------------------------------------------------
    def pin_ok(self, given: str) -> bool:
        return hmac.compare_digest(given.encode(), self.pin.encode())

    def retry_after(self, client: str) -> float:
        """Seconds this client must wait before trying a PIN again (0: it may try now)."""
        now = clock.monotonic()
        with self._lock:
            q = self._failures.get(client)
            if not q:
                return 0.0
            while q and now - q[0] > FAILURE_WINDOW:
                q.popleft()
            if len(q) < self.attempts:
                return 0.0
            return max(0.1, FAILURE_WINDOW - (now - q[0]))

    def failed(self, client: str) -> None:
        with self._lock:
            if len(self._failures) > 10000:  # bounded memory under a flood of addresses
                self._failures.clear()
            self._failures.setdefault(client, deque()).append(clock.monotonic())
            log.warning("wrong PIN", extra={"client": client})

    def succeeded(self, client: str) -> None:
        with self._lock:
            self._failures.pop(client, None)

    # -- session tokens ----------------------------------------------------------
    def _sign(self, payload: str) -> str:
        return hmac.new(self._key, payload.encode(), hashlib.sha256).hexdigest()

    def issue(self) -> tuple[str, int]:
        expires = int(clock.now() + self.session_seconds)
        payload = f"{expires}.{secrets.token_urlsafe(12)}"
        return f"{payload}.{self._sign(payload)}", expires

    def token_ok(self, token: str) -> bool:
        payload, _, sig = token.rpartition(".")
        expires, _, _ = payload.partition(".")
        if not payload or not expires.isdigit() or len(sig) != 64:
            return False
        if not hmac.compare_digest(sig.encode(), self._sign(payload).encode()):
            return False
        return int(expires) > clock.now()

    def authorized(self, cookie: str | None, authorization: str | None) -> bool:
        """A valid session cookie, or `Authorization: Bearer <session token or PIN>`."""
        if not self.required:
            return True
        if cookie and self.token_ok(cookie):
            return True
        if authorization and authorization[:7].lower() == "bearer ":
            given = authorization[7:].strip()
            return self.token_ok(given) or self.pin_ok(given)
        return False
