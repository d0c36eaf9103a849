"""Queries and exports on a small known production day."""

from __future__ import annotations

import csv
import io
import json
import statistics
from datetime import timedelta

import pytest

from db.export import export_csv, export_json
from db.queries import RunFilter, failure_pareto, find_runs, yields
from db.stats import measurement_stats, parameter_stats
from station.cli import main as cli_main
from station.recipes.words import explain
from tests.db.helpers import T0, make_record


@pytest.fixture
def day(store, quality_user):
    """Day 1: 12 units, 9 pass first time; NTA000008 passes on retest, NTA000009 fails twice, NTA000010's
    failure is overridden to PASS. Day 2: one more unit."""
    biases = {}
    for i in range(1, 13):
        station, recipe = ("ST-02", "cal-quick") if i > 10 else ("ST-01", "cal-basic")
        outcome = "FAIL" if i in (8, 9, 10) else "PASS"
        code = "GYRO_NOISE" if i == 10 else None
        biases[i] = 0.001 * (i - 6)
        store.write_run(
            make_record(
                f"NTA{i:06d}", outcome, i, station=station, recipe=recipe, bias=biases[i], failure_code=code
            )
        )
    store.write_run(make_record("NTA000008", "PASS", 60))
    store.write_run(make_record("NTA000009", "FAIL", 61))
    rid = next(r.run_id for r in find_runs_conn(store, RunFilter(serial="NTA000010")))
    store.add_disposition(
        rid, "override", quality_user, "noise test invalid: fan on (NCR-3)", new_outcome="PASS"
    )
    store.write_run(make_record("NTA000013", "PASS", 24 * 60))
    return store, biases


def find_runs_conn(store, f):
    with store.engine.connect() as conn:
        return find_runs(conn, f)


DAY1 = RunFilter(since=T0, until=T0 + timedelta(days=1))


def test_first_pass_and_final_yield(day):
    store, _ = day
    with store.engine.connect() as conn:
        y = yields(conn, DAY1)
        y_st2 = yields(conn, RunFilter(since=T0, until=T0 + timedelta(days=1), station="ST-02"))
        y_all = yields(conn, RunFilter())
    assert (y["units"], y["first_pass"], y["final_pass"]) == (12, 9, 11)
    assert y["first_pass_yield"] == 0.75 and y["final_yield"] == pytest.approx(11 / 12)
    assert (y_st2["units"], y_st2["first_pass_yield"]) == (2, 1.0)
    assert y_all["units"] == 13


def test_failure_pareto(day):
    store, _ = day
    with store.engine.connect() as conn:
        p = failure_pareto(conn, DAY1)
    assert [(r["code"], r["count"]) for r in p] == [("ACCEL_BIAS", 3), ("GYRO_NOISE", 1)]
    assert p[-1]["cumulative"] == 1.0 and p[0]["share"] == 0.75


def test_filters(day):
    store, _ = day
    assert len(find_runs_conn(store, RunFilter(outcome="FAIL"))) == 4
    assert len(find_runs_conn(store, RunFilter(recipe="cal-quick"))) == 2
    assert len(find_runs_conn(store, RunFilter(since=T0 + timedelta(hours=12)))) == 1
    assert [r.attempt for r in find_runs_conn(store, RunFilter(serial="NTA000009"))] == [1, 2]


def test_parameter_statistics_and_cpk(day):
    store, _ = day
    with store.engine.connect() as conn:
        stats = {(s["name"], s["source"]): s for s in parameter_stats(conn, DAY1)}
        mstats = {s["name"]: s for s in measurement_stats(conn, DAY1)}
    values = [0.001 * (i - 6) for i in range(1, 13)] + [0.001, 0.001]  # the two retests: default bias
    s = stats[("accel.bias.x", "host")]
    mean, sigma = statistics.mean(values), statistics.stdev(values)
    assert s["n"] == 14 and s["mean"] == pytest.approx(mean) and s["sigma"] == pytest.approx(sigma)
    assert (s["low"], s["high"]) == (-0.01, 0.01)
    assert s["cpk"] == pytest.approx(min(0.01 - mean, mean + 0.01) / (3 * sigma))
    assert stats[("accel.G.0.1", "host")]["cpk"] is None  # no limits for it
    assert mstats["gyro.noise"]["cpk"] is None  # sigma 0: all values equal
    assert "temp.final" not in mstats  # never measured (SKIP, value null)


