"""The dashboard's web login, free of transport: one user and password, sessions by random token.

The credentials are those `proctor secure init` / `proctor up` write (common/security.py): user
`researcher`, the password in `dashboard-web.password` beside the services' passwords. A login
(`POST /login`, or HTTP Basic on the API) that matches starts a session: a random token
(`secrets.token_urlsafe`, 32 bytes) in an HttpOnly, SameSite=Strict cookie, valid `session_ttl_s`
(12 h). Comparisons are constant-time. Failed logins are counted and logged. `WebLogin.insecure()`
(`proctor dashboard --insecure`, local experiments only) lets everyone in as `anonymous`.
"""
from __future__ import annotations

import base64
import binascii
import hmac
import logging
import secrets
import threading
from pathlib import Path

log = logging.getLogger("proctor.dashboard.auth")

COOKIE = "proctor_dashboard"
SESSION_TTL_S = 12 * 3600.0
ANONYMOUS = "anonymous"


class WebLogin:
    """Who may use the page (module docstring); thread-safe."""

    def __init__(self, user: str | None, password: str | None, session_ttl_s: float = SESSION_TTL_S):
        if (user is None) != (password is None):
            raise ValueError("give both a login user and a password, or neither (insecure)")
        if password is not None and not password:
            raise ValueError("the dashboard's login password is empty")
        self.user, self._password, self.session_ttl_s = user, password, session_ttl_s
        self._sessions: dict[str, tuple[str, float]] = {}
        self._lock = threading.Lock()
        self.failures = 0
        self.logins = 0

    @classmethod
    def insecure(cls) -> "WebLogin":
        return cls(None, None)

    @classmethod
    def from_file(cls, user: str, password_file: str | Path, **kw) -> "WebLogin":
        """The password from its file (as `proctor secure init` writes it: one line)."""
        try:
            password = Path(password_file).read_text().strip()
        except OSError as exc:
            raise ValueError(f"cannot read the dashboard's login password {password_file}: {exc}") from None
        return cls(user, password, **kw)

    @property
    def required(self) -> bool:
        return self._password is not None

    def check(self, user: str, password: str) -> bool:
        """Whether `user`/`password` is the login; a failure is counted and logged."""
        if not self.required:
            return True
        ok = hmac.compare_digest(str(user).encode(), self.user.encode()) & hmac.compare_digest(
            str(password).encode(), self._password.encode())
        if not ok:
            self.failures += 1
            log.warning("failed dashboard login for user %r (%d so far)", str(user)[:40], self.failures)
        return bool(ok)

    def start_session(self, user: str, now: float) -> str:
        token = secrets.token_urlsafe(32)
        with self._lock:
            self._sessions = {t: (u, exp) for t, (u, exp) in self._sessions.items() if exp > now}
            self._sessions[token] = (user, now + self.session_ttl_s)
            self.logins += 1
        return token

    def session_user(self, token: str | None, now: float) -> str | None:
        """The user of a valid session token, else None (always `anonymous` when no login is required)."""
        if not self.required:
            return ANONYMOUS
        if not token:
            return None
        with self._lock:
            entry = self._sessions.get(token)
            if entry is None or entry[1] <= now:
                self._sessions.pop(token, None)
                return None
            return entry[0]

    def end_session(self, token: str | None) -> None:
        with self._lock:
            self._sessions.pop(token or "", None)

    def basic_user(self, header: str | None) -> str | None:
        """The user of a valid `Authorization: Basic ...` header, else None."""
        if not self.required:
            return ANONYMOUS
        if not header or not header.lower().startswith("basic "):
            return None
        try:
            user, _, password = base64.b64decode(header[6:].strip(), validate=True).decode().partition(":")
        except (binascii.Error, UnicodeDecodeError):
            self.failures += 1
            return None
        return user if self.check(user, password) else None
