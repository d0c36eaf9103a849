"""Read-side queries: runs by serial and by filter, complete records, yields, failure Pareto (statistics:
db.stats).

All take an open Connection (`store.engine.connect()`), so the dashboard can use them in its own transactions.
"""

from __future__ import annotations

import json
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime
from types import SimpleNamespace
from typing import Any

import sqlalchemy as sa
from sqlalchemy.engine import Connection

from db import chain
from db.models import RunRecord
from db.schema import audit_events, dispositions, measurements, parameters, runs
from db.status import effective_outcomes


@dataclass(frozen=True)
class RunFilter:
    serial: str | None = None
    since: datetime | None = None  # started_at >= since
    until: datetime | None = None  # started_at < until
    station: str | None = None
    recipe: str | None = None
    outcome: str | None = None  # the run's recorded outcome

    def clauses(self, t: sa.FromClause = runs) -> list[sa.ColumnElement[bool]]:
        """Conditions on `t`: `runs` or an alias of it."""
        c: list[sa.ColumnElement[bool]] = []
        for col, val in (
            ("serial", self.serial),
            ("station", self.station),
            ("recipe_name", self.recipe),
            ("outcome", self.outcome),
        ):
            if val is not None:
                c.append(t.c[col] == val)
        if self.since is not None:
            c.append(t.c.started_at >= self.since)
        if self.until is not None:
            c.append(t.c.started_at < self.until)
        return c


def window_join(conn: Connection, table: sa.Table, cols: tuple[str, ...], *where) -> tuple[sa.FromClause, Any]:
    """`runs` joined to their rows of a values table (measurements, parameters) that meet `where` (conditions
    on the table's columns): (FROM clause, the columns `cols` of the values table), for a query that restricts
    `runs` by a RunFilter.

    On PostgreSQL the values are a LATERAL subquery with OFFSET 0, which the planner cannot flatten: a nested
    loop of one index-only probe of ix_*_run_values per run of the window. Left to itself, the planner costs
    those probes as random heap reads (run_ids are random UUIDs) and hash-joins the window's runs to a
    sequential scan of all the values (4 M parameters: ~1 s, where the probes take ~0.1 s)."""
    if conn.dialect.name == "postgresql":
        v = (
            sa.select(*(table.c[c] for c in cols))
            .where(table.c.run_id == runs.c.run_id, *where)
            .offset(0)
            .lateral("v")
        )
        return runs.join(v, sa.true()), v.c
    return runs.join(table, sa.and_(table.c.run_id == runs.c.run_id, *where)), table.c


def window_rows(conn: Connection, q: sa.Select) -> Sequence[sa.Row]:
    """All rows of a query over a window's values. On PostgreSQL with JIT off for it: these queries are costed
    above jit_above_cost (a probe per run), and compiling them took 20–60 ms of a 100–300 ms query for
    nothing (they evaluate a few simple expressions per row). The setting is restored afterwards (an error
    aborts the transaction, whose rollback undoes it)."""
    if conn.dialect.name != "postgresql":
        return conn.execute(q).all()
    prev = conn.exec_driver_sql("SELECT current_setting('jit'), set_config('jit', 'off', true)").scalar()
    rows = conn.execute(q).all()
    conn.execute(sa.select(sa.func.set_config("jit", prev, True)))
    return rows


def find_runs(conn: Connection, f: RunFilter, limit: int | None = None) -> Sequence[sa.RowMapping]:
    q = sa.select(runs).where(*f.clauses()).order_by(runs.c.started_at, runs.c.seq)
    return conn.execute(q.limit(limit) if limit else q).mappings().all()


def runs_by_serial(conn: Connection, serial: str) -> list[dict]:
    """Every attempt of one unit, oldest first, each as a complete record."""
    rows = (
        conn.execute(sa.select(runs).where(runs.c.serial == serial).order_by(runs.c.attempt)).mappings().all()
    )
    return [complete_record(conn, r) for r in rows]


