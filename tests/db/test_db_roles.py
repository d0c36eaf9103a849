"""Database roles (issue 13) on the real PostgreSQL, made by the deployment's own scripts: deploy/db-roles.sh as
the superuser, deploy/migrate.sh as the owner. As the dashboard's or a station's login role, INSERT and SELECT
work through the real code, and every way around the append-only rule fails: ALTER TABLE ... DISABLE TRIGGER,
SET session_replication_role = replica, UPDATE, DELETE, TRUNCATE; a station cannot even read the users' table.
The station service refuses a superuser or owner login unless told otherwise.

The roles have unique names (other tests share the server) and are dropped after the test, whatever happens."""

from __future__ import annotations

import os
import subprocess
import sys
import uuid
from pathlib import Path

import psycopg
import pytest
import sqlalchemy as sa
from sqlalchemy.engine import make_url

from db.batches import BatchQueue
from db.forward import ForwardingStore
from db.roles import PrivilegedLogin, check_central, privilege_problem, refuse_privileged
from db.signing import HeadPublisher
from db.store import RecordStore
from tests.db.helpers import make_record
from tests.db.pg import _connect, admin_url, require_pg
from tests.tools import require_tool

pytestmark = pytest.mark.postgres
ROOT = Path(__file__).resolve().parents[2]
STATIONS = ("st-a", "st-b")


def _psql_env(**extra) -> dict:
    u = make_url(admin_url())
    env = {**os.environ, "PGHOST": u.host or "127.0.0.1", "PGPORT": str(u.port or 5432),
           "PGUSER": u.username or "postgres", **extra}
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"  # `station` of this venv
    if u.password:
        env["PGPASSWORD"] = u.password
    return env


@pytest.fixture(scope="module")
def line_db():
    """A records database made the way a line makes it; yields {kind: URL} for owner, dashboard, stations."""
    require_pg()
    require_tool("psql", "postgresql-client", "deploy/db-roles.sh needs it")
    tag = uuid.uuid4().hex[:8]
    prefix, db = f"t{tag}_", f"records_roles_{tag}"
    roles = [f"{prefix}owner", f"{prefix}dashboard", *(f"{prefix}{s.replace('-', '_')}" for s in STATIONS)]
    env = _psql_env(NTARS_ROLE_PREFIX=prefix, NTARS_DB_NAME=db, NTARS_STATIONS=" ".join(STATIONS),
                    NTARS_OWNER_DB_PASSWORD="owner-pw", NTARS_DASHBOARD_DB_PASSWORD="dash-pw",
                    **{f"NTARS_{s.upper().replace('-', '_')}_DB_PASSWORD": f"{s}-pw" for s in STATIONS})
    base = make_url(admin_url()).set(database=db, password=None)
    urls = {"owner": base.set(username=roles[0]), "dashboard": base.set(username=roles[1]),
            **{s: base.set(username=r) for s, r in zip(STATIONS, roles[2:], strict=True)},
            "superuser": make_url(admin_url()).set(database=db)}
    urls = {k: u.render_as_string(hide_password=False) for k, u in urls.items()}
    try:
        for script, extra in (("db-roles.sh", {}), ("migrate.sh", {"NTARS_DB": urls["owner"]})):
            r = subprocess.run(["sh", str(ROOT / "deploy" / script)], env={**env, **extra}, capture_output=True,
                               text=True, timeout=120)
            assert r.returncode == 0, f"{script}: {r.stdout}\n{r.stderr}"
        yield urls
    finally:
        with _connect() as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{db}" WITH (FORCE)')
            for role in roles:
                conn.execute(f'DROP ROLE IF EXISTS "{role}"')


def _refused(url: str, statements: list[str]) -> list[str]:
    """Each statement in its own transaction; the ones that were NOT refused for lack of privilege."""
    got = []
    u = make_url(url)
    with psycopg.connect(host=u.host, port=u.port or 5432, user=u.username, dbname=u.database) as conn:
        for stmt in statements:
            try:
                conn.execute(stmt)
                got.append(f"{stmt}: went through")
            except psycopg.errors.InsufficientPrivilege:
                pass
            except psycopg.Error as exc:
                got.append(f"{stmt}: {type(exc).__name__} {exc}")
            conn.rollback()
    return got


