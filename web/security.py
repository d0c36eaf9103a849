"""Logins, sessions, CSRF and API tokens, and the `require(permission)` dependency every route uses.

A browser holds a session cookie (HttpOnly, SameSite=Strict) and a CSRF cookie its scripts can read; every
unsafe request made with the session must echo the CSRF value in `X-CSRF-Token`. Automation clients send
`Authorization: Bearer <token>` instead and need no CSRF token (no ambient credential to abuse)."""

from __future__ import annotations

import hmac
import math
import secrets
import threading
import time
from collections import deque
from dataclasses import dataclass, field

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError
from fastapi import Depends, HTTPException, Request

from web.permissions import allowed

SESSION_COOKIE = "nt_session"
CSRF_COOKIE = "nt_csrf"
CSRF_HEADER = "x-csrf-token"
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})

# Shared by the users API and the `station users` CLI, so both refuse the same names and passwords.
USERNAME_PATTERN = r"^[a-z][a-z0-9._-]{1,31}$"
USERNAME_RULE = "2 to 32 characters: lowercase letters, digits, '.', '_' or '-', starting with a letter"
PASSWORD_MIN = 10
PASSWORD_MAX = 1024  # argon2 takes any length; the cap only keeps a request from costing much


def password_problem(password: str, username: str | None = None) -> str | None:
    """Why a new password is refused, or None if it is acceptable."""
    if len(password) < PASSWORD_MIN:
        return f"the password must have at least {PASSWORD_MIN} characters"
    if len(password) > PASSWORD_MAX:
        return f"the password must have at most {PASSWORD_MAX} characters"
    if username and password.lower() == username.lower():
        return "the password must not be the username"
    return None


@dataclass(frozen=True)
class Principal:
    username: str
    role: str
    via: str  # "session" or "token"
    station: str | None = None  # a station account's one station (its token reports only as it)


@dataclass
class Session:
    username: str
    role: str
    csrf: str
    expires: float
    created: float = field(default_factory=time.time)
    checked: float = field(default_factory=time.time)  # when the user was last re-read from the store


class Passwords:
    """argon2id with the library's defaults (RFC 9106 low-memory profile)."""

    def __init__(self, hasher: PasswordHasher | None = None) -> None:
        self.hasher = hasher or PasswordHasher()
        self._dummy = self.hasher.hash(secrets.token_hex(8))

    def hash(self, password: str) -> str:
        return self.hasher.hash(password)

    def verify(self, stored_hash: str | None, password: str) -> bool:
        try:
            # an unknown user still costs one verification, so timing does not tell who exists
            return self.hasher.verify(stored_hash or self._dummy, password) and stored_hash is not None
        except (VerificationError, InvalidHashError):
            return False


class LoginThrottle:
    """At most `max_failures` failed logins per username in a sliding `window_s`; then the username is refused
    (429) until the oldest failure leaves the window, even with the right password, so guessing gains nothing.
    Keyed by username rather than address: the line's terminals share few addresses, and a guesser targets
    accounts. The price is that someone can lock an account for a few minutes, which an admin can live with."""

    def __init__(self, max_failures: int = 5, window_s: float = 300.0, clock=time.monotonic,
                 max_keys: int = 10_000) -> None:
        self.max_failures, self.window_s, self.clock, self.max_keys = max_failures, window_s, clock, max_keys
        self._failures: dict[str, deque[float]] = {}
        self._lock = threading.Lock()

    def _recent(self, key: str, now: float) -> deque[float] | None:
        q = self._failures.get(key)
        while q and q[0] <= now - self.window_s:
            q.popleft()
        if q is not None and not q:
            del self._failures[key]
            return None
        return q

    def retry_after(self, username: str) -> int | None:
        """Seconds until `username` may try again, or None if it may try now."""
        now = self.clock()
        with self._lock:
            q = self._recent(username, now)
            if q is None or len(q) < self.max_failures:
                return None
            return max(1, math.ceil(q[0] + self.window_s - now))

    def failed(self, username: str) -> None:
        now = self.clock()
        with self._lock:
            if len(self._failures) >= self.max_keys:  # random names must not grow memory without bound
                for k in list(self._failures):
                    self._recent(k, now)
                while len(self._failures) >= self.max_keys:
                    del self._failures[next(iter(self._failures))]
            self._failures.setdefault(username, deque()).append(now)

    def succeeded(self, username: str) -> None:
        with self._lock:
            self._failures.pop(username, None)