def _children(conn: Connection, table: sa.Table, run_id: uuid.UUID) -> list[dict]:
    q = sa.select(table).where(table.c.run_id == run_id).order_by(table.c.idx)
    return [{k: v for k, v in r.items() if k not in ("run_id", "idx")} for r in conn.execute(q).mappings()]


def load_record(conn: Connection, run_id: uuid.UUID) -> RunRecord | None:
    """The RunRecord as the station gave it (store-and-forward re-sends exactly this)."""
    r = conn.execute(sa.select(runs).where(runs.c.run_id == run_id)).mappings().first()
    if r is None:
        return None
    fields = {k: r[k] for k in RunRecord.model_fields if k in r}
    return RunRecord(
        **fields,
        measurements=_children(conn, measurements, run_id),
        parameters=_children(conn, parameters, run_id),
    )


# The run's gravity matrices by the parameters that carry them (station.analysis): the one the firmware
# computed in the fixture frame, and the one stored in the unit (the case-frame matrix the host wrote, or the
# firmware's own when the recipe calibrates in the fixture frame).
GRAVITY_MATRIX_PARAMS = {"firmware": ("accel.G", "unit"), "case": ("accel.G_case", "host"),
                         "stored": ("accel.G_stored", "unit")}


def gravity_matrices(params: list[dict]) -> dict[str, list[list[float]] | None]:
    by: dict[tuple[str, str], float | None] = {(p["name"], p["source"]): p["value"] for p in params}
    out: dict[str, list[list[float]] | None] = {}
    for key, (prefix, source) in GRAVITY_MATRIX_PARAMS.items():
        vals = [[by.get((f"{prefix}.{i}.{j}", source)) for j in range(3)] for i in range(3)]
        matrix = [[v for v in row if v is not None] for row in vals]
        out[key] = matrix if all(len(row) == 3 for row in matrix) else None  # an element missing: no matrix
    return out


def complete_record(conn: Connection, r: Any) -> dict:
    """JSON-ready: run fields, measurements, parameters, dispositions, audit, chain, artifact hashes."""
    run_id = r["run_id"]
    out = {k: chain.norm(k, r[k]) for k in chain.RUN_FIELDS}
    out["chain"] = {"seq": r["seq"], "prev_hash": r["prev_hash"], "row_hash": r["row_hash"]}
    out["artifacts"] = {"mcap": {"path": r["mcap_path"], "sha256": r["mcap_sha256"], "size": r["mcap_size"]}}
    out["measurements"] = _children(conn, measurements, run_id)
    out["parameters"] = _children(conn, parameters, run_id)
    out["fixture_model_version"] = r.get("fixture_model_version")
    out["gravity_matrices"] = gravity_matrices(out["parameters"])
    disp = (
        conn.execute(
            sa.select(dispositions)
            .join(audit_events, audit_events.c.event_id == dispositions.c.audit_event_id)
            .where(dispositions.c.run_id == run_id)
            .order_by(audit_events.c.seq)
        )
        .mappings()
        .all()
    )
    out["dispositions"] = [
        {k: (chain.norm(k, v) if k != "details" else (json.loads(v) if v else None)) for k, v in d.items()}
        for d in disp
    ]
    this = SimpleNamespace(run_id=run_id, outcome=r["outcome"])
    out["effective_outcome"] = effective_outcomes([this], [SimpleNamespace(**d) for d in disp])[run_id]
    audit = (
        conn.execute(
            sa.select(audit_events)
            .where(audit_events.c.target_table == "runs", audit_events.c.target_id == str(run_id))
            .order_by(audit_events.c.seq)
        )
        .mappings()
        .all()
    )
    out["audit"] = [
        {
            **{k: chain.norm(k, a[k]) for k in ("event_id", "seq", "at", "actor", "action", "row_hash")},
            "before": json.loads(a["before"]) if a["before"] else None,
            "after": json.loads(a["after"]) if a["after"] else None,
        }
        for a in audit
    ]
    return out


