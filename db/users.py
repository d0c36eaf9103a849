"""Dashboard users, roles and API tokens. Passwords arrive already hashed (argon2, by the web layer); tokens
are stored only as SHA-256 digests. Every change is an audit event (never with a hash in it)."""

from __future__ import annotations

import hashlib
import re
import secrets
from collections.abc import Callable
from datetime import datetime
from typing import Any

import sqlalchemy as sa

from db import append
from db.crosscheck import password_digest
from db.models import ROLES
from db.schema import api_tokens, users

_USER_VIEW = ("username", "role", "created_at", "disabled_at", "station")
# a station's name as the line's reports carry it (web/line_models.Name)
STATION_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$")
TOKEN_ID_LEN = 16  # hex digits of the token's SHA-256 that name it in lists and URLs


def hash_token(token: str) -> str:
    # Tokens are 256-bit random strings, so a fast hash is enough (unlike passwords, they cannot be guessed).
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


def _view(row: Any) -> dict:
    return {k: getattr(row, k) for k in _USER_VIEW}


def _jsonable(d: dict) -> dict:
    return {k: (v.isoformat() if isinstance(v, datetime) else v) for k, v in d.items()}


class UsersMixin:
    """Mixed into RecordStore (needs engine, write_engine, clock)."""

    engine: sa.Engine
    write_engine: sa.Engine
    clock: Callable[[], datetime]

    def create_user(self, username: str, role: str, password_hash: str, actor: str = "system",
                    station: str | None = None) -> dict:
        """`station` binds a station account (role "station", and only it) to the one station it may report as."""
        if role not in ROLES:
            raise ValueError(f"role must be one of {ROLES}, got {role!r}")
        if (role == "station") != (station is not None):
            raise ValueError("a station account (role station) needs its station name, and only it has one")
        if station is not None and not STATION_NAME.match(station):
            raise ValueError(f"bad station name {station!r}: letters, digits, '_', '.', '-', at most 64")
        if not password_hash:
            raise ValueError("password_hash is required (hash it with argon2 before calling)")
        now = self.clock()
        with self.write_engine.begin() as conn:
            if conn.execute(sa.select(users.c.username).where(users.c.username == username)).first():
                raise ValueError(f"user {username!r} already exists")
            conn.execute(
                users.insert().values(
                    username=username, role=role, password_hash=password_hash, created_at=now, station=station
                )
            )
            after = {"username": username, "role": role, **({"station": station} if station else {}),
                     "password": password_digest(password_hash)}  # verify sees a swapped hash (db/crosscheck.py)
            append.append_audit(conn, now, actor, "user.create", "users", username, None, after)
        return self._existing_user(username)

    def get_user(self, username: str) -> dict | None:
        """The user's public fields plus `password_hash` (for the web layer to verify against)."""
        with self.engine.connect() as conn:
            row = conn.execute(sa.select(users).where(users.c.username == username)).first()
        return None if row is None else {**_view(row), "password_hash": row.password_hash}

    def _existing_user(self, username: str) -> dict:
        """The user just created or changed (users are never deleted, so missing means a broken database)."""
        user = self.get_user(username)
        if user is None:
            raise KeyError(f"no user {username!r}")
        return user

    def list_users(self) -> list[dict]:
        with self.engine.connect() as conn:
            return [_view(r) for r in conn.execute(sa.select(users).order_by(users.c.username))]

    def _change_user(self, username: str, actor: str, action: str, values: dict, audit_after: dict) -> dict:
        now = self.clock()
        with self.write_engine.begin() as conn:
            row = conn.execute(sa.select(users).where(users.c.username == username)).first()
            if row is None:
                raise KeyError(f"no user {username!r}")
            conn.execute(users.update().where(users.c.username == username).values(**values))
            before = {k: v for k, v in _jsonable(_view(row)).items() if k in audit_after}
            append.append_audit(conn, now, actor, action, "users", username, before, audit_after)
        return self._existing_user(username)

    def set_user_role(self, username: str, role: str, actor: str) -> dict:
        if role not in ROLES:
            raise ValueError(f"role must be one of {ROLES}, got {role!r}")
        user = self.get_user(username)
        if user is not None and "station" in (role, user["role"]) and role != user["role"]:
            # a person never becomes a station, nor a station's token a person's: create a new account
            raise ValueError("the station role is neither given nor taken away: create or disable the account")
        return self._change_user(username, actor, "user.role", {"role": role}, {"role": role})

    def set_password_hash(self, username: str, password_hash: str, actor: str) -> dict:
        """A new password also revokes the user's API tokens: a reset usually means the old credentials leaked."""
        user = self._change_user(username, actor, "user.password", {"password_hash": password_hash},
                                 {"password": password_digest(password_hash)})
        self._revoke_live_tokens(username, actor, "password reset")
        return user

    def _revoke_live_tokens(self, username: str, actor: str, why: str) -> None:
        now = self.clock()
        with self.write_engine.begin() as conn:
            live = conn.execute(sa.select(api_tokens.c.token_sha256, api_tokens.c.label).where(
                api_tokens.c.username == username, api_tokens.c.revoked_at.is_(None))).all()
            for row in live:
                conn.execute(api_tokens.update().where(api_tokens.c.token_sha256 == row.token_sha256)
                             .values(revoked_at=now))
                after = {"label": row.label, "token_sha256_prefix": row.token_sha256[:12], "why": why}
                append.append_audit(conn, now, actor, "token.revoke", "users", username, None, after)

    def disable_user(self, username: str, actor: str) -> dict:
        """Also revokes the user's tokens, so enabling the account again does not bring old credentials back."""
        now = self.clock()
        user = self._change_user(
            username, actor, "user.disable", {"disabled_at": now}, {"disabled_at": now.isoformat()}
        )
        self._revoke_live_tokens(username, actor, "user disabled")
        return user

    def enable_user(self, username: str, actor: str) -> dict:
        """The user may log in again with their password; tokens revoked at the disable stay revoked."""
        return self._change_user(username, actor, "user.enable", {"disabled_at": None}, {"disabled_at": None})

    def create_api_token(
        self, username: str, label: str, actor: str, expires_at: datetime | None = None
    ) -> str:
        """Returns the token once; only its SHA-256 is stored."""
        token = secrets.token_urlsafe(32)
        digest = hash_token(token)
        now = self.clock()
        with self.write_engine.begin() as conn:
            if conn.execute(sa.select(users.c.username).where(users.c.username == username)).first() is None:
                raise KeyError(f"no user {username!r}")
            conn.execute(
                api_tokens.insert().values(
                    token_sha256=digest, username=username, label=label, created_at=now, expires_at=expires_at
                )
            )
            after = {"label": label, "token_sha256_prefix": digest[:12]}
            append.append_audit(conn, now, actor, "token.create", "users", username, None, after)
        return token

    def token_user(self, token: str) -> dict | None:
        """The user a presented token belongs to, if the token is valid (not revoked, expired or disabled)."""
        now = self.clock()
        with self.engine.connect() as conn:
            row = conn.execute(
                sa.select(users, api_tokens.c.expires_at, api_tokens.c.revoked_at)
                .join(api_tokens, api_tokens.c.username == users.c.username)
                .where(api_tokens.c.token_sha256 == hash_token(token))
            ).first()
        if row is None or row.revoked_at is not None or row.disabled_at is not None:
            return None
        if row.expires_at is not None and row.expires_at <= now:
            return None
        return _view(row)

    def list_api_tokens(self, username: str | None = None) -> list[dict]:
        """Tokens (never their values), newest first: `id` is the start of the token's SHA-256, enough to name
        it for `revoke_api_token_id` and useless to an attacker."""
        q = sa.select(api_tokens).order_by(api_tokens.c.created_at.desc(), api_tokens.c.token_sha256)
        if username is not None:
            q = q.where(api_tokens.c.username == username)
        with self.engine.connect() as conn:
            return [
                {"id": r.token_sha256[:TOKEN_ID_LEN], "username": r.username, "label": r.label,
                 "created_at": r.created_at, "expires_at": r.expires_at, "revoked_at": r.revoked_at}
                for r in conn.execute(q)
            ]

    def revoke_api_token(self, token: str, actor: str) -> None:
        self._revoke(api_tokens.c.token_sha256 == hash_token(token), actor)

    def revoke_api_token_id(self, token_id: str, actor: str) -> dict:
        """Revoke by the `id` from `list_api_tokens`; returns the token's owner and label."""
        if len(token_id) != TOKEN_ID_LEN or any(c not in "0123456789abcdef" for c in token_id):
            raise KeyError("unknown token")
        return self._revoke(api_tokens.c.token_sha256.startswith(token_id, autoescape=True), actor)

    def _revoke(self, where, actor: str) -> dict:
        now = self.clock()
        with self.write_engine.begin() as conn:
            rows = conn.execute(sa.select(api_tokens).where(where)).all()
            if len(rows) != 1:
                raise KeyError("unknown token")
            row = rows[0]
            digest = row.token_sha256
            if row.revoked_at is None:  # revoking twice keeps the first time and adds no audit event
                conn.execute(
                    api_tokens.update().where(api_tokens.c.token_sha256 == digest).values(revoked_at=now)
                )
                after = {"label": row.label, "token_sha256_prefix": digest[:12]}
                append.append_audit(conn, now, actor, "token.revoke", "users", row.username, None, after)
        return {"username": row.username, "label": row.label}
