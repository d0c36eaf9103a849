"""Read-side statistics over a window of runs: n, mean, σ, min, max and Cpk of every parameter and measurement,
against the limits the runs were judged by (the dashboard's quality page, `/analytics/cpk`). The runs, records,
yields and Pareto are db.queries."""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence

import sqlalchemy as sa
from sqlalchemy.engine import Connection

from db.queries import RunFilter, window_join, window_rows
from db.schema import measurements, parameters, runs


def _stats(conn: Connection, table: sa.Table, f: RunFilter, keys: tuple[str, ...]) -> dict:
    """n, mean and sample σ per key, in two passes (a one-pass Σx² loses σ for values like 1.0001 ± 1e-5)."""
    if conn.dialect.name == "postgresql":
        return _stats_from_groups(_pg_groups(conn, table, f, keys), len(keys))
    base = (
        sa.select(*(table.c[k] for k in keys), table.c.value)
        .join(runs, runs.c.run_id == table.c.run_id)
        .where(table.c.value.is_not(None), *f.clauses())
        .subquery()
    )
    g = [base.c[k] for k in keys]
    agg = (
        sa.select(*g, sa.func.count().label("n"), sa.func.avg(base.c.value).label("mean"))
        .group_by(*g)
        .subquery()
    )
    dev = base.c.value - agg.c.mean
    q = sa.select(
        *(agg.c[k] for k in keys),
        agg.c.n,
        agg.c.mean,
        sa.func.sum(dev * dev).label("ss"),
        sa.func.min(base.c.value).label("lo"),
        sa.func.max(base.c.value).label("hi"),
    )
    q = q.join_from(agg, base, sa.and_(*(agg.c[k] == base.c[k] for k in keys))).group_by(
        *(agg.c[k] for k in keys)
    )
    q = q.group_by(agg.c.n, agg.c.mean)
    out = {}
    for r in conn.execute(q):
        out[tuple(getattr(r, k) for k in keys)] = _moments(r.n, float(r.mean), r.ss, r.lo, r.hi)
    return out


def _moments(n: int, mean: float, ss: float, lo: float, hi: float) -> dict:
    sigma = math.sqrt(ss / (n - 1)) if n > 1 else None
    if sigma is not None and sigma <= 1e-12 * abs(mean):
        sigma = 0.0  # constant values: what is left is the rounding of the database's avg()
    return {"n": n, "mean": mean, "sigma": sigma, "min": lo, "max": hi}


def _pg_groups(conn: Connection, table: sa.Table, f: RunFilter, keys: tuple[str, ...]) -> Sequence[sa.Row]:
    """PostgreSQL, one pass over the window's values: per group of `keys`, the rows (`rows`, for the limits,
    nulls included) and the values' count, sum, min, max and var_samp. PostgreSQL's var_samp(float8) is
    Youngs-Cramer's updating algorithm, as stable as two passes (no Σx² cancellation), so the values are read
    once instead of twice (the two-pass self-join read every index entry of the window twice)."""
    src, c = window_join(conn, table, (*keys, "value"))
    v = c.value
    q = (
        sa.select(
            *(c[k] for k in keys),
            sa.func.count().label("rows"),
            sa.func.count(v).label("n"),
            sa.func.sum(v).label("sx"),
            sa.func.var_samp(v).label("var"),
            sa.func.min(v).label("lo"),
            sa.func.max(v).label("hi"),
        )
        .select_from(src)
        .where(*f.clauses())
        .group_by(*(c[k] for k in keys))
    )
    return window_rows(conn, q)


_GROUPS_MEMO = "db.queries.measurement_groups"


def _measurement_groups(conn: Connection, f: RunFilter) -> Sequence[sa.Row]:
    """PostgreSQL: `_pg_groups` of the measurements by (name, low, high), which give both their statistics and
    the limits, kept until the connection's transaction ends: the Cpk table asks parameter_stats (for the
    limits) then measurement_stats on one connection, and the second would read every measurement of the
    window again (the pass costs ~17 k index pages a week at 1 M runs). Both answers then come from one read."""
    trans = conn.get_transaction()
    memo = conn.info.get(_GROUPS_MEMO)
    if memo is not None and trans is not None and memo[0] is trans and trans.is_active and memo[1] == f:
        return memo[2]
    groups = _pg_groups(conn, measurements, f, ("name", "low", "high"))
    if trans is not None:
        conn.info[_GROUPS_MEMO] = (trans, f, groups)  # the reference keeps `trans` from being another's id
    return groups


