"""Writing runs: attempts, idempotency, validation, round trip of every field."""

from __future__ import annotations

import uuid
from datetime import datetime

import pytest
import sqlalchemy as sa
from pydantic import ValidationError

from db.policy import Policy, SerialNumberError
from db.queries import load_record, runs_by_serial
from db.schema import units
from db.store import RecordStore
from tests.db.helpers import make_record


def test_attempts_are_assigned_in_the_store_and_every_attempt_is_kept(store):
    a = store.write_run(make_record("NTA000001", "FAIL", 0))
    b = store.write_run(make_record("NTA000001", "FAIL", 5))
    c = store.write_run(make_record("NTA000001", "PASS", 9))
    other = store.write_run(make_record("NTA000002", "PASS", 10))
    assert [a.attempt, b.attempt, c.attempt, other.attempt] == [1, 2, 3, 1]
    assert [a.seq, b.seq, c.seq, other.seq] == [1, 2, 3, 4]
    with store.engine.connect() as conn:
        runs = runs_by_serial(conn, "NTA000001")
        first_seen = conn.execute(sa.select(units.c.first_seen).where(units.c.serial == "NTA000001")).scalar()
    assert [r["outcome"] for r in runs] == ["FAIL", "FAIL", "PASS"]
    assert first_seen == make_record(minute=0).started_at


def test_write_is_idempotent_by_run_id(store):
    rec = make_record()
    first = store.write_run(rec)
    again = store.write_run(rec)
    assert again.duplicate and (again.seq, again.attempt, again.row_hash) == (first.seq, 1, first.row_hash)
    assert store.chain_head().seq == 1


def test_record_round_trips_exactly(store):
    rec = make_record("NTA000777", "FAIL", 3, bias=0.0123456789012345)
    store.write_run(rec)
    with store.engine.connect() as conn:
        back = load_record(conn, rec.run_id)
    assert back == rec.model_copy(update={"attempt": 1})
    assert back.started_at.tzinfo is not None and back.started_at.utcoffset().total_seconds() == 0


def test_explicit_attempt_that_is_taken_is_refused(store):
    store.write_run(make_record(attempt=1))
    with pytest.raises(ValueError, match="already stored"):
        store.write_run(make_record(attempt=1))


def test_serial_number_validated_against_configured_pattern(db_url):
    s = RecordStore(db_url, policy=Policy(serial_pattern=r"NTA\d{6}"))
    try:
        with pytest.raises(
            SerialNumberError, match=r"'nta-1' does not match the configured pattern /NTA\\d\{6\}/"
        ):
            s.write_run(make_record("nta-1"))
        assert s.write_run(make_record("NTA123456")).attempt == 1
        assert s.chain_head().seq == 1
    finally:
        s.close()


def test_model_refuses_naive_times_non_finite_values_and_over_long_fields(store):
    with pytest.raises(ValidationError, match="timezone-aware"):
        make_record(started_at=datetime(2025, 1, 1))
    with pytest.raises(ValidationError, match="finite"):
        make_record(measurements=[{"name": "x", "value": float("nan"), "outcome": "FAIL"}])
    with pytest.raises(ValidationError):
        make_record(station="S" * 65)
    with pytest.raises(ValidationError):
        make_record(outcome="MAYBE")
    with pytest.raises(ValidationError, match="NUL"):
        make_record(failure_message="bad\x00byte")


def test_record_is_json_friendly():
    rec = make_record()
    assert type(rec).model_validate_json(rec.model_dump_json()) == rec


def test_unknown_run_disposition_is_refused(store, quality_user):
    with pytest.raises(KeyError):
        store.add_disposition(uuid.uuid4(), "scrap", quality_user, "dropped on the floor")


def test_a_long_reader_does_not_block_the_writer(store):
    store.write_run(make_record("NTA000001"))
    with store.engine.connect() as reader:
        before = reader.execute(sa.text("SELECT count(*) FROM runs")).scalar()  # read transaction stays open
        store.write_run(make_record("NTA000002"))  # would wait (then fail) if the reader held the write lock
        if store.dialect == "sqlite":  # WAL: the reader keeps its snapshot
            assert reader.execute(sa.text("SELECT count(*) FROM runs")).scalar() == before
    assert store.chain_head().seq == 2
