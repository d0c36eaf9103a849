"""Signed chain heads (db/signing.py, db/heads.py): a rewrite re-hashed to the end, made without the station's
key, fails verify; over SQLite and PostgreSQL (the `db_url` fixture)."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import time
import uuid

import pytest
import sqlalchemy as sa

from db import chain
from db.forward import ForwardingStore
from db.schema import chain_heads, metadata, runs, station_keys
from db.signing import KEY_FILE, HeadPublisher, StationKey, register_key
from db.store import RecordStore
from db.verify import _chain_rows
from tests.db.helpers import make_record
from tests.db.test_tamper import drop_triggers, raw


@pytest.fixture
def signed(db_url, tmp_path):
    """A station's store that signs its heads; 5 runs (seq 3 FAILed), a user, an override of seq 3's run."""
    pub = HeadPublisher.for_station("ST-01", tmp_path / "var", tmp_path / "var.heads.jsonl")
    store = RecordStore(db_url, signer=pub)
    ids = [store.write_run(make_record(f"NTA00000{i}", "FAIL" if i == 2 else "PASS", i)).run_id for i in range(5)]
    store.create_user("qe", "quality", "h", actor="admin")
    store.add_disposition(ids[2], "override", "qe", "retested offline", new_outcome="PASS")
    yield store, pub, ids
    store.close()


def seq_of(store, run_id) -> int:
    with store.engine.connect() as conn:
        return conn.execute(sa.select(runs.c.seq).where(runs.c.run_id == run_id)).scalar_one()


def rewrite(store, run_id, **values) -> None:
    """What an owner or superuser can do: edit a run and re-hash it and every row after it, consistently."""
    drop_triggers(store)
    first = seq_of(store, run_id)
    with store.engine.begin() as conn:
        conn.execute(runs.update().where(runs.c.run_id == run_id).values(**values))
        prev = _chain_rows(conn, first, first + 1)[0][3]
        for seq, table, _, _, _, content in _chain_rows(conn, first, 10**9):
            h = chain.row_hash(table, seq, prev, content)
            t = metadata.tables[table]
            conn.execute(t.update().where(t.c.seq == seq).values(prev_hash=prev, row_hash=h))
            prev = h


def test_the_key_is_made_once_private_and_refused_when_others_may_read_it(tmp_path):
    a = StationKey.load_or_create("ST-01", tmp_path)
    path = tmp_path / KEY_FILE
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert StationKey.load_or_create("ST-01", tmp_path).public_key == a.public_key  # kept, not remade
    os.chmod(path, 0o640)
    with pytest.raises(PermissionError, match="chmod 600"):
        StationKey.load_or_create("ST-01", tmp_path)


def test_each_stored_run_publishes_a_signed_head_to_the_head_log_and_the_file(signed, tmp_path):
    store, pub, ids = signed
    with store.engine.connect() as conn:
        heads = conn.execute(sa.select(chain_heads).order_by(chain_heads.c.seq)).mappings().all()
        keys = conn.execute(sa.select(station_keys)).mappings().all()
    assert [h["seq"] for h in heads] == [seq_of(store, r) for r in ids]  # one head per run, at its seq
    assert {(h["station"], h["chain"], h["public_key"]) for h in heads} == {("ST-01", "local", pub.key.public_key)}
    assert [(k["station"], k["public_key"]) for k in keys] == [("ST-01", pub.key.public_key)]
    lines = [json.loads(x) for x in (tmp_path / "var.heads.jsonl").read_text().splitlines()]
    assert [x["seq"] for x in lines] == [h["seq"] for h in heads]
    res = store.verify(heads_file=tmp_path / "var.heads.jsonl")
    assert res.ok, res.problem
    assert res.signed_heads == 10


def test_a_rewrite_rehashed_to_the_end_is_found_by_the_signed_heads(signed):
    store, _, ids = signed
    rewrite(store, ids[2], outcome="PASS", failure_code=None, failure_message=None)
    res = store.verify()  # no head handed to it
    # the hashes themselves are consistent again: only a signed head can tell
    assert (res.problem.kind, res.problem.table) == ("altered", "chain_heads"), res.problem
    assert res.problem.seq == seq_of(store, ids[2]) and "rewritten" in res.problem.detail


def test_with_the_head_log_replaced_under_a_key_of_its_own_the_file_still_finds_it(signed, tmp_path):
    store, _, ids = signed
    rewrite(store, ids[2], outcome="PASS", failure_code=None, failure_message=None)
    raw(store, "DELETE FROM chain_heads")
    mallory = HeadPublisher(StationKey.load_or_create("ST-01", tmp_path / "mallory"), None)
    mallory.publish(store.write_engine, "local")  # registers its own key for ST-01 and signs the new tail
    assert store.verify().ok  # from inside the database alone a full rewrite plus a new key passes ...
    p = store.verify(heads_file=tmp_path / "var.heads.jsonl").problem  # ... the file outside it does not
    assert (p.kind, p.table) == ("altered", "chain_heads") and "var.heads.jsonl line" in p.detail


def test_a_head_signed_by_an_unregistered_key_or_edited_is_forged(signed, tmp_path):
    store, _, ids = signed
    other = StationKey.load_or_create("ST-01", tmp_path / "other")
    seq, h = store.chain_head().seq, store.chain_head().row_hash
    at = store.clock()
    with store.engine.begin() as conn:
        conn.execute(chain_heads.insert().values(
            head_id=uuid.uuid4(), station="ST-01", chain="local", seq=seq, row_hash=h, at=at,
            public_key=other.public_key, signature=other.sign("local", seq, h, at)))
    p = store.verify().problem
    assert (p.kind, p.table) == ("forged", "chain_heads") and "not registered" in p.detail
    drop_triggers(store)
    raw(store, f"DELETE FROM chain_heads WHERE public_key = '{other.public_key}'")
    assert store.verify().ok
    first = seq_of(store, ids[0])
    raw(store, f"UPDATE chain_heads SET seq = {seq}, row_hash = '{h}' WHERE seq = {first}")  # moved, not re-signed
    p = store.verify().problem
    assert (p.kind, p.table) == ("forged", "chain_heads") and "signature" in p.detail


def test_a_deleted_key_registration_or_its_event_is_found(signed):
    store, _, _ = signed
    drop_triggers(store)
    raw(store, "DELETE FROM station_keys")
    p = store.verify().problem
    assert (p.kind, p.table) == ("missing", "station_keys") and "station.key event" in p.detail


def test_an_edited_heads_file_is_refused(signed, tmp_path):
    store, _, _ = signed
    f = tmp_path / "var.heads.jsonl"
    f.write_text(f.read_text() + "{not json\n")
    p = store.verify(heads_file=f).problem
    assert p.kind == "altered" and "line 6" in p.detail


def test_a_forwarding_station_signs_central_heads_at_every_run_and_on_demand(db_url, tmp_path):
    pub = HeadPublisher.for_station("ST-01", tmp_path / "station", tmp_path / "heads.jsonl")
    fwd = ForwardingStore(f"sqlite:///{tmp_path / 'station' / 'records.sqlite'}", db_url, signer=pub,
                          retry_interval=0.05)
    try:
        stored = [fwd.write_run(make_record(f"NTA00001{i}", "PASS", i)) for i in range(2)]
        assert fwd.flush(30)
        fwd.publish_heads()  # the hourly one: local now, central from the forwarding thread
        central = RecordStore(db_url)
        try:
            for _ in range(600):
                with central.engine.connect() as conn:
                    n = conn.execute(sa.select(sa.func.count()).select_from(chain_heads)).scalar()
                if n == 3:
                    break
                time.sleep(0.05)
            with central.engine.connect() as conn:
                rows = conn.execute(sa.select(chain_heads.c.chain, chain_heads.c.seq)).all()
            assert n == 3 and {c for c, _ in rows} == {"central"}
            lines = [json.loads(x) for x in (tmp_path / "heads.jsonl").read_text().splitlines()]
            assert sorted(x["chain"] for x in lines) == ["central"] * 3 + ["local"] * 3
            assert central.verify(heads_file=tmp_path / "heads.jsonl", chain_name="central").signed_heads == 6
            assert fwd.local.verify(heads_file=tmp_path / "heads.jsonl").signed_heads == 6
            rewrite(central, stored[0].run_id, operator="op.mallory")
            p = central.verify(heads_file=tmp_path / "heads.jsonl", chain_name="central").problem
            assert (p.kind, p.table) == ("altered", "chain_heads")
        finally:
            central.close()
    finally:
        fwd.close()


def test_cli_verify_finds_the_heads_file_beside_the_data_dir_by_itself(tmp_path):
    data = tmp_path / "var"
    store = RecordStore(f"sqlite:///{data / 'records.sqlite'}", signer=HeadPublisher.for_station("ST-01", data))
    ids = [store.write_run(make_record(f"NTA00002{i}", "PASS", i)).run_id for i in range(3)]
    ok = _cli("--data-dir", str(data), "verify")
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert "6 signed head(s)" in ok.stdout and f"{tmp_path / 'var.heads.jsonl'}: 3 heads" in ok.stdout
    rewrite(store, ids[0], operator="op.mallory")
    raw(store, "DELETE FROM chain_heads")  # even with the head log emptied (rewrite dropped the triggers)
    bad = _cli("--data-dir", str(data), "verify")
    assert bad.returncode == 1 and "ALTERED: chain_heads" in bad.stdout and "var.heads.jsonl line" in bad.stdout
    store.close()


def _cli(*args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("STATION_DB", "STATION_DATA_DIR", "STATION_HEADS_FILE")}
    return subprocess.run([sys.executable, "-m", "station.cli", "records", *args], capture_output=True, text=True,
                          timeout=60, env=env)


def test_registering_the_same_key_twice_adds_nothing(signed):
    store, pub, _ = signed
    with store.write_engine.begin() as conn:
        assert register_key(conn, pub.key, store.clock()) is False
