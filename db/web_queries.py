"""Read-side queries the dashboard needs beyond `db.queries`: run search with paging, the audit trail, yield in
time buckets and one parameter's values in time order. Every query is bounded by a limit or a time window
(the caller's), so a page never asks the database for a year of rows by accident."""

from __future__ import annotations

import json
import math
import uuid
from collections import Counter
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

import sqlalchemy as sa
from sqlalchemy.engine import Connection

from db import chain
from db.queries import RunFilter, window_join, window_rows
from db.schema import audit_events, dispositions, measurements, parameters, runs
from db.status import effective_outcomes

RUN_SUMMARY = ("run_id", "serial", "attempt", "station", "bay", "slot", "operator", "recipe_name",
               "recipe_version", "started_at", "ended_at", "outcome", "failure_code", "failure_message", "seq")
BUCKETS = {"hour": timedelta(hours=1), "day": timedelta(days=1)}
RETEST_MARGIN = timedelta(days=1)


def _summary(r) -> dict:
    return {k: chain.norm(k, r[k]) if k in chain.RUN_FIELDS else r[k] for k in RUN_SUMMARY}


def _prefix_clause(col, prefix: str):
    """`col LIKE prefix%` plus a range on the same column, so both engines can use the serial index (a bare
    LIKE is not indexable on PostgreSQL without a pattern-ops index); the LIKE keeps the answer exact."""
    escaped = prefix.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_")
    like = col.like(escaped + "%", escape="\\")
    if ord(prefix[-1]) >= 0x10FFFF:  # no character after it: the LIKE alone (U+10FFFF was a 500)
        return sa.and_(col >= prefix, like)
    upper = prefix[:-1] + chr(ord(prefix[-1]) + 1)
    return sa.and_(col >= prefix, col < upper, like)


@dataclass(frozen=True)
class WebFilter(RunFilter):
    """A RunFilter that can also match the serial's beginning (what a search box gives); db.export and
    db.queries take it as a RunFilter, since they only call `clauses`."""

    serial_prefix: str | None = None

    def clauses(self, t: sa.FromClause = runs) -> list[sa.ColumnElement[bool]]:
        c = super().clauses(t)
        if self.serial_prefix:
            c.append(_prefix_clause(t.c.serial, self.serial_prefix))
        return c


def search_runs(conn: Connection, f: RunFilter, limit: int = 50, offset: int = 0) -> tuple[list[dict], bool]:
    """Runs newest first; returns (page, more). `more` comes from fetching one row beyond the page, which is
    cheaper than counting every match on a large table."""
    where = f.clauses()
    q = (sa.select(*(runs.c[k] for k in RUN_SUMMARY)).where(*where)
         .order_by(runs.c.started_at.desc(), runs.c.seq.desc()).limit(limit + 1).offset(offset))
    rows = conn.execute(q).mappings().all()
    return [_summary(r) for r in rows[:limit]], len(rows) > limit


def run_row(conn: Connection, run_id: uuid.UUID):
    return conn.execute(sa.select(runs).where(runs.c.run_id == run_id)).mappings().first()


def audit_trail(conn: Connection, *, target_table: str | None = None, target_id: str | None = None,
                actor: str | None = None, action_prefix: str | None = None, since: datetime | None = None,
                until: datetime | None = None, before_seq: int | None = None, limit: int = 100) -> list[dict]:
    """Audit events newest first (by chain seq, which never runs backwards, unlike a clock)."""
    t = audit_events
    where = []
    for col, val in (("target_table", target_table), ("target_id", target_id), ("actor", actor)):
        if val is not None:
            where.append(t.c[col] == val)
    if action_prefix:
        where.append(_prefix_clause(t.c.action, action_prefix))
    if since is not None:
        where.append(t.c.at >= since)
    if until is not None:
        where.append(t.c.at < until)
    if before_seq is not None:
        where.append(t.c.seq < before_seq)
    rows = conn.execute(sa.select(t).where(*where).order_by(t.c.seq.desc()).limit(limit)).mappings().all()
    return [{**{k: chain.norm(k, a[k]) for k in ("event_id", "at", "actor", "action", "target_table",
                                                 "target_id")},
             "seq": a["seq"], "row_hash": a["row_hash"],
             "before": json.loads(a["before"]) if a["before"] else None,
             "after": json.loads(a["after"]) if a["after"] else None} for a in rows]


