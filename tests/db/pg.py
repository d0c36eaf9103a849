"""A throw-away PostgreSQL database per test, on the server at 127.0.0.1:5432.

`RECORDS_TEST_PG` may name another server/admin database (default: postgres@127.0.0.1:5432/postgres).
When the server is unreachable the test fails if CI=true, else it is skipped with the reason.
"""

from __future__ import annotations

import contextlib
import os
import uuid

import psycopg
import pytest
from sqlalchemy.engine import make_url


def admin_url() -> str:
    return os.environ.get("RECORDS_TEST_PG", "postgresql://postgres@127.0.0.1:5432/postgres")


def _connect():
    u = make_url(admin_url())
    return psycopg.connect(
        host=u.host,
        port=u.port or 5432,
        user=u.username,
        password=u.password,
        dbname=u.database or "postgres",
        connect_timeout=3,
        autocommit=True,
    )


def require_pg() -> None:
    try:
        _connect().close()
    except psycopg.OperationalError as exc:
        msg = f"PostgreSQL at {make_url(admin_url()).render_as_string()} is unreachable: {exc}".strip()
        if os.environ.get("CI") == "true":
            pytest.fail(msg)
        pytest.skip(msg)


@contextlib.contextmanager
def temp_database(prefix: str = "records_test", template: str | None = None):
    """Create a uniquely named database (a copy of `template` if given), yield its URL, drop it (even with
    sessions still attached)."""
    require_pg()
    name = f"{prefix}_{uuid.uuid4().hex[:12]}"
    with _connect() as conn:
        conn.execute(f'CREATE DATABASE "{name}"' + (f' TEMPLATE "{template}"' if template else ""))
    try:
        yield make_url(admin_url()).set(database=name).render_as_string(hide_password=False)
    finally:
        with _connect() as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@contextlib.contextmanager
def login_roles(db_url: str, stations: tuple[str, ...] = ()):
    """Login roles for the dashboard and each station on a migrated database, with the privileges
    `station records grant` gives (db.roles), uniquely named; yields {"dashboard"|station: URL}; dropped after."""
    import sqlalchemy as sa

    from db.engine import make_engine
    from db.roles import grant

    tag = uuid.uuid4().hex[:8]
    names = {"dashboard": f"t{tag}_dashboard", **{s: f"t{tag}_{s.replace('-', '_').replace('.', '_')}" for s in
                                                  stations}}
    with _connect() as conn:
        for role in names.values():
            conn.execute(f'CREATE ROLE "{role}" LOGIN NOSUPERUSER NOCREATEDB NOCREATEROLE')
    engine = make_engine(db_url)
    try:
        with engine.begin() as conn:  # as the superuser, who may grant on the tables it owns
            grant(conn, dashboard=[names["dashboard"]], station={names[s]: s for s in stations})
        base = make_url(db_url)
        yield {k: base.set(username=r, password=None).render_as_string(hide_password=False) for k, r in names.items()}
    finally:
        with engine.begin() as conn:
            for role in names.values():
                conn.execute(sa.text(f'DROP OWNED BY "{role}"'))  # its privileges in this database
        engine.dispose()
        with _connect() as conn:
            for role in names.values():
                conn.execute(f'DROP ROLE IF EXISTS "{role}"')