def test_json_export_is_the_complete_record(day):
    store, _ = day
    out = io.StringIO()
    with store.engine.connect() as conn:
        n = export_json(conn, RunFilter(serial="NTA000010"), out, {"seq": 1})
    doc = json.loads(out.getvalue())
    assert n == 1 and doc["filters"] == {"serial": "NTA000010"}
    (r,) = doc["runs"]
    assert r["outcome"] == "FAIL" and r["effective_outcome"] == "PASS"
    assert len(r["measurements"]) == 3 and len(r["parameters"]) == 3
    assert r["artifacts"]["mcap"]["sha256"] == r["mcap_sha256"] and r["chain"]["row_hash"]
    assert r["audit"][0]["action"] == "disposition.override" and r["audit"][0]["before"] == {
        "outcome": "FAIL"
    }
    assert r["dispositions"][0]["actor"] == "qe1"


def test_csv_export_one_row_per_run_with_values(day):
    store, _ = day
    out = io.StringIO()
    with store.engine.connect() as conn:
        n = export_csv(conn, DAY1, out)
    rows = list(csv.DictReader(io.StringIO(out.getvalue())))
    assert n == len(rows) == 14
    assert {"m:accel.bias.x", "p:host:accel.bias.x", "p:unit:accel.bias.x", "mcap_sha256"} <= set(rows[0])
    assert rows[0]["serial"] == "NTA000001" and float(rows[0]["m:accel.bias.x"]) == pytest.approx(-0.005)


def test_cli_show_and_export(day, tmp_path, capsys):
    store, _ = day
    url = store.url.render_as_string(hide_password=False)
    assert cli_main(["records", "--db", url, "show", "NTA000010"]) == 0
    shown = capsys.readouterr().out
    assert "NTA000010: PASS" in shown and "FAIL -> PASS" in shown and "override by qe1" in shown
    assert explain("GYRO_NOISE").line() in shown  # the catalog's words (an unknown code says so)
    target = tmp_path / "out.json"
    assert (
        cli_main(
            [
                "records",
                "--db",
                url,
                "export",
                "--format",
                "json",
                "--station",
                "ST-02",
                "--since",
                "2025-03-03",
                "--out",
                str(target),
            ]
        )
        == 0
    )
    assert [r["serial"] for r in json.loads(target.read_text())["runs"]] == ["NTA000011", "NTA000012"]
    assert cli_main(["records", "--db", url, "show", "NTX999999"]) == 1


def _reference(store, f):
    """The window's complete records, read one by one (no window query): what the analytics must agree with."""
    from db.queries import load_record

    with store.engine.connect() as conn:
        rows = find_runs(conn, f)
        return [(r, load_record(conn, r["run_id"])) for r in rows]


