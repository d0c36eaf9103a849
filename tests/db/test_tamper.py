"""Tamper evidence: triggers refuse raw UPDATE/DELETE; without them, verify names the first bad row."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import sqlalchemy as sa
from sqlalchemy.exc import DBAPIError

from db import chain
from db.schema import RECORD_TABLES, runs
from db.signing import HeadPublisher
from db.store import RecordStore
from tests.db.helpers import make_record

ANY_COLUMN = {
    "units": "product",
    "runs": "outcome",
    "measurements": "unit",
    "parameters": "unit",
    "audit_events": "actor",
    "dispositions": "actor",
    "fixture_models": "made_by",
    "fixture_checks": "made_by",
    "station_keys": "station",
    "chain_heads": "station",
}


@pytest.fixture
def filled(store):
    """seq 1-5 runs, 6 user.create, 7 disposition, 8 run."""
    ids = [
        store.write_run(make_record(f"NTA00000{i}", "FAIL" if i == 2 else "PASS", i)).run_id for i in range(5)
    ]
    store.create_user("qe", "quality", "h", actor="admin")
    store.add_disposition(ids[2], "override", "qe", "retested offline", new_outcome="PASS")
    ids.append(store.write_run(make_record("NTA000009", "PASS", 20)).run_id)
    assert store.verify().ok and store.chain_head().seq == 8
    return store, ids


def raw(store: RecordStore, *sql: str) -> None:
    with store.engine.begin() as conn:
        for s in sql:
            conn.execute(sa.text(s))


def drop_triggers(store: RecordStore) -> None:
    for t in RECORD_TABLES:
        if store.dialect == "sqlite":
            raw(store, f"DROP TRIGGER {t}_no_update", f"DROP TRIGGER {t}_no_delete")
        else:
            raw(store, f"DROP TRIGGER {t}_append_only ON {t}", f"DROP TRIGGER {t}_no_truncate ON {t}")


def test_triggers_refuse_raw_update_and_delete_on_every_record_table(filled, tmp_path):
    store, _ = filled
    store.add_fixture_model("FX-0007", {"level_x_deg": 0.1}, "tech.tom")  # so the fixture tables have rows
    store.add_fixture_check("FX-0007", 1, True, {"level_x_deg": 0.001}, "tech.tom")
    HeadPublisher.for_station("ST-01", tmp_path / "var").publish(store.write_engine, "local")  # keys, heads
    for table in RECORD_TABLES:
        col = ANY_COLUMN[table]
        for sql in (f"UPDATE {table} SET {col} = {col}", f"DELETE FROM {table}"):
            with pytest.raises(DBAPIError, match="append-only"):
                raw(store, sql)
        if store.dialect == "postgresql":
            with pytest.raises(DBAPIError, match="append-only"):
                raw(store, f"TRUNCATE {table} CASCADE")
    assert store.verify().ok


def problem(store, expect_head=None):
    res = store.verify(expect_head)
    assert not res.ok
    return res.problem


def test_verify_finds_an_edited_run(filled):
    store, ids = filled
    drop_triggers(store)
    raw(store, "UPDATE runs SET outcome = 'PASS' WHERE seq = 3")
    p = problem(store)
    assert (p.kind, p.table, p.seq, p.row_id) == ("altered", "runs", 3, str(ids[2]))


def test_verify_finds_an_edited_measurement_in_its_run(filled):
    store, ids = filled
    drop_triggers(store)
    with store.engine.begin() as conn:
        seq2 = conn.execute(sa.select(runs.c.run_id).where(runs.c.seq == 2)).scalar()
        conn.execute(
            sa.text("UPDATE measurements SET value = 0.0 WHERE idx = 0 AND run_id = :r"),
            {"r": seq2.hex if store.dialect == "sqlite" else seq2},
        )
    p = problem(store)
    assert (p.kind, p.table, p.seq, p.row_id) == ("altered", "runs", 2, str(ids[1]))


def test_verify_finds_a_deleted_run(filled):
    store, ids = filled
    drop_triggers(store)
    for t in ("measurements", "parameters"):
        raw(store, f"DELETE FROM {t} WHERE run_id IN (SELECT run_id FROM runs WHERE seq = 4)")
    raw(store, "DELETE FROM runs WHERE seq = 4")
    p = problem(store)
    assert (p.kind, p.seq) == ("missing", 4) and str(ids[4]) in p.detail


def test_verify_finds_a_deleted_audit_event(filled):
    store, _ = filled
    drop_triggers(store)
    raw(store, "DELETE FROM dispositions", "DELETE FROM audit_events WHERE seq = 7")
    assert (problem(store).kind, problem(store).seq) == ("missing", 7)


def test_verify_finds_reordered_runs(filled):
    store, ids = filled
    drop_triggers(store)
    raw(
        store,
        "UPDATE runs SET seq = -1 WHERE seq = 2",
        "UPDATE runs SET seq = 2 WHERE seq = 3",
        "UPDATE runs SET seq = 3 WHERE seq = -1",
    )
    p = problem(store)
    assert (p.kind, p.table, p.seq, p.row_id) == ("reordered", "runs", 2, str(ids[2]))


def test_verify_finds_an_edit_that_was_rehashed(filled):
    store, ids = filled
    drop_triggers(store)
    with store.engine.begin() as conn:
        r = conn.execute(sa.select(runs).where(runs.c.seq == 2)).mappings().one()
        content = chain.run_content({**r, "operator": "op.mallory"}, *_children(store, conn, r["run_id"]))
        h = chain.row_hash("runs", 2, r["prev_hash"], content)
        conn.execute(runs.update().where(runs.c.seq == 2).values(operator="op.mallory", row_hash=h))
    p = problem(store)
    assert (p.kind, p.table, p.seq, p.row_id) == ("altered", "runs", 2, str(ids[1]))


def test_exported_head_catches_truncation_and_a_rewritten_chain(filled):
    store, _ = filled
    head = f"{store.chain_head().seq}:{store.chain_head().row_hash}"
    assert store.verify(head).ok
    drop_triggers(store)
    for t in ("measurements", "parameters"):
        raw(store, f"DELETE FROM {t} WHERE run_id IN (SELECT run_id FROM runs WHERE seq = 8)")
    raw(store, "DELETE FROM runs WHERE seq = 8")
    assert problem(store).table == "units"  # its unit is left without a run ...
    raw(store, "DELETE FROM units WHERE serial = 'NTA000009'")
    assert store.verify().ok  # ... and with it gone too, a removed tail is invisible from inside the database ...
    p = problem(store, head)  # ... but not against the head kept outside it
    assert (p.kind, p.seq) == ("missing", 8)


def test_verify_finds_an_edited_disposition(filled):
    store, _ = filled
    drop_triggers(store)
    raw(store, "UPDATE dispositions SET justification = 'because'")
    p = problem(store)
    assert (p.kind, p.table) == ("altered", "dispositions")


def test_verify_finds_a_deleted_disposition(filled):
    store, _ = filled
    drop_triggers(store)
    raw(store, "DELETE FROM dispositions")  # the override is gone; its audit event (seq 7) is not
    p = problem(store)
    assert (p.kind, p.table, p.seq) == ("missing", "dispositions", 7)
    assert "disposition.override" in p.detail


def test_cli_verify_exit_code_head_file_and_message(filled, tmp_path):
    store, ids = filled
    url = store.url.render_as_string(hide_password=False)
    head_file = tmp_path / "head.json"
    ok = _cli("--db", url, "verify", "--head-out", str(head_file))
    assert ok.returncode == 0, ok.stderr
    assert json.loads(head_file.read_text())["head"].startswith("8:")
    drop_triggers(store)
    raw(store, "UPDATE runs SET failure_message = 'x' WHERE seq = 5")
    bad = _cli("--db", url, "verify", "--expect-head", str(head_file))
    assert bad.returncode == 1
    assert f"ALTERED: runs seq 5 ({ids[4]})" in bad.stdout


def _children(store, conn, run_id):
    from db.schema import measurements, parameters

    return [
        conn.execute(sa.select(t).where(t.c.run_id == run_id).order_by(t.c.idx)).mappings().all()
        for t in (measurements, parameters)
    ]


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "station.cli", "records", *args], capture_output=True, text=True, timeout=60
    )
