"""Bulk loading of runs that are already complete (imports of historical records, the benchmark).

The chain is computed during the load with the store's own canonical form (db.chain), so the result verifies
exactly like runs written one by one. Nothing else may write to the database during a bulk load: the
loader reads the chain tail once and then appends after it.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from datetime import datetime

import sqlalchemy as sa
from sqlalchemy.engine import Connection

from db import chain
from db.schema import measurements, parameters, runs, units

UNIT_COLS = ["serial", "product", "first_seen"]
RUN_COLS = [c.name for c in runs.columns]
M_COLS = [c.name for c in measurements.columns]
P_COLS = [c.name for c in parameters.columns]

Chunk = tuple[list[dict], list[dict], list[dict], list[dict]]  # units, runs, measurements, parameters


def chain_chunks(
    items: Iterable[tuple[dict, list, list, dict | None]], first_seq: int, prev: str, size: int
) -> Iterator[Chunk]:
    """items: (run row, measurement rows, parameter rows, new unit row or None), in chain order."""
    seq = first_seq
    u, r, m, p = [], [], [], []
    for run, meas, pars, unit in items:
        if unit is not None:
            u.append(unit)
        h = chain.row_hash("runs", seq, prev, chain.run_content(run, meas, pars))
        run.update(seq=seq, prev_hash=prev, row_hash=h)
        r.append(run)
        m += meas
        p += pars
        seq, prev = seq + 1, h
        if len(r) == size:
            yield u, r, m, p
            u, r, m, p = [], [], [], []
    if r:
        yield u, r, m, p


_ESC = str.maketrans({"\\": "\\\\", "\t": "\\t", "\n": "\\n", "\r": "\\r"})


def _field(v) -> str:
    if v is None:
        return "\\N"
    if isinstance(v, str):
        return v.translate(_ESC)
    if isinstance(v, datetime):
        return v.isoformat()
    return repr(v) if isinstance(v, float) else str(v)


def copy_text(cols: list[str], rows: list[dict]) -> str:
    """Rows in PostgreSQL COPY text format (tab-separated, \\N for NULL, backslash escapes)."""
    return "".join("\t".join([_field(r[c]) for c in cols]) + "\n" for r in rows)


def copy_blobs(chunk: Chunk) -> list[tuple[str, list[str], str]]:
    """A chunk as (table, columns, COPY text), in foreign-key order; cheap to send between processes."""
    u, r, m, p = chunk
    return [
        ("units", UNIT_COLS, copy_text(UNIT_COLS, u)),
        ("runs", RUN_COLS, copy_text(RUN_COLS, r)),
        ("measurements", M_COLS, copy_text(M_COLS, m)),
        ("parameters", P_COLS, copy_text(P_COLS, p)),
    ]


def copy_into(raw_conn, blobs: list[tuple[str, list[str], str]]) -> None:
    """COPY one chunk and commit it (psycopg 3 DB-API connection)."""
    with raw_conn.cursor() as cur:
        for table, cols, text in blobs:
            with cur.copy(f"COPY {table} ({', '.join(cols)}) FROM STDIN") as cp:
                cp.write(text)
    raw_conn.commit()  # one transaction per chunk: an interrupted load leaves a valid chain prefix


def insert_chunk(conn: Connection, chunk: Chunk) -> None:
    """Multi-row INSERTs of one chunk (SQLite, or PostgreSQL without COPY), in the caller's transaction."""
    for table, rows in zip((units, runs, measurements, parameters), chunk, strict=True):
        if rows:
            conn.execute(table.insert(), rows)


def orphans(conn: Connection) -> dict[str, int]:
    """References a load with the per-row FK checks switched off must still satisfy, checked in one pass."""
    checks = [
        ("runs", "serial", "units", "serial"),
        ("measurements", "run_id", "runs", "run_id"),
        ("parameters", "run_id", "runs", "run_id"),
    ]
    out = {}
    for child, col, parent, pcol in checks:
        q = (
            f"SELECT count(*) FROM {child} c "
            f"WHERE NOT EXISTS (SELECT 1 FROM {parent} p WHERE p.{pcol} = c.{col})"
        )
        out[child] = conn.execute(sa.text(q)).scalar_one()  # count(*) always yields one row
    return out
