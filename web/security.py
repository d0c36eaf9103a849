"""Logins, sessions, CSRF and API tokens, and the `require(permission)` dependency every route uses.

A browser holds a session cookie (HttpOnly, SameSite=Strict) and a CSRF cookie its scripts can read; every
unsafe request made with the session must echo the CSRF value in `X-CSRF-Token`. Automation clients send
`Authorization: Bearer <token>` instead and need no CSRF token (no ambient credential to abuse)."""

from __future__ import annotations

import hmac
import secrets
import threading
import time
from dataclasses import dataclass, field

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError
from fastapi import Depends, HTTPException, Request

from web.permissions import allowed

SESSION_COOKIE = "nt_session"
CSRF_COOKIE = "nt_csrf"
CSRF_HEADER = "x-csrf-token"
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})


@dataclass(frozen=True)
class Principal:
    username: str
    role: str
    via: str  # "session" or "token"


@dataclass
class Session:
    username: str
    role: str
    csrf: str
    expires: float
    created: float = field(default_factory=time.time)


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


class Sessions:
    """In-memory sessions: a restart of the dashboard logs everyone out, which is acceptable on a line."""

    def __init__(self, ttl_s: float = 12 * 3600) -> None:
        self.ttl_s = ttl_s
        self._by_token: dict[str, Session] = {}
        self._lock = threading.Lock()

    def create(self, username: str, role: str) -> tuple[str, Session]:
        token = secrets.token_urlsafe(32)
        s = Session(username, role, secrets.token_urlsafe(24), time.time() + self.ttl_s)
        with self._lock:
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
        return Principal(user["username"], user["role"], "token")
    s = app.sessions.get(request.cookies.get(SESSION_COOKIE))
    if s is None:
        return None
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
