"""Appending to the chain inside an open transaction: lock, read the tail, hash, insert."""

from __future__ import annotations

import uuid
from datetime import datetime
from typing import Any

import sqlalchemy as sa
from sqlalchemy.engine import Connection

from db import chain
from db.engine import PG_CHAIN_LOCK
from db.models import RunRecord
from db.schema import audit_events, fixture_checks, fixture_models, measurements, parameters, runs, units

# Every table whose rows share the one chain sequence.
CHAIN_TABLES = (runs, audit_events, fixture_models, fixture_checks)


def lock_chain(conn: Connection) -> None:
    """Serialise appenders. SQLite holds the write lock (BEGIN IMMEDIATE); PostgreSQL needs a lock that
    every writer of the central database takes, or two stations could both append after the same tail."""
    if conn.dialect.name == "postgresql":
        conn.execute(sa.text("SELECT pg_advisory_xact_lock(:k)"), {"k": PG_CHAIN_LOCK})


def chain_tail(conn: Connection) -> tuple[int, str]:
    best = (0, chain.GENESIS)
    for table in CHAIN_TABLES:
        row = conn.execute(
            sa.select(table.c.seq, table.c.row_hash).order_by(table.c.seq.desc()).limit(1)
        ).first()
        if row is not None and row.seq > best[0]:
            best = (row.seq, row.row_hash)
    return best


def next_attempt(conn: Connection, serial: str) -> int:
    n = conn.execute(sa.select(sa.func.max(runs.c.attempt)).where(runs.c.serial == serial)).scalar()
    return int(n or 0) + 1


def run_rows(record: RunRecord, attempt: int, stored_at: datetime) -> tuple[dict, list[dict], list[dict]]:
    """The rows a record becomes (without chain columns); shared with the bulk loader of the benchmark."""
    run = record.model_dump(exclude={"measurements", "parameters"})
    run.update(attempt=attempt, stored_at=stored_at)
    meas = [{"run_id": record.run_id, "idx": i, **m.model_dump()} for i, m in enumerate(record.measurements)]
    pars = [{"run_id": record.run_id, "idx": i, **p.model_dump()} for i, p in enumerate(record.parameters)]
    return run, meas, pars


def insert_run(conn: Connection, record: RunRecord, stored_at: datetime) -> tuple[int, int, str]:
    """Insert a new run (caller holds the chain lock, run_id is new): attempt, seq, hash."""
    if conn.execute(sa.select(units.c.serial).where(units.c.serial == record.serial)).first() is None:
        conn.execute(
            units.insert().values(serial=record.serial, product=record.product, first_seen=record.started_at)
        )
    attempt = record.attempt or next_attempt(conn, record.serial)
    if record.attempt is not None:  # an attempt number we assign ourselves (max + 1) cannot be taken
        taken = conn.execute(
            sa.select(runs.c.run_id).where(runs.c.serial == record.serial, runs.c.attempt == attempt)
        ).first()
        if taken is not None:
            raise ValueError(f"attempt {attempt} of {record.serial} is already stored (run {taken.run_id})")
    seq, prev = chain_tail(conn)
    seq += 1
    run, meas, pars = run_rows(record, attempt, stored_at)
    h = chain.row_hash("runs", seq, prev, chain.run_content(run, meas, pars))
    conn.execute(runs.insert().values(**run, seq=seq, prev_hash=prev, row_hash=h))
    if meas:
        conn.execute(measurements.insert(), meas)
    if pars:
        conn.execute(parameters.insert(), pars)
    return attempt, seq, h


def append_audit(
    conn: Connection,
    at: datetime,
    actor: str,
    action: str,
    target_table: str,
    target_id: str,
    before: Any = None,
    after: Any = None,
) -> tuple[uuid.UUID, int, str]:
    """Append one audit event to the chain; `before`/`after` are stored as canonical JSON text."""
    lock_chain(conn)
    seq, prev = chain_tail(conn)
    seq += 1
    event_id = uuid.uuid4()
    event = {
        "event_id": event_id,
        "at": at,
        "actor": actor,
        "action": action,
        "target_table": target_table,
        "target_id": str(target_id),
        "before": None if before is None else chain.canonical_json(before),
        "after": None if after is None else chain.canonical_json(after),
    }
    h = chain.row_hash("audit_events", seq, prev, chain.audit_content(event))
    conn.execute(audit_events.insert().values(**event, seq=seq, prev_hash=prev, row_hash=h))
    return event_id, seq, h


def append_row(conn: Connection, table: sa.Table, row: dict, content_of) -> tuple[int, str]:
    """Append one fixture row (model or check) to the chain: lock, tail, hash, insert."""
    lock_chain(conn)
    seq, prev = chain_tail(conn)
    seq += 1
    h = chain.row_hash(table.name, seq, prev, content_of(row))
    conn.execute(table.insert().values(**row, seq=seq, prev_hash=prev, row_hash=h))
    return seq, h
