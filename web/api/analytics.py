"""Quality analytics: yield over time, the failure Pareto, a control chart and a histogram for every
calibration parameter (and measurement), Cpk. Every answer is computed from the records when asked (nothing
cached) and bounded: a time window (the last 7 days unless given, at most 366 days) and a point limit."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException, Query, Request

from db import queries as q
from db import stats
from db import web_queries as wq
from web.api.records import Name64, utc
from web.quality import physical_bounds, quantities
from web.security import Principal, require

Analyst = Annotated[Principal, require("analytics.read")]
router = APIRouter(prefix="/api/v1/analytics", tags=["analytics"])

DEFAULT_WINDOW = timedelta(days=7)
MAX_WINDOW = timedelta(days=366)
MAX_HOUR_BUCKETS = 24 * 31
Since = Annotated[datetime | None, Query(description="from (ISO 8601, no zone means UTC); default until − 7 days")]
Until = Annotated[datetime | None, Query(description="to, exclusive; default now")]
Table = Annotated[Literal["parameter", "measurement"], Query(description="a calibration parameter or a measurement")]
Source = Annotated[Literal["unit", "host"], Query(description="parameters only: whose estimate")]
Name = Annotated[str, Query(min_length=1, max_length=200, description="e.g. gyro.bias.x")]


@dataclass(frozen=True, kw_only=True)
class Window(q.RunFilter):
    """A RunFilter whose time window has both ends."""

    since: datetime
    until: datetime


def window(since: datetime | None, until: datetime | None, station: str | None = None,
           recipe: str | None = None) -> Window:
    until = utc(until) or datetime.now(UTC)
    since = utc(since) or until - DEFAULT_WINDOW
    if since >= until:
        raise HTTPException(422, "`since` must be before `until`")
    if until - since > MAX_WINDOW:
        raise HTTPException(422, f"the window may be at most {MAX_WINDOW.days} days")
    return Window(since=since, until=until, station=station, recipe=recipe)


def _window_json(f: Window) -> dict:
    return {"since": f.since.isoformat(), "until": f.until.isoformat(), "station": f.station, "recipe": f.recipe}


@router.get("/yield", summary="First-pass and final yield per hour or day (UTC) of the units' first attempt")
def yield_over_time(request: Request, p: Analyst, since: Since = None,
                    until: Until = None, bucket: Literal["hour", "day"] = "day", station: Name64 = None,
                    recipe: Name64 = None) -> dict[str, Any]:
    f = window(since, until, station, recipe)
    if bucket == "hour" and (f.until - f.since) > timedelta(hours=MAX_HOUR_BUCKETS):
        raise HTTPException(422, f"hourly buckets need a window of at most {MAX_HOUR_BUCKETS // 24} days")
    with request.app.state.store.engine.connect() as conn:
        buckets = wq.yield_buckets(conn, f, bucket)
        total = q.yields(conn, f)
    return {"window": _window_json(f), "bucket": bucket, "buckets": buckets, "total": total}


@router.get("/pareto", summary="Failure codes of non-passing runs, most frequent first")
def pareto(request: Request, p: Analyst, since: Since = None, until: Until = None,
           station: Name64 = None, recipe: Name64 = None,
           limit: Annotated[int, Query(ge=1, le=100)] = 20) -> dict[str, Any]:
    f = window(since, until, station, recipe)
    with request.app.state.store.engine.connect() as conn:
        rows = q.failure_pareto(conn, f)
    return {"window": _window_json(f), "total": sum(r["count"] for r in rows), "codes": rows[:limit],
            "more_codes": max(0, len(rows) - limit)}


@router.get("/names", summary="The parameters and measurements that have values in the window")
def names(request: Request, p: Analyst, since: Since = None, until: Until = None,
          station: Name64 = None, recipe: Name64 = None) -> dict[str, Any]:
    f = window(since, until, station, recipe)
    with request.app.state.store.engine.connect() as conn:
        return {"window": _window_json(f), "names": wq.value_names(conn, f)}


def _values(request, f, table, name, source, limit):
    if table == "measurement":
        source = None
    with request.app.state.store.engine.connect() as conn:
        pts, truncated = wq.values_in_order(conn, f, table, name, source, limit)
        limits = wq.limits_for(conn, f, name)
    if not pts:
        what = f"{table} {name}" + (f" ({source})" if source else "")
        raise HTTPException(404, f"no values of {what} in the window")
    return pts, truncated, limits, source


@router.get("/control-chart", summary="Individuals chart: values in time order, mean ± 3σ, the recipe's limits")
def control_chart(request: Request, name: Name, p: Analyst,
                  table: Table = "parameter", source: Source = "unit", since: Since = None, until: Until = None,
                  station: Name64 = None, recipe: Name64 = None,
                  limit: Annotated[int, Query(ge=2, le=5000, description="the latest this many points")] = 500
                  ) -> dict[str, Any]:
    f = window(since, until, station, recipe)
    pts, truncated, limits, source = _values(request, f, table, name, source, limit)
    mean, sigma = wq.mean_sigma([pt["value"] for pt in pts])
    bounds = physical_bounds(name)
    ucl: float | None = None
    lcl: float | None = None
    if mean is not None and sigma is not None:  # (a sigma comes with its mean)
        # mean ± 3σ, but never beyond what the quantity can be: no LCL below 0 for a noise density
        ucl, lcl = mean + 3 * sigma, mean - 3 * sigma
        if bounds["lower"] is not None:
            lcl = max(lcl, bounds["lower"])
        if bounds["upper"] is not None:
            ucl = min(ucl, bounds["upper"])
    for pt in pts:
        v = pt["value"]
        pt["out_of_control"] = lcl is not None and ucl is not None and not (lcl <= v <= ucl)
        pt["out_of_limits"] = (limits["low"] is not None and v < limits["low"]) or \
                              (limits["high"] is not None and v > limits["high"])
    return {"window": _window_json(f), "table": table, "name": name, "source": source, "points": pts,
            "truncated": truncated, "n": len(pts), "mean": mean, "sigma": sigma, "ucl": ucl, "lcl": lcl,
            "bounds": bounds, "limits": limits, "cpk": stats.cpk(mean, sigma, limits["low"], limits["high"])}


@router.get("/histogram", summary="Histogram of one parameter's or measurement's values, with the limits")
def histogram(request: Request, name: Name, p: Analyst, table: Table = "parameter",
              source: Source = "unit", since: Since = None, until: Until = None, station: Name64 = None,
              recipe: Name64 = None, bins: Annotated[int, Query(ge=1, le=100)] = 20,
              limit: Annotated[int, Query(ge=2, le=100_000, description="the latest this many values")] = 20_000
              ) -> dict[str, Any]:
    f = window(since, until, station, recipe)
    pts, truncated, limits, source = _values(request, f, table, name, source, limit)
    values = [pt["value"] for pt in pts]
    mean, sigma = wq.mean_sigma(values)
    return {"window": _window_json(f), "table": table, "name": name, "source": source, "n": len(values),
            "truncated": truncated, "mean": mean, "sigma": sigma, "limits": limits, **wq.histogram(values, bins),
            "cpk": stats.cpk(mean, sigma, limits["low"], limits["high"])}


@router.get("/cpk", summary="n, mean, σ, min, max and Cpk of every parameter and measurement in the window; "
                           "`quantities`: one row per quantity, the unit's and the host's side by side, worst first")
def cpk_table(request: Request, p: Analyst, since: Since = None, until: Until = None,
              station: Name64 = None, recipe: Name64 = None) -> dict[str, Any]:
    f = window(since, until, station, recipe)
    with request.app.state.store.engine.connect() as conn:
        params, meas = stats.parameter_stats(conn, f), stats.measurement_stats(conn, f)
    return {"window": _window_json(f), "quantities": quantities(params, meas), "parameters": params,
            "measurements": meas}
