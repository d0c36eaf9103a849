"""Queries and exports on a small known production day."""

from __future__ import annotations

import csv
import io
import json
import statistics
from datetime import timedelta

import pytest

from db.cli import main as cli_main
from db.export import export_csv, export_json
from db.queries import RunFilter, failure_pareto, find_runs, measurement_stats, parameter_stats, yields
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