def yields(conn: Connection, f: RunFilter) -> dict:
    """First-pass and final yield of the units whose *first* attempt matches the filter.

    First pass: attempt 1 passed. Final: the latest attempt's effective outcome is PASS (after overrides) and
    the unit was not scrapped."""
    first = runs.alias("first")
    last: sa.FromClause
    on: sa.ColumnElement[bool]
    if conn.dialect.name == "postgresql":
        # One backward probe of ix_runs_serial_attempt_outcome per unit. A max(attempt) subquery in the join
        # condition makes PostgreSQL hash-join every run ever made (1 M index entries) instead.
        last = (
            sa.select(runs.c.run_id, runs.c.outcome)
            .where(runs.c.serial == first.c.serial)
            .order_by(runs.c.attempt.desc())
            .limit(1)
            .lateral("last")
        )
        on = sa.true()
    else:  # SQLite has no LATERAL; it runs the correlated max() as an index probe per unit anyway
        last = runs.alias("last")
        latest_attempt = (
            sa.select(sa.func.max(runs.c.attempt)).where(runs.c.serial == first.c.serial).correlate(first)
        ).scalar_subquery()
        on = sa.and_(last.c.serial == first.c.serial, last.c.attempt == latest_attempt)
    disposed = first.c.serial.in_(sa.select(dispositions.c.serial))
    passed = sa.case((first.c.outcome == "PASS", 1), else_=0)
    # Counted in the database; only the (few) units with a disposition come back one by one, since overrides
    # and scraps decide their final outcome (a unit without any: its latest attempt's recorded outcome).
    q = (
        sa.select(
            sa.func.count().label("units"),
            sa.func.sum(passed).label("fp"),
            sa.func.sum(sa.case((sa.and_(last.c.outcome == "PASS", ~disposed), 1), else_=0)).label("final"),
        )
        .select_from(first)
        .join(last, on)
        .where(first.c.attempt == 1, *f.clauses(first))
    )
    counts = conn.execute(q).one()
    q = (
        sa.select(first.c.serial, last.c.run_id, last.c.outcome)
        .select_from(first)
        .join(last, on)
        .where(first.c.attempt == 1, disposed, *f.clauses(first))
    )
    rows = conn.execute(q).all()
    dq = (
        sa.select(
            dispositions.c.serial, dispositions.c.run_id, dispositions.c.kind, dispositions.c.new_outcome
        )
        .join(first, sa.and_(first.c.serial == dispositions.c.serial, first.c.attempt == 1))
        .join(audit_events, audit_events.c.event_id == dispositions.c.audit_event_id)
        .where(*f.clauses(first))
        .order_by(audit_events.c.seq)
    )
    by_serial: dict[str, list] = {}
    for d in conn.execute(dq):
        by_serial.setdefault(d.serial, []).append(d)
    units, fp, final = counts.units, int(counts.fp or 0), int(counts.final or 0)
    for r in rows:
        ds = by_serial.get(r.serial, [])
        if not any(d.kind == "scrap" for d in ds) and effective_outcomes([r], ds)[r.run_id] == "PASS":
            final += 1
    return {
        "units": units,
        "first_pass": fp,
        "final_pass": final,
        "first_pass_yield": fp / units if units else None,
        "final_yield": final / units if units else None,
    }


def failure_pareto(conn: Connection, f: RunFilter) -> list[dict]:
    """Failure codes of non-passing runs, most frequent first, with cumulative share."""
    code = sa.func.coalesce(runs.c.failure_code, "(none)").label("code")
    where = f.clauses() + ([] if f.outcome else [runs.c.outcome != "PASS"])
    q = sa.select(code, sa.func.count().label("n")).where(*where).group_by(code).order_by(sa.desc("n"), code)
    rows = conn.execute(q).all()
    total, cum, out = sum(r.n for r in rows), 0, []
    for r in rows:
        cum += r.n
        out.append({"code": r.code, "count": r.n, "share": r.n / total, "cumulative": cum / total})
    return out