def test_window_queries_agree_with_the_records(day):
    """value_names, values_in_order, limits_for and the Cpk statistics (LATERAL probes and one-pass var_samp
    on PostgreSQL, joins and two passes on SQLite) give what the records themselves give."""
    from collections import Counter

    from db import chain
    from db import web_queries as wq

    store, _ = day
    ref = _reference(store, DAY1)
    with store.engine.connect() as conn:
        names = wq.value_names(conn, DAY1)
        pts, truncated = wq.values_in_order(conn, DAY1, "parameter", "accel.bias.x", "host", 5)
        all_pts, all_truncated = wq.values_in_order(conn, DAY1, "measurement", "accel.bias.x", None, 1000)
        limits = wq.limits_for(conn, DAY1, "accel.bias.x")
        pstats = parameter_stats(conn, DAY1)
        mstats = measurement_stats(conn, DAY1)
        buckets = wq.yield_buckets(conn, DAY1, "hour")
        total = yields(conn, DAY1)

    expected_names = {("parameter", p.name, p.source, p.unit) for _, rec in ref for p in rec.parameters}
    expected_names |= {("measurement", m.name, None, m.unit) for _, rec in ref for m in rec.measurements}
    assert [(n["table"], n["name"], n["source"], n["unit"]) for n in names] == sorted(
        expected_names, key=lambda n: (n[0] != "parameter", n[1], n[2] or ""))

    def points(table, name, source):
        out = []
        for r, rec in sorted(ref, key=lambda x: (x[0]["started_at"], x[0]["seq"])):
            for v in rec.parameters if table == "parameter" else rec.measurements:
                if v.name == name and (source is None or v.source == source) and v.value is not None:
                    out.append({"at": chain.ts(r["started_at"]), "serial": r["serial"], "attempt": r["attempt"],
                                "run_id": str(r["run_id"]), "value": v.value})
        return out

    expected = points("parameter", "accel.bias.x", "host")
    assert len(expected) > 5 and (pts, truncated) == (expected[-5:], True)
    assert (all_pts, all_truncated) == (points("measurement", "accel.bias.x", None), False)
    seen = Counter((m.low, m.high, m.unit) for _, rec in ref for m in rec.measurements if m.name == "accel.bias.x")
    (low, high, unit), _ = seen.most_common(1)[0]
    assert limits == {"low": low, "high": high, "unit": unit, "limits_vary": len(seen) > 1}

    def check(stats, values_of):
        assert stats
        for s in stats:
            values = values_of(s)
            assert (s["n"], s["min"], s["max"]) == (len(values), min(values), max(values))
            assert s["mean"] == pytest.approx(statistics.fmean(values), rel=1e-12, abs=1e-15)
            if len(set(values)) == 1:
                assert s["sigma"] == 0.0 and s["cpk"] is None
            else:
                assert s["sigma"] == pytest.approx(statistics.stdev(values), rel=1e-9)

    check(pstats, lambda s: [p.value for _, rec in ref for p in rec.parameters
                             if (p.name, p.source) == (s["name"], s["source"])])
    check(mstats, lambda s: [m.value for _, rec in ref for m in rec.measurements
                             if m.name == s["name"] and m.value is not None])
    assert sum(b["units"] for b in buckets) == total["units"]
    assert sum(b["final_pass"] for b in buckets) == total["final_pass"]


def test_sigma_of_values_close_together(store):
    """1.0001 ± 1e-5: a one-pass Σx² would lose σ; var_samp (PostgreSQL) and two passes (SQLite) keep it."""
    values = [1.0001 + 1e-5 * (i % 7 - 3) for i in range(40)]
    for i, v in enumerate(values):
        store.write_run(make_record(f"NTB{i:06d}", "PASS", i, bias=v))
    with store.engine.connect() as conn:
        s = {r["name"]: r for r in measurement_stats(conn, DAY1)}["accel.bias.x"]
        p = {(r["name"], r["source"]): r for r in parameter_stats(conn, DAY1)}[("accel.bias.x", "host")]
    for r in (s, p):
        assert r["n"] == 40 and r["mean"] == pytest.approx(statistics.fmean(values), rel=1e-14)
        assert r["sigma"] == pytest.approx(statistics.stdev(values), rel=1e-8)


def test_cpk_statistics_see_runs_stored_after_the_last_transaction(day):
    """PostgreSQL reuses the window's measurement groups from parameter_stats in measurement_stats, only within
    one transaction: the next transaction on the same connection reads the values again."""
    store, _ = day
    with store.engine.connect() as conn:
        before = {s["name"]: s["n"] for s in measurement_stats(conn, DAY1)}
        conn.rollback()
        store.write_run(make_record("NTA000099", "PASS", 120))
        parameter_stats(conn, DAY1)
        after = {s["name"]: s["n"] for s in measurement_stats(conn, DAY1)}
    assert after["accel.bias.x"] == before["accel.bias.x"] + 1
