"""Exports: JSON (the complete record of every matching run) and CSV (one row per run, values as columns).

Both stream run by run, so exporting a year of a line does not need it in memory.
"""

from __future__ import annotations

import csv
import json
from typing import TextIO

import sqlalchemy as sa
from sqlalchemy.engine import Connection

from db import chain
from db.models import utcnow
from db.queries import RunFilter, complete_record
from db.schema import measurements, parameters, runs
from station.recipes.words import explain

# failure_reason and failure_action: the failure code in plain words (station.recipes.words), numbers filled in
CSV_RUN_COLUMNS = [*chain.RUN_FIELDS, *chain.RUN_OPTIONAL_FIELDS, "seq", "row_hash", "effective_outcome",
                   "failure_reason", "failure_action"]


def _with_words(rec: dict) -> dict:
    """The record plus failure_reason/failure_action (None for a run without a failure code). Outside the
    hashed fields: the words may be improved later without touching the chain."""
    p = explain(rec.get("failure_code"), rec.get("measurements") or ())
    rec["failure_reason"], rec["failure_action"] = (p.reason, p.action) if p else (None, None)
    return rec


def _rows(conn: Connection, f: RunFilter, page: int = 500):
    """Runs in (started_at, seq) order, a page at a time (keyset paging: no open cursor while the caller runs
    its own queries on the same connection, and constant memory)."""
    last = None
    while True:
        q = sa.select(runs).where(*f.clauses())
        if last is not None:
            a, s = last
            q = q.where(sa.or_(runs.c.started_at > a, sa.and_(runs.c.started_at == a, runs.c.seq > s)))
        rows = conn.execute(q.order_by(runs.c.started_at, runs.c.seq).limit(page)).mappings().all()
        yield from rows
        if len(rows) < page:
            return
        last = (rows[-1]["started_at"], rows[-1]["seq"])


def _filters_json(f: RunFilter) -> dict:
    return {k: (v.isoformat() if hasattr(v, "isoformat") else v) for k, v in vars(f).items() if v is not None}


def export_json(conn: Connection, f: RunFilter, out: TextIO, head: dict | None = None, with_audit: bool = True) -> int:
    """Write {"exported_at", "filters", "chain_head", "runs": [complete records]}; returns the run count.
    `with_audit=False` leaves out each run's audit events (for readers without `audit.read`)."""
    preamble = {"exported_at": chain.ts(utcnow()), "filters": _filters_json(f), "chain_head": head}
    out.write(json.dumps(preamble)[:-1] + ', "runs": [')
    n = 0
    for r in _rows(conn, f):
        out.write(",\n" if n else "\n")
        rec = _with_words(complete_record(conn, r))
        if not with_audit:
            rec.pop("audit", None)
        out.write(json.dumps(rec, sort_keys=True))
        n += 1
    out.write("\n]}\n")
    return n


def _names(conn: Connection, table: sa.Table, f: RunFilter, with_source: bool) -> list[str]:
    cols = [table.c.name] + ([table.c.source] if with_source else [])
    q = sa.select(*cols).join(runs, runs.c.run_id == table.c.run_id).where(*f.clauses()).distinct()
    names = {(f"{r.source}:{r.name}" if with_source else r.name) for r in conn.execute(q)}
    return sorted(names)


def export_csv(conn: Connection, f: RunFilter, out: TextIO) -> int:
    """One row per run: the run's fields, then `m:<name>` measurements, `p:<source>:<name>` parameters."""
    m_names = _names(conn, measurements, f, with_source=False)
    p_names = _names(conn, parameters, f, with_source=True)
    header = CSV_RUN_COLUMNS + [f"m:{n}" for n in m_names] + [f"p:{n}" for n in p_names]
    w = csv.DictWriter(out, fieldnames=header, extrasaction="ignore")
    w.writeheader()
    n = 0
    for r in _rows(conn, f):
        rec = _with_words(complete_record(conn, r))
        row = {k: rec.get(k) for k in CSV_RUN_COLUMNS if k in rec}
        row.update(seq=rec["chain"]["seq"], row_hash=rec["chain"]["row_hash"])
        row.update({f"m:{m['name']}": m["value"] for m in rec["measurements"]})
        row.update({f"p:{p['source']}:{p['name']}": p["value"] for p in rec["parameters"]})
        w.writerow(row)
        n += 1
    return n
