"""Engines for both back ends, with the durability settings, and Alembic migrations run in code."""

from __future__ import annotations

import os
from pathlib import Path

import sqlalchemy as sa
from sqlalchemy import event
from sqlalchemy.engine import URL, Engine, make_url

MIGRATIONS_DIR = Path(__file__).resolve().parent / "migrations"
# Any constant will do; it serialises chain appends and migrations among all writers of one PostgreSQL db.
PG_CHAIN_LOCK = 0x4E54_4152_5301
# The latest revision in db/migrations/versions (a test keeps the two equal). Lets an up-to-date database
# open without importing Alembic.
SCHEMA_HEAD = "0007"


def default_url(data_dir: str | os.PathLike | None = None) -> str:
    """`STATION_DB` if set, else SQLite under the data directory (`STATION_DATA_DIR`, ./var)."""
    env = os.environ.get("STATION_DB")
    if env:
        return env
    base = Path(data_dir or os.environ.get("STATION_DATA_DIR") or "var")
    return f"sqlite:///{base / 'records.sqlite'}"


def normalize_url(url: str | URL) -> URL:
    """Accept `postgresql://` (libpq style) and use psycopg 3 for it."""
    u = make_url(url)
    if u.drivername in ("postgresql", "postgres"):
        u = u.set(drivername="postgresql+psycopg")
    return u


def redact(url: str | URL) -> str:
    return normalize_url(url).render_as_string(hide_password=True)


def make_engine(url: str | URL, *, sqlite_begin: str = "DEFERRED", **kwargs) -> Engine:
    """sqlite_begin="IMMEDIATE" for the writer's engine; readers keep DEFERRED so that in WAL mode a long
    export or verify never holds the write lock the station needs."""
    u = normalize_url(url)
    if u.get_backend_name() == "sqlite":
        return _sqlite_engine(u, sqlite_begin, **kwargs)
    kwargs.pop("create_dir", None)
    kwargs.setdefault("pool_pre_ping", True)  # the central db may have gone away between two writes
    kwargs.setdefault("connect_args", {"connect_timeout": 5})
    return sa.create_engine(u, **kwargs)


def _sqlite_engine(u: URL, begin: str, **kwargs) -> Engine:
    # create_dir=False for a database on a mount that may be absent: creating the directory would silently
    # write to the wrong disk instead of failing until the mount is back.
    if kwargs.pop("create_dir", True) and u.database and u.database != ":memory:":
        Path(u.database).parent.mkdir(parents=True, exist_ok=True)
    engine = sa.create_engine(u, **kwargs)

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn, _record) -> None:
        # Let SQLAlchemy (not pysqlite) issue BEGIN, so that we can make it BEGIN IMMEDIATE below.
        dbapi_conn.isolation_level = None
        cur = dbapi_conn.cursor()
        cur.execute("PRAGMA busy_timeout = 30000")
        cur.execute("PRAGMA journal_mode = WAL")
        # FULL: a commit is on disk when it returns, so a run acknowledged to the station survives power loss.
        cur.execute("PRAGMA synchronous = FULL")
        cur.execute("PRAGMA foreign_keys = ON")
        cur.close()

    if begin not in ("DEFERRED", "IMMEDIATE"):
        raise ValueError(f"sqlite_begin must be DEFERRED or IMMEDIATE, got {begin!r}")

    @event.listens_for(engine, "begin")
    def _on_begin(conn) -> None:
        # IMMEDIATE takes the write lock up front: seq/attempt are read then written in one transaction, and a
        # deferred one could be refused half-way (SQLITE_BUSY on lock upgrade) instead of waiting its turn.
        conn.exec_driver_sql(f"BEGIN {begin}")

    return engine


def alembic_config():
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    return cfg


def current_revision(engine: Engine) -> str | None:
    with engine.connect() as conn:
        if not sa.inspect(conn).has_table("alembic_version"):
            return None
        return conn.execute(sa.text("SELECT version_num FROM alembic_version")).scalar()


def migrate(engine: Engine) -> None:
    """Bring the schema to the latest revision (idempotent, safe with several processes starting at once)."""
    if current_revision(engine) == SCHEMA_HEAD:
        return  # the common case; skips loading the migration scripts (station start-up time)
    from alembic import command

    cfg = alembic_config()
    try:
        with engine.begin() as conn:
            if conn.dialect.name == "postgresql":
                conn.execute(sa.text("SELECT pg_advisory_xact_lock(:k)"), {"k": PG_CHAIN_LOCK})
            cfg.attributes["connection"] = conn
            command.upgrade(cfg, "head")
    except sa.exc.ProgrammingError as exc:
        if getattr(getattr(exc, "orig", None), "sqlstate", None) != "42501":  # insufficient_privilege
            raise
        # the dashboard's and stations' roles own nothing and may not change the schema
        raise SchemaError(f"the schema is at revision {current_revision(engine)}, this code needs {SCHEMA_HEAD}, "
                          f"and the database role {engine.url.username!r} may not migrate it: run `station "
                          "records migrate` as the owner role, then `station records grant`") from exc


class SchemaError(RuntimeError):
    """The schema is not the one this code needs, and this connection may not change it."""