def _bucket_expr(conn: Connection, col, bucket: str):
    if conn.dialect.name == "postgresql":
        fmt = 'YYYY-MM-DD"T"HH24:00' if bucket == "hour" else "YYYY-MM-DD"
        return sa.func.to_char(sa.func.timezone("UTC", col), fmt)
    # SQLite keeps naive UTC text (db.schema.UTCDateTime)
    return sa.func.strftime("%Y-%m-%dT%H:00" if bucket == "hour" else "%Y-%m-%d", col)


def _bucket_key(at: datetime, bucket: str) -> str:
    at = at.astimezone(UTC)
    return at.strftime("%Y-%m-%dT%H:00") if bucket == "hour" else at.strftime("%Y-%m-%d")


def _bucket_starts(since: datetime, until: datetime, bucket: str) -> list[datetime]:
    start = since.astimezone(UTC).replace(minute=0, second=0, microsecond=0)
    if bucket == "day":
        start = start.replace(hour=0)
    out, step = [], BUCKETS[bucket]
    while start < until:
        out.append(start)
        start += step
    return out


def _final_pass(conn: Connection, serials: list[str]) -> dict[str, bool]:
    """serial -> final pass (latest attempt's effective outcome PASS, never scrapped), as db.queries.yields."""
    out: dict[str, bool] = {}
    for i in range(0, len(serials), 500):
        chunk = serials[i:i + 500]
        latest: dict[str, sa.Row] = {}
        for r in conn.execute(sa.select(runs.c.serial, runs.c.run_id, runs.c.attempt, runs.c.outcome)
                              .where(runs.c.serial.in_(chunk)).order_by(runs.c.attempt)):
            latest[r.serial] = r
        disp: dict[str, list] = {}
        q = (sa.select(dispositions.c.serial, dispositions.c.run_id, dispositions.c.kind,
                       dispositions.c.new_outcome)
             .join(audit_events, audit_events.c.event_id == dispositions.c.audit_event_id)
             .where(dispositions.c.serial.in_(chunk)).order_by(audit_events.c.seq))
        for d in conn.execute(q):
            disp.setdefault(d.serial, []).append(d)
        for s, r in latest.items():
            ds = disp.get(s, [])
            out[s] = not any(d.kind == "scrap" for d in ds) and effective_outcomes([r], ds)[r.run_id] == "PASS"
    return out


def yield_buckets(conn: Connection, f: RunFilter, bucket: str) -> list[dict]:
    """First-pass and final yield per UTC hour or day of the units' first attempt (f.since and f.until are
    required). Grouping is in SQL; only units with a retest or a disposition (for which final differs from
    first) are looked at one by one."""
    assert bucket in BUCKETS and f.since is not None and f.until is not None
    first = runs.alias("first")
    b = _bucket_expr(conn, first.c.started_at, bucket).label("b")
    passed = sa.func.sum(sa.case((first.c.outcome == "PASS", 1), else_=0)).label("fp")
    q = sa.select(b, sa.func.count().label("n"), passed).where(first.c.attempt == 1, *f.clauses(first)).group_by(b)
    counts = {r.b: [r.n, int(r.fp or 0), int(r.fp or 0)] for r in conn.execute(q)}
    # A retest starts after the unit's first attempt, so only retests since the window's start can belong to it
    # (a day's margin for stations' clocks): bounded by the time index instead of reading every retest ever.
    retested = sa.select(runs.c.serial).where(runs.c.attempt > 1, runs.c.started_at >= f.since - RETEST_MARGIN)
    disposed = sa.select(dispositions.c.serial)
    eq = sa.select(first.c.serial, first.c.started_at, first.c.outcome).where(
        first.c.attempt == 1, *f.clauses(first), sa.or_(first.c.serial.in_(retested), first.c.serial.in_(disposed)))
    special = conn.execute(eq).all()
    finals = _final_pass(conn, [r.serial for r in special])
    for r in special:
        c = counts.get(_bucket_key(r.started_at, bucket))
        if c is not None:
            c[2] += int(finals.get(r.serial, False)) - int(r.outcome == "PASS")
    out = []
    for start in _bucket_starts(f.since, f.until, bucket):
        n, fp, final = counts.get(_bucket_key(start, bucket), (0, 0, 0))
        out.append({"start": chain.ts(start), "units": n, "first_pass": fp, "final_pass": final,
                    "first_pass_yield": fp / n if n else None, "final_yield": final / n if n else None})
    return out


def _value_table(table: str) -> sa.Table:
    return {"parameter": parameters, "measurement": measurements}[table]