ATTACKS = ["ALTER TABLE {t} DISABLE TRIGGER USER", "ALTER TABLE {t} DISABLE TRIGGER ALL",
           "SET session_replication_role = replica", "UPDATE {t} SET {c} = {c}", "DELETE FROM {t}",
           "TRUNCATE {t}", "DROP TABLE {t}", "CREATE TABLE mine (x int)", "ALTER ROLE CURRENT_USER SUPERUSER",
           "SET ROLE {owner}"]


COLUMN = {"runs": "outcome", "audit_events": "actor", "measurements": "value", "dispositions": "kind",
          "fixture_models": "model", "chain_heads": "row_hash", "station_keys": "public_key"}


def _attacks(urls, table: str) -> list[str]:
    return [a.format(t=table, c=COLUMN[table], owner=make_url(urls["owner"]).username) for a in ATTACKS]


@pytest.mark.parametrize("kind", ["dashboard", "st-a"])
def test_no_program_login_can_get_around_the_append_only_rule(line_db, kind, tmp_path):
    # opening checks the schema (SELECT on alembic_version); the signer registers its key and signs the head
    signer = HeadPublisher.for_station(kind, tmp_path, tmp_path / "heads.jsonl")
    store = RecordStore(line_db[kind], signer=signer)
    try:
        stored = store.write_run(make_record(f"NTR{uuid.uuid4().hex[:7].upper()}", station="st-a"))
        assert signer.published == 1
        with store.engine.connect() as conn:
            assert privilege_problem(conn) is None
            assert conn.execute(sa.text("SELECT count(*) FROM runs WHERE run_id = :r"),
                                {"r": stored.run_id}).scalar_one() == 1
        assert store.verify().ok
    finally:
        store.close()
    for table in ("runs", "audit_events", "measurements", "dispositions", "fixture_models", "chain_heads",
                  "station_keys"):
        assert _refused(line_db[kind], _attacks(line_db, table)) == [], (kind, table)


def test_the_dashboard_role_does_its_work_and_a_station_sees_no_users(line_db):
    dash = RecordStore(line_db["dashboard"])
    try:
        dash.create_user("qe", "quality", "$argon2id$fake", actor="test")
        dash.set_user_role("qe", "technician", actor="test")
        token = dash.create_api_token("qe", "t", actor="test")
        dash.revoke_api_token(token, actor="test")
        dash.record_event("qe", "bay.reset", "bays", "st-a/bay-1")
        q = BatchQueue(dash)
        q.submit(["NTQ0000001"], user="qe")
        assert q.claim("st-a", "bay-1", 8, "c1") == ["NTQ0000001"]
        assert q.acknowledge("c1", True, station="st-a") == "applied"
        rec = make_record("NTQ0000001", station="st-a")
        dash.write_run(rec)
        q.finish("c1", "NTQ0000001", "PASS", str(rec.run_id))
        assert dash.verify().ok
    finally:
        dash.close()
    # the users' table (password hashes), tokens and the queue are not a station's business
    reads = ["SELECT * FROM users", "SELECT * FROM api_tokens", "SELECT * FROM batch_items",
             "INSERT INTO users VALUES ('x', 'admin', 'h', now(), NULL, NULL)"]
    assert _refused(line_db["st-b"], reads) == []
    # nor may the dashboard delete a user or a token (it disables and revokes)
    assert _refused(line_db["dashboard"], ["DELETE FROM users", "DELETE FROM api_tokens", "TRUNCATE batches"]) == []


def test_privileged_logins_are_named_and_a_station_refuses_them(line_db, tmp_path):
    for kind, words in (("superuser", "superuser"), ("owner", "owns the record tables")):
        engine = sa.create_engine(make_url(line_db[kind]).set(drivername="postgresql+psycopg"))
        try:
            with engine.connect() as conn:
                assert words in (privilege_problem(conn) or "")
        finally:
            engine.dispose()
        with pytest.raises(PrivilegedLogin, match="allow_privileged_db"):
            check_central(line_db[kind])
    # the control: as the old deployment's login (the superuser) the same attacks go through
    assert len(_refused(line_db["superuser"], _attacks(line_db, "runs")[:3])) == 3
    check_central(line_db["st-a"])  # its own role: fine
    check_central("postgresql://nobody@127.0.0.1:1/none")  # down: the station starts, the forwarder checks later
    fwd = ForwardingStore(f"sqlite:///{tmp_path / 'local.sqlite'}", line_db["superuser"], start=False,
                          central_check=refuse_privileged)
    try:
        fwd.write_run(make_record("NTF0000001", station="st-a"))
        with pytest.raises(PrivilegedLogin):
            fwd.forward_pending()
        assert fwd.pending_count == 1  # the run waits in the local store
    finally:
        fwd.close()


