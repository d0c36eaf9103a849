"""Logins, sessions, CSRF and API tokens, and the `require(permission)` dependency every route uses.

A browser holds a session cookie (HttpOnly, SameSite=Strict) and a CSRF cookie its scripts can read; every
unsafe request made with the session must echo the CSRF value in `X-CSRF-Token`. Automation clients send
`Authorization: Bearer <token>` instead and need no CSRF token (no ambient credential to abuse)."""

from __future__ import annotations

import contextlib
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
    """At most `max_failures` failed logins per username, and `max_per_address` per client address, in a sliding
    `window_s`; past either, the login is refused (429) until the oldest failure leaves the window, even with
    the right password, so guessing gains nothing. The per-address limit is higher: the line's terminals share
    few addresses. Someone can still lock an account for a few minutes, which an admin can live with.

    An attempt counts as a failure *before* its password is checked (`attempt`, atomic), and is taken back
    when it succeeds (`succeeded`), so simultaneous guesses cannot all get through. A key at its limit is never
    dropped to make room; when `max_keys` keys are tracked and none can go, a new key is refused (fail closed)."""

    def __init__(self, max_failures: int = 5, window_s: float = 300.0, clock=time.monotonic,
                 max_keys: int = 10_000, max_per_address: int = 50) -> None:
        self.max_failures, self.window_s, self.clock, self.max_keys = max_failures, window_s, clock, max_keys
        self.max_per_address = max_per_address
        self._failures: dict[str, deque[float]] = {}
        self._lock = threading.Lock()

    def _limit(self, key: str) -> int:
        return self.max_per_address if key.startswith("addr:") else self.max_failures

    def _recent(self, key: str, now: float) -> deque[float] | None:
        q = self._failures.get(key)
        while q and q[0] <= now - self.window_s:
            q.popleft()
        if q is not None and not q:
            del self._failures[key]
            return None
        return q

    def _wait(self, q: deque[float] | None, limit: int, now: float) -> int | None:
        if q is None or len(q) < limit:
            return None
        return max(1, math.ceil(q[-limit] + self.window_s - now))

    def _make_room(self, now: float, needed: int) -> bool:
        if len(self._failures) + needed <= self.max_keys:
            return True
        for k in list(self._failures):
            self._recent(k, now)
        for k in [k for k, q in self._failures.items() if len(q) < self._limit(k)]:  # oldest first
            if len(self._failures) + needed <= self.max_keys:
                break
            del self._failures[k]
        return len(self._failures) + needed <= self.max_keys

    @staticmethod
    def _keys(username: str, address: str | None) -> list[str]:
        return [f"user:{username}"] + ([f"addr:{address}"] if address else [])

    def attempt(self, username: str, address: str | None = None) -> tuple[int | None, float | None]:
        """Before checking a password: (seconds to wait, None) when refused, else (None, ticket) with the attempt
        already counted as a failure; pass the ticket to `succeeded` if the password was right."""
        now = self.clock()
        keys = self._keys(username, address)
        with self._lock:
            waits = [w for k in keys if (w := self._wait(self._recent(k, now), self._limit(k), now)) is not None]
            if waits:
                return max(waits), None
            if not self._make_room(now, sum(1 for k in keys if k not in self._failures)):
                return math.ceil(self.window_s), None  # flooded with locked names: refuse rather than forget
            for k in keys:
                self._failures.setdefault(k, deque()).append(now)
        return None, now

    def retry_after(self, username: str, address: str | None = None) -> int | None:
        """Seconds until `username` (from `address`) may try again, or None if it may try now."""
        now = self.clock()
        with self._lock:
            waits = [w for k in self._keys(username, address)
                     if (w := self._wait(self._recent(k, now), self._limit(k), now)) is not None]
        return max(waits) if waits else None

    def succeeded(self, username: str, address: str | None = None, ticket: float | None = None) -> None:
        """The password was right: the username's failures are cleared, and the address loses the attempt."""
        with self._lock:
            self._failures.pop(f"user:{username}", None)
            q = self._failures.get(f"addr:{address}") if address else None
            if q is not None and ticket is not None:
                with contextlib.suppress(ValueError):
                    q.remove(ticket)
                if not q:
                    del self._failures[f"addr:{address}"]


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


class _Required:
    """The dependency `require` makes: a callable that carries its permission (the permission-matrix test
    reads `permission`, which a plain function cannot declare)."""

    def __init__(self, permission: str) -> None:
        self.permission = permission

    def __call__(self, request: Request) -> Principal:
        p = authenticate(request)
        if p is None:
            raise HTTPException(401, "log in first", headers={"WWW-Authenticate": "Bearer"})
        if not allowed(p.role, self.permission):
            raise HTTPException(403, f"the {p.role} role may not {self.permission}")
        return p


def require(permission: str):
    """A route dependency: the caller must be logged in (or hold a token) and their role must grant
    `permission`. Returns the Principal."""
    return Depends(_Required(permission))