class Sessions:
    """In-memory sessions: a restart of the dashboard logs everyone out, which is acceptable on a line.

    A session lasts `ttl_s` from login (a shift by default), then the user logs in again. Every `recheck_s`
    the session's user is re-read from the store, so a user disabled or given another role by the CLI (another
    process, which cannot call `drop_user` here) loses the session within seconds."""

    def __init__(self, ttl_s: float = 12 * 3600, recheck_s: float = 5.0,
                 throttle: LoginThrottle | None = None) -> None:
        self.ttl_s = ttl_s
        self.recheck_s = recheck_s
        self.throttle = throttle or LoginThrottle()
        self._by_token: dict[str, Session] = {}
        self._lock = threading.Lock()

    def create(self, username: str, role: str) -> tuple[str, Session]:
        token = secrets.token_urlsafe(32)
        now = time.time()
        s = Session(username, role, secrets.token_urlsafe(24), now + self.ttl_s)
        with self._lock:
            # sessions nobody logs out of would otherwise stay until the restart
            for t in [t for t, old in self._by_token.items() if old.expires < now]:
                del self._by_token[t]
            self._by_token[token] = s
        return token, s

    def get(self, token: str | None) -> Session | None:
        if not token:
            return None
        with self._lock:
            s = self._by_token.get(token)
            if s is not None and s.expires < time.time():
                del self._by_token[token]
                return None
            return s

    def drop(self, token: str | None) -> None:
        with self._lock:
            self._by_token.pop(token or "", None)

    def drop_user(self, username: str) -> None:
        """When a user is disabled or their role changes, their sessions end at once."""
        with self._lock:
            for t in [t for t, s in self._by_token.items() if s.username == username]:
                del self._by_token[t]


def authenticate(request: Request) -> Principal | None:
    app = request.app.state
    auth = request.headers.get("authorization", "")
    if auth.lower().startswith("bearer "):
        user = app.store.token_user(auth[7:].strip())
        if user is None:
            raise HTTPException(401, "the API token is unknown, revoked or expired",
                                headers={"WWW-Authenticate": "Bearer"})
        return Principal(user["username"], user["role"], "token", user.get("station"))
    token = request.cookies.get(SESSION_COOKIE)
    s = app.sessions.get(token)
    if s is None:
        return None
    if time.time() - s.checked > app.sessions.recheck_s:
        user = app.store.get_user(s.username)
        if user is None or user.get("disabled_at") or user["role"] != s.role:
            app.sessions.drop(token)
            return None
        s.checked = time.time()
    if request.method not in SAFE_METHODS:
        sent = request.headers.get(CSRF_HEADER, "")
        if not hmac.compare_digest(sent.encode(), s.csrf.encode()):
            raise HTTPException(403, "CSRF token missing or wrong: send the nt_csrf cookie's value in X-CSRF-Token")
    return Principal(s.username, s.role, "session")


def require(permission: str):
    """A route dependency: the caller must be logged in (or hold a token) and their role must grant
    `permission`. Returns the Principal."""

    def dependency(request: Request) -> Principal:
        p = authenticate(request)
        if p is None:
            raise HTTPException(401, "log in first", headers={"WWW-Authenticate": "Bearer"})
        if not allowed(p.role, permission):
            raise HTTPException(403, f"the {p.role} role may not {permission}")
        return p

    dependency.permission = permission  # read by the permission-matrix test
    return Depends(dependency)