def test_station_serve_refuses_a_superuser_central_login_unless_told(line_db, tmp_path):
    from tests.service.helpers import station_toml

    cfg = station_toml(tmp_path, "st-a", {"bay-1": 1}, true_models=True, extra=f'central = "{line_db["superuser"]}"')
    r = subprocess.run([sys.executable, "-m", "station.cli", "serve", "--config", str(cfg)], cwd=ROOT,
                       capture_output=True, text=True, timeout=120, env=_psql_env())
    assert r.returncode == 1 and "is a superuser" in r.stderr and "allow_privileged_db" in r.stderr, r.stderr
    from station.recipes import compile_recipe
    from station.service.config import load_config
    from station.service.service import _open_writer

    allowed = load_config(cfg, {"station": {"allow_privileged_db": True}})
    writer = _open_writer(allowed, compile_recipe(allowed.station.recipe)[0])
    writer.close()


def test_a_program_role_cannot_migrate_and_says_who_can(line_db):
    from db.engine import SchemaError
    from tests.db.pg import temp_database

    with temp_database("records_unmigrated") as url:  # a database nobody has migrated yet
        as_dashboard = make_url(url).set(username=make_url(line_db["dashboard"]).username, password=None)
        with pytest.raises(SchemaError, match="station records migrate"):
            RecordStore(as_dashboard.render_as_string(hide_password=False))


def _serial() -> str:
    return f"NTS{uuid.uuid4().hex[:7].upper()}"


# a copy of an existing run under a new id, attempt and chain position, naming `{station}`: the raw INSERT a
# station's password allows, bypassing the code
_COPY_RUN = ("INSERT INTO runs (run_id, seq, prev_hash, row_hash, serial, product, attempt, station, bay, slot, "
             "operator, recipe_name, recipe_version, recipe_sha256, software_version, fixture_id, started_at, "
             "ended_at, outcome, stored_at) SELECT gen_random_uuid(), seq + 1000000, prev_hash, "
             "md5(random()::text) || md5(random()::text), serial, product, attempt + 1000, '{station}', bay, slot, "
             "operator, recipe_name, recipe_version, recipe_sha256, software_version, fixture_id, started_at, "
             "ended_at, outcome, stored_at FROM runs WHERE run_id = '{run}'")


def test_a_station_login_writes_only_its_own_stations_runs(line_db):
    """Issue 13: a station's database password could insert runs naming another station. Now the database ties
    the login to its station (migration 0006, bound by `station records grant` in deploy/migrate.sh)."""
    a, b = RecordStore(line_db["st-a"]), RecordStore(line_db["st-b"])
    try:
        mine = a.write_run(make_record(_serial(), station="st-a"))
        theirs = b.write_run(make_record(_serial(), station="st-b"))
        with pytest.raises(sa.exc.ProgrammingError, match="is station st-a: it may not write runs of station st-b"):
            a.write_run(make_record(_serial(), station="st-b"))
        assert a.verify().ok  # the refused run left nothing behind
    finally:
        a.close()
        b.close()
    meas = ("INSERT INTO measurements (run_id, idx, name, value, unit, outcome) "
            "VALUES ('{run}', 999, 'x', 1, 'deg', 'PASS')")
    shadow = ("CREATE TEMP TABLE station_logins (role_name text, station text); "
              "CREATE TEMP TABLE runs (run_id uuid, station text); SET search_path = pg_temp, public; ")
    attacks = [_COPY_RUN.format(station="st-b", run=mine.run_id),  # a run naming another station
               meas.format(run=theirs.run_id),  # values for another station's run
               shadow + _COPY_RUN.format(station="st-b", run=mine.run_id).replace(" runs ", " public.runs "),
               shadow + meas.format(run=theirs.run_id).replace("INTO measurements", "INTO public.measurements")]
    assert _refused(line_db["st-a"], attacks) == []
    # the controls: its own station's rows go through the same raw INSERTs; the dashboard writes for any station
    assert len(_refused(line_db["st-a"], [_COPY_RUN.format(station="st-a", run=mine.run_id),
                                           meas.format(run=mine.run_id)])) == 2
    assert len(_refused(line_db["dashboard"], [_COPY_RUN.format(station="st-b", run=mine.run_id)])) == 1