def values_in_order(conn: Connection, f: RunFilter, table: str, name: str, source: str | None,
                    limit: int) -> tuple[list[dict], bool]:
    """The latest `limit` values of one parameter (with its source) or measurement, returned oldest first;
    (points, truncated)."""
    t = _value_table(table)
    on = [t.c.name == name, t.c.value.is_not(None)]
    if table == "parameter" and source is not None:
        on.append(t.c.source == source)
    src, c = window_join(conn, t, ("value",), *on)
    where = f.clauses()
    cols: tuple[sa.ColumnElement[Any], ...]
    if conn.dialect.name == "postgresql":
        # the text as chain.ts and str(UUID) give it, made by the database: building 20,000 points (a histogram's
        # default) in Python from datetimes and UUIDs took longer than the query
        at = sa.func.to_char(sa.func.timezone("UTC", runs.c.started_at), 'YYYY-MM-DD"T"HH24:MI:SS.US"Z"')
        cols = (at, runs.c.serial, runs.c.attempt, sa.cast(runs.c.run_id, sa.Text), c.value)
    else:
        cols = (runs.c.started_at, runs.c.serial, runs.c.attempt, runs.c.run_id, c.value)
    q = (sa.select(*cols).select_from(src).where(*where)
         .order_by(runs.c.started_at.desc(), runs.c.seq.desc()).limit(limit + 1))
    rows = window_rows(conn, q)
    if conn.dialect.name == "postgresql":
        pts = [{"at": at, "serial": serial, "attempt": attempt, "run_id": run_id, "value": value}
               for at, serial, attempt, run_id, value in rows[:limit]]
    else:
        pts = [{"at": chain.ts(r[0]), "serial": r[1], "attempt": r[2], "run_id": str(r[3]), "value": r[4]}
               for r in rows[:limit]]
    pts.reverse()
    return pts, len(rows) > limit


def limits_for(conn: Connection, f: RunFilter, name: str) -> dict:
    """The limits the measurement of this name was judged against most often in the window (parameters take
    their measurement's limits); `limits_vary` when several recipes' limits were in use."""
    src, c = window_join(conn, measurements, ("low", "high", "unit"), measurements.c.name == name)
    q = (sa.select(c.low, c.high, c.unit, sa.func.count().label("n")).select_from(src)
         .where(*f.clauses()).group_by(c.low, c.high, c.unit))
    seen: Counter[tuple[float | None, float | None, str | None]] = Counter()
    for r in window_rows(conn, q):
        seen[(r.low, r.high, r.unit)] += r.n
    if not seen:
        return {"low": None, "high": None, "unit": None, "limits_vary": False}
    (low, high, unit), _ = seen.most_common(1)[0]
    return {"low": low, "high": high, "unit": unit, "limits_vary": len({(lo, hi) for lo, hi, _ in seen}) > 1}


def mean_sigma(values: list[float]) -> tuple[float | None, float | None]:
    """Mean and sample σ in two passes (a one-pass Σx² loses σ for values like 1.0001 ± 1e-5)."""
    n = len(values)
    if not n:
        return None, None
    mean = math.fsum(values) / n
    if n < 2:
        return mean, None
    return mean, math.sqrt(math.fsum((v - mean) ** 2 for v in values) / (n - 1))


def histogram(values: list[float], bins: int) -> dict:
    if not values:
        return {"edges": [], "counts": []}
    lo, hi = min(values), max(values)
    if hi == lo:  # one value: one bin around it, so the chart still shows where it sits
        half = abs(lo) * 1e-6 or 1e-9
        lo, hi, bins = lo - half, hi + half, 1
    width = (hi - lo) / bins
    counts = [0] * bins
    for v in values:
        counts[min(int((v - lo) / width), bins - 1)] += 1
    return {"edges": [lo + i * width for i in range(bins)] + [hi], "counts": counts}


def value_names(conn: Connection, f: RunFilter) -> list[dict]:
    """The parameters (name, source) and measurements that have values in the window."""
    out = []
    src, c = window_join(conn, parameters, ("name", "source", "unit"))
    qp = sa.select(c.name, c.source, c.unit).select_from(src).where(*f.clauses()).distinct()
    out += [{"table": "parameter", "name": r.name, "source": r.source, "unit": r.unit}
            for r in window_rows(conn, qp)]
    src, c = window_join(conn, measurements, ("name", "unit"))
    qm = sa.select(c.name, c.unit).select_from(src).where(*f.clauses()).distinct()
    out += [{"table": "measurement", "name": r.name, "source": None, "unit": r.unit}
            for r in window_rows(conn, qm)]
    seen, uniq = set(), []
    for d in sorted(out, key=lambda d: (d["table"] != "parameter", d["name"], d["source"] or "")):
        key = (d["table"], d["name"], d["source"])
        if key not in seen:
            seen.add(key)
            uniq.append(d)
    return uniq

