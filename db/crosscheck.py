"""Verify's cross-checks of the rows that are not chain rows themselves against the chain.

Users and API tokens change (roles, disabling, revocation), so they cannot be hash-chained rows; every change
is an audit event in the chain, though, so replaying the events must give exactly the rows: a users row or
token without its event (an account or token inserted past the application, e.g. with the dashboard's
database password), an event without its row (deleted), or a row that differs from its events (a role
raised, a revocation undone, a password hash swapped) is named. Units are derived from runs: every unit has
a run and every run its unit.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from datetime import datetime
from typing import Any

import sqlalchemy as sa
from sqlalchemy.engine import Connection

from db.schema import api_tokens, audit_events, runs, units, users

# (kind, table, row id, detail)
Finding = tuple[str, str, str | None, str]


def password_digest(password_hash: str) -> str:
    """What the audit trail keeps of a password hash: enough to see it swapped, nothing to test a guess with
    (the hash's salt is not in it)."""
    return hashlib.sha256(password_hash.encode("utf-8")).hexdigest()[:16]


def check_units(conn: Connection) -> Finding | None:
    orphan = conn.execute(
        sa.select(units.c.serial).where(~sa.exists().where(runs.c.serial == units.c.serial)).limit(1)
    ).first()
    if orphan is not None:
        return ("altered", "units", orphan.serial,
                "a unit with no run: its runs were deleted or it was inserted past the application")
    lost = conn.execute(
        sa.select(runs.c.serial).where(~sa.exists().where(units.c.serial == runs.c.serial)).limit(1)
    ).first()
    if lost is not None:
        return "missing", "units", lost.serial, "runs of this serial have no units row: it was deleted"
    return None


def _events(conn: Connection, prefix: str) -> Sequence[Any]:
    return conn.execute(
        sa.select(audit_events.c.seq, audit_events.c.action, audit_events.c.target_id, audit_events.c.after)
        .where(audit_events.c.action.startswith(prefix), audit_events.c.target_table == "users")
        .order_by(audit_events.c.seq)
    ).all()


def _replay_users(conn: Connection) -> dict[str, dict]:
    state: dict[str, dict] = {}
    for e in _events(conn, "user."):
        after = json.loads(e.after) if e.after else {}
        if e.action == "user.create":
            state[e.target_id] = {"role": after.get("role"), "station": after.get("station"),
                                  "disabled_at": None, "password": after.get("password")}
        elif e.target_id in state:
            s = state[e.target_id]
            if e.action == "user.role":
                s["role"] = after.get("role")
            elif e.action in ("user.disable", "user.enable"):
                s["disabled_at"] = after.get("disabled_at")
            elif e.action == "user.password":
                s["password"] = after.get("password")  # None for events older than the digest: not compared
    return state


def check_users(conn: Connection) -> Finding | None:
    want = _replay_users(conn)
    rows = {r.username: r for r in conn.execute(sa.select(users))}
    for name, r in sorted(rows.items()):
        s = want.get(name)
        if s is None:
            return "altered", "users", name, "an account with no user.create event: added past the application"
        said = s["disabled_at"] and datetime.fromisoformat(s["disabled_at"])
        for what, have, expect in (("role", r.role, s["role"]), ("station", r.station, s["station"]),
                                   ("disabled_at", r.disabled_at, said or None)):
            if have != expect:
                return "altered", "users", name, f"its {what} is {have!r}, its audit events say {expect!r}"
        if s["password"] is not None and password_digest(r.password_hash) != s["password"]:
            return "altered", "users", name, "its password hash is not the one its audit events recorded"
    for name in sorted(set(want) - set(rows)):
        return "missing", "users", name, "the account its user.create event recorded was deleted"
    return None


def check_tokens(conn: Connection) -> Finding | None:
    made: dict[tuple[str, str], str | None] = {}
    revoked: set[tuple[str, str]] = set()
    for e in _events(conn, "token."):
        after = json.loads(e.after) if e.after else {}
        key = (e.target_id, str(after.get("token_sha256_prefix")))
        if e.action == "token.create":
            made[key] = after.get("label")
        elif e.action == "token.revoke":
            revoked.add(key)
    seen = set()
    for r in conn.execute(sa.select(api_tokens)):
        key = (r.username, r.token_sha256[:12])
        seen.add(key)
        where = f"{r.username}'s token {key[1]}"
        if key not in made or made[key] != r.label:
            return "altered", "api_tokens", where, "a token with no token.create event: added past the application"
        if (r.revoked_at is not None) != (key in revoked):
            said = "revoked" if key in revoked else "not revoked"
            return "altered", "api_tokens", where, f"its audit events say it was {said}; the row disagrees"
    for key in sorted(set(made) - seen):
        return "missing", "api_tokens", f"{key[0]}'s token {key[1]}", "its token.create event has no row"
    return None


def _readable(conn: Connection, table: str) -> bool:
    # a station's login may not read users or tokens (db/roles.py): verify then checks what it can see
    if conn.dialect.name != "postgresql":
        return True
    return bool(conn.execute(sa.text("SELECT has_table_privilege(:t, 'SELECT')"), {"t": table}).scalar())


def first_finding(conn: Connection, notes: list[str]) -> Finding | None:
    for table, check in (("units", check_units), ("users", check_users), ("api_tokens", check_tokens)):
        if not _readable(conn, table):
            notes.append(f"{table} not checked: this database login may not read them")
            continue
        found = check(conn)
        if found is not None:
            return found
    return None
