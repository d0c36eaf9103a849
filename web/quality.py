"""The quality views' arithmetic on top of the records store's statistics: one row per quantity (a measurement
and the calibration parameters of its name, the unit's and the host's estimate side by side), ranked worst
capability first, with the unit and the physical range from the measurement catalog."""

from __future__ import annotations

import math

from station.recipes.catalog import catalog_entry

STATS = ("n", "mean", "sigma", "min", "max", "cpk")


def physical_bounds(name: str) -> dict[str, float | None]:
    """The values the quantity can physically take (the catalog's), for clamping control limits."""
    m = catalog_entry(name)
    return {"lower": m.lower if m else None, "upper": m.upper if m else None}


def _side(s: dict | None) -> dict | None:
    return None if s is None else {k: s[k] for k in STATS}


def _worst(row: dict) -> float:
    cpks = [s["cpk"] for s in (row, row["host"]) if s is not None and s["cpk"] is not None]
    return min(cpks) if cpks else math.inf


def quantities(params: list[dict], meas: list[dict]) -> list[dict]:
    """One row per quantity, worst Cpk first (the lower of the unit's and the host's), those without a Cpk
    (no limits, or every value equal) last, by name.

    A measurement's row carries its own statistics (for a calibration parameter that is the unit's value the
    station judged) and, when the host estimated a parameter of that name, the host's beside it with the
    difference of their means. A parameter no measurement judges (the gravity matrix' entries) gets a row of
    its own (`source` says whose estimate its statistics are: the unit's when there is one) and no Cpk: it has
    no limits."""
    by_param: dict[str, dict[str, dict]] = {}
    for p in params:
        by_param.setdefault(p["name"], {})[p["source"]] = p
    rows: list[dict] = []
    limits_of = {m["name"]: m for m in meas}
    for name in sorted(set(limits_of) | set(by_param)):
        m, sides = limits_of.get(name), by_param.get(name, {})
        own = m or sides.get("unit") or sides["host"]  # a name comes from one of them, so one is there
        host = sides.get("host") if own is not sides.get("host") else None
        unit_est = sides.get("unit")
        entry = catalog_entry(name)
        row = {"name": name, "kind": "measurement" if m else "parameter", "source": None if m else own["source"],
               "unit": entry.unit if entry else (own.get("unit") or None),
               "low": own["low"], "high": own["high"], "limits_vary": own["limits_vary"],
               **{k: own[k] for k in STATS}, "host": _side(host),
               # the host's estimate against the unit's own (its parameter; else what was judged)
               "host_minus_unit": None if host is None else host["mean"] - (unit_est or own)["mean"]}
        rows.append(row)
    rows.sort(key=lambda r: (_worst(r), r["name"]))
    return rows