def _stats_from_groups(rows: Sequence[sa.Row], nkeys: int) -> dict:
    """Combine the groups of `_pg_groups` that share their first `nkeys` keys (Chan et al.'s pairwise update:
    M2 = Σ M2ᵢ + Σ nᵢ (meanᵢ − mean)², exact in exact arithmetic and stable in floating point)."""
    by_key: dict[tuple, list] = {}
    for r in rows:
        if r.n:
            by_key.setdefault(tuple(r[:nkeys]), []).append(r)
    out = {}
    for key, gs in by_key.items():
        n = sum(g.n for g in gs)
        mean = math.fsum(g.sx for g in gs) / n if len(gs) > 1 else gs[0].sx / n
        ss = math.fsum((g.var or 0.0) * (g.n - 1) + g.n * (g.sx / g.n - mean) ** 2 for g in gs) if len(gs) > 1 \
            else (gs[0].var or 0.0) * (n - 1)
        out[key] = _moments(n, mean, ss, min(g.lo for g in gs), max(g.hi for g in gs))
    return out


def _limits(conn: Connection, f: RunFilter, groups: Sequence[sa.Row] | None = None) -> dict[str, tuple]:
    """name -> (low, high, limits_vary); `groups` are `_pg_groups` rows by (name, low, high) when at hand."""
    if groups is None:
        src, c = window_join(conn, measurements, ("name", "low", "high"))
        q = (
            sa.select(c.name, c.low, c.high, sa.func.count().label("rows"))
            .select_from(src)
            .where(*f.clauses())
            .group_by(c.name, c.low, c.high)
        )
        groups = window_rows(conn, q)
    seen: dict[str, Counter] = {}
    for r in groups:
        seen.setdefault(r.name, Counter())[(r.low, r.high)] += r.rows
    # The most used limits; `limits_vary` flags a population that was judged against several recipes' limits.
    return {name: (*c.most_common(1)[0][0], len(c) > 1) for name, c in seen.items()}


def cpk(mean: float | None, sigma: float | None, low: float | None, high: float | None) -> float | None:
    if mean is None or not sigma or (low is None and high is None):
        return None
    sides = [(high - mean) if high is not None else math.inf, (mean - low) if low is not None else math.inf]
    return min(sides) / (3 * sigma)


def _with_limits(stats: dict, limits: dict, keys: tuple[str, ...]) -> list[dict]:
    out = []
    for key, s in sorted(stats.items(), key=lambda kv: tuple(str(x) for x in kv[0])):
        low, high, vary = limits.get(key[0], (None, None, False))
        out.append(
            {
                **dict(zip(keys, key, strict=True)),
                **s,
                "low": low,
                "high": high,
                "limits_vary": vary,
                "cpk": cpk(s["mean"], s["sigma"], low, high),
            }
        )
    return out


def parameter_stats(conn: Connection, f: RunFilter) -> list[dict]:
    """Per (name, source): n, mean, σ, min, max and Cpk against the limits of the measurement of that name."""
    keys = ("name", "source")
    groups = _measurement_groups(conn, f) if conn.dialect.name == "postgresql" else None
    return _with_limits(_stats(conn, parameters, f, keys), _limits(conn, f, groups), keys)


def measurement_stats(conn: Connection, f: RunFilter) -> list[dict]:
    if conn.dialect.name == "postgresql":  # the statistics and the limits from one pass over the values
        groups = _measurement_groups(conn, f)
        return _with_limits(_stats_from_groups(groups, 1), _limits(conn, f, groups), ("name",))
    return _with_limits(_stats(conn, measurements, f, ("name",)), _limits(conn, f), ("name",))
