"""PostgreSQL login roles for the central records: who may do what in the database itself.

The owner role (the database's owner) runs the migrations and owns every table. The dashboard and each station
log in as roles of their own that own nothing and hold only the privileges their code uses: on the record
tables INSERT and SELECT, never UPDATE, DELETE, TRUNCATE or ALTER (only an owner may ALTER a table or disable
its triggers, only a superuser may SET session_replication_role). So the append-only triggers hold against
anyone who has a program's password, not only against people who don't try. `grant` runs as the owner after
every migration (`station records grant`); creating the roles (CREATE ROLE needs CREATEROLE) is deploy's job.

Each station's role is bound to its station's name (`station_logins`, migration 0006): the database refuses a
run, or a measurement, parameter or disposition of a run, that names another station when a bound role writes
it. So a station's password writes only that station's records.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Mapping, Sequence

import sqlalchemy as sa

from db.schema import RECORD_TABLES

# What each kind of client does: tables -> privileges. Tables not named are not reachable at all.
DASHBOARD: dict[str, str] = {
    **{t: "SELECT, INSERT" for t in RECORD_TABLES},  # audit events, dispositions; reads everything
    "roles": "SELECT",
    "users": "SELECT, INSERT, UPDATE",  # role changes, disable, password reset (never DELETE)
    "api_tokens": "SELECT, INSERT, UPDATE",  # revocation
    "batches": "SELECT, INSERT",
    "batch_items": "SELECT, INSERT, UPDATE",  # the queue's states
    "alembic_version": "SELECT",  # opening the store checks the schema is current
    "station_logins": "SELECT",  # the binding trigger reads it on every run the dashboard writes
}
# A station forwards its runs and fixture records; it never sees users, tokens (their hashes) or the queue.
STATION: dict[str, str] = {**{t: "SELECT, INSERT" for t in RECORD_TABLES}, "alembic_version": "SELECT",
                           "station_logins": "SELECT"}  # the binding trigger runs as the inserting role
KINDS = {"dashboard": DASHBOARD, "station": STATION}
log = logging.getLogger(__name__)
_ROLE_NAME = re.compile(r"^[a-z_][a-z0-9_]{0,62}$")


def _ident(name: str) -> str:
    if not _ROLE_NAME.match(name):
        raise ValueError(f"bad role name {name!r}: lowercase letters, digits and '_', at most 63")
    return f'"{name}"'


def grant_statements(role: str, kind: str) -> list[str]:
    """The statements that leave `role` with exactly the privileges of `kind` on the records schema."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {sorted(KINDS)}, got {kind!r}")
    r = _ident(role)
    out = [f"REVOKE ALL ON ALL TABLES IN SCHEMA public FROM {r}",
           f"REVOKE ALL ON ALL SEQUENCES IN SCHEMA public FROM {r}",
           f"GRANT USAGE ON SCHEMA public TO {r}"]
    out += [f"GRANT {privs} ON {table} TO {r}" for table, privs in KINDS[kind].items()]
    if kind == "dashboard":
        out.append(f"GRANT USAGE ON SEQUENCE batch_items_item_id_seq TO {r}")  # the queue's serial key
    return out


STATION_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$")  # station.service.config's NAME


def station_binding(text: str) -> tuple[str, str]:
    """`ROLE=STATION` (the CLI's --station) -> (role, station)."""
    role, sep, station = text.partition("=")
    if not sep or not STATION_NAME.match(station):
        raise ValueError(f"--station {text!r}: give ROLE=STATION, the login role and the station it is")
    _ident(role)
    return role, station


def grant(conn: sa.Connection, dashboard: Sequence[str] = (), station: Mapping[str, str] | None = None) -> None:
    """As the owner: give each role its kind's privileges and bind each station role (role -> station name)
    to its station (idempotent; run after every migration). PUBLIC loses CREATE on the schema so no client can
    plant a table of its own there."""
    if conn.dialect.name != "postgresql":
        raise ValueError("database roles are PostgreSQL's; a SQLite store is one station's own file")
    station = dict(station or {})
    conn.exec_driver_sql("REVOKE CREATE ON SCHEMA public FROM PUBLIC")
    for kind, roles in (("dashboard", dashboard), ("station", station)):
        for role in roles:
            for stmt in grant_statements(role, kind):
                conn.exec_driver_sql(stmt)
    for role, name in station.items():
        if not STATION_NAME.match(name):
            raise ValueError(f"bad station name {name!r} for the role {role!r}")
        conn.execute(sa.text("INSERT INTO station_logins (role_name, station) VALUES (:r, :s) "
                             "ON CONFLICT (role_name) DO UPDATE SET station = EXCLUDED.station"),
                     {"r": role, "s": name})
    # a role granted as the dashboard is bound to no station (it writes for all of them)
    if dashboard:
        conn.execute(sa.text("DELETE FROM station_logins WHERE role_name = ANY(:d)"), {"d": list(dashboard)})


def privilege_problem(conn: sa.Connection) -> str | None:
    """Why this connection's role is too powerful for a station or dashboard (a superuser, or the owner of the
    record tables, can rewrite records), or None."""
    if conn.dialect.name != "postgresql":
        return None
    row = conn.execute(sa.text(
        "SELECT r.rolsuper, r.rolbypassrls, current_user AS me, "
        "(SELECT bool_or(pg_has_role(current_user, c.relowner, 'USAGE')) FROM pg_class c "
        " JOIN pg_namespace n ON n.oid = c.relnamespace WHERE n.nspname = 'public' AND c.relname = 'runs') AS owns "
        "FROM pg_roles r WHERE r.rolname = current_user")).one()
    if row.rolsuper:
        return f"the database role {row.me!r} is a superuser"
    if row.owns:
        return f"the database role {row.me!r} owns the record tables (it may ALTER them and disable their triggers)"
    if row.rolbypassrls:
        return f"the database role {row.me!r} bypasses row security"
    return None


class PrivilegedLogin(PermissionError):
    """A station would write the central records as a role that can rewrite them."""


def refuse_privileged(conn: sa.Connection, who: str = "a station") -> None:
    problem = privilege_problem(conn)
    if problem:
        raise PrivilegedLogin(f"{problem}: {who} must log in as its own role that owns nothing (docs/operations.md, "
                              "Security model), or set [station] allow_privileged_db = true to run anyway")


def check_central(url: str, timeout_s: float = 3.0) -> None:
    """At start-up: refuse a privileged central login. A central database that does not answer is no reason
    not to start (runs wait in the local store); the forwarder checks again when it connects."""
    from db.engine import make_engine, normalize_url

    if normalize_url(url).get_backend_name() != "postgresql":
        return
    engine = make_engine(url, connect_args={"connect_timeout": max(1, int(timeout_s))})
    try:
        with engine.connect() as conn:
            refuse_privileged(conn)
    except sa.exc.OperationalError as exc:
        log.warning("the central database does not answer (%s); its login is checked when it does",
                    str(exc.orig or exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__)
    finally:
        engine.dispose()
