"""Quality analytics API over real records of simulated plates (tests/web/records_data.py): 4 units, 6 runs;
first-pass 2 of 4 (NTA0070003, NTA0070004), final 3 of 4 (NTA0070001 passed its retest)."""

from __future__ import annotations

import statistics

import pytest

from db.stats import cpk as cpk_of
from tests.web import records_data as rd
from tests.web.conftest import session
from tests.web.records_data import BAD_CODE, BAD_UNIT, FAIL_CODE, FAILING

# the records fixtures, used by name
records_data, records_store, records_dashboard, quinn = (rd.records_data, rd.records_store, rd.records_dashboard,
                                                        rd.quinn)
A = "/api/v1/analytics"




def test_analytics_need_analytics_read(records_dashboard):
    base = records_dashboard[0]
    with session(base, "olga") as olga:
        for path in ("/yield", "/pareto", "/cpk", "/names", "/control-chart?name=gyro.bias.x"):
            assert olga.get(A + path).status_code == 403, path
    with session(base, "tess") as tess:  # technicians may
        assert tess.get(A + "/yield").status_code == 200


def test_yield_per_day_and_hour_adds_up_to_the_totals(quinn):
    day = quinn.get(A + "/yield").json()
    assert day["total"]["units"] == 4 and day["total"]["first_pass"] == 2 and day["total"]["final_pass"] == 3
    assert len(day["buckets"]) in (7, 8)  # the last 7 days, in whole UTC days
    for key in ("units", "first_pass", "final_pass"):
        assert sum(b[key] for b in day["buckets"]) == day["total"][key]
    busy = [b for b in day["buckets"] if b["units"]]
    assert busy and all(b["first_pass_yield"] == b["first_pass"] / b["units"] for b in busy)
    assert all(b["first_pass_yield"] is None for b in day["buckets"] if not b["units"])
    hour = quinn.get(A + "/yield", params={"bucket": "hour"}).json()
    assert 168 <= len(hour["buckets"]) <= 169
    assert sum(b["final_pass"] for b in hour["buckets"]) == 3


def test_yield_follows_dispositions(quinn, records_data):
    """A scrap makes a passed unit no longer count as a final pass (the path that looks at units one by one)."""
    run = records_data.run_of("NTA0070003", 1)
    r = quinn.post(f"/api/v1/runs/{run['run_id']}/dispositions",
                   json={"kind": "scrap", "justification": "dropped on the floor after calibration"})
    assert r.status_code == 201
    day = quinn.get(A + "/yield").json()
    assert (day["total"]["first_pass"], day["total"]["final_pass"]) == (2, 2)
    assert sum(b["final_pass"] for b in day["buckets"]) == 2


@pytest.mark.parametrize("params", [
    {"bucket": "week"}, {"since": "2026-01-01T00:00:00Z", "until": "2025-01-01T00:00:00Z"},
    {"since": "2020-01-01T00:00:00Z", "until": "2026-01-01T00:00:00Z"},
    {"bucket": "hour", "since": "2026-01-01T00:00:00Z", "until": "2026-03-01T00:00:00Z"},
    {"since": "not a time"}, {"until": "0001-01-02T00:00:00Z"}, {"since": "9999-12-30T00:00:00Z"}])
def test_yield_refuses_bad_windows(quinn, params):
    assert quinn.get(A + "/yield", params=params).status_code == 422


def test_an_old_window_is_empty(quinn):
    body = quinn.get(A + "/yield", params={"since": "2001-01-01", "until": "2001-01-03"}).json()
    assert body["total"]["units"] == 0 and [b["units"] for b in body["buckets"]] == [0, 0]


def test_pareto(quinn):
    body = quinn.get(A + "/pareto").json()
    assert [(c["code"], c["count"]) for c in body["codes"]] == [(BAD_CODE, 2), (FAIL_CODE, 1)]
    assert body["total"] == 3 and body["codes"][-1]["cumulative"] == pytest.approx(1.0)
    one = quinn.get(A + "/pareto", params={"limit": 1}).json()
    assert len(one["codes"]) == 1 and one["more_codes"] == 1
    assert quinn.get(A + "/pareto", params={"limit": 0}).status_code == 422


def test_names_list_parameters_by_source_and_measurements(quinn):
    names = quinn.get(A + "/names").json()["names"]
    keys = {(n["table"], n["name"], n["source"]) for n in names}
    assert {("parameter", "gyro.bias.x", "unit"), ("parameter", "gyro.bias.x", "host"),
            ("parameter", "accel.G.0.1", "host"), ("measurement", "verify.level.roll_err", None)} <= keys


def test_control_chart_points_in_time_order_with_3_sigma_and_recipe_limits(quinn, records_data):
    r = quinn.get(A + "/control-chart", params={"name": "gyro.bias.x", "source": "unit"})
    assert r.status_code == 200
    c = r.json()
    pts = c["points"]
    assert len(pts) == 6 and [p["at"] for p in pts] == sorted(p["at"] for p in pts)
    values = [p["value"] for p in pts]
    assert c["mean"] == pytest.approx(statistics.mean(values))
    assert c["sigma"] == pytest.approx(statistics.stdev(values))
    assert c["ucl"] == pytest.approx(c["mean"] + 3 * c["sigma"])
    assert c["lcl"] == pytest.approx(c["mean"] - 3 * c["sigma"])
    assert (c["limits"]["low"], c["limits"]["high"]) == (-15.0, 15.0)
    outside = {(p["serial"], p["attempt"]) for p in pts if p["out_of_limits"]}
    assert outside == {(FAILING, 1)}  # the gyro-bias defect
    assert c["cpk"] == pytest.approx(cpk_of(c["mean"], c["sigma"], -15.0, 15.0))
    latest = quinn.get(A + "/control-chart", params={"name": "gyro.bias.x", "limit": 2}).json()
    assert latest["truncated"] and [p["at"] for p in latest["points"]] == [p["at"] for p in pts[-2:]]


def test_control_chart_of_a_measurement_and_of_a_parameter_without_limits(quinn):
    m = quinn.get(A + "/control-chart", params={"name": "verify.level.roll_err", "table": "measurement"}).json()
    assert m["source"] is None and m["n"] == 6 and m["limits"]["high"] == 0.1
    g = quinn.get(A + "/control-chart", params={"name": "accel.G.0.1", "source": "host"}).json()
    assert g["limits"]["low"] is None and g["cpk"] is None and g["ucl"] is not None


@pytest.mark.parametrize("params", [{}, {"name": "no.such"}, {"name": "gyro.bias.x", "source": "nobody"},
                                    {"name": "gyro.bias.x", "limit": 1}, {"name": "gyro.bias.x", "table": "runs"}])
def test_control_chart_bad_input(quinn, params):
    r = quinn.get(A + "/control-chart", params=params)
    assert r.status_code == (404 if params.get("name") == "no.such" else 422)


def test_histogram(quinn):
    h = quinn.get(A + "/histogram", params={"name": "gyro.scale.y", "bins": 5}).json()
    assert sum(h["counts"]) == h["n"] == 6 and len(h["edges"]) == 6
    assert h["edges"][0] <= h["edges"][-1] and (h["limits"]["low"], h["limits"]["high"]) == (0.95, 1.05)
    bad = [p for p in quinn.get(A + "/control-chart", params={"name": "gyro.scale.y"}).json()["points"]
           if p["out_of_limits"]]
    assert {p["serial"] for p in bad} == {BAD_UNIT}
    assert quinn.get(A + "/histogram", params={"name": "gyro.scale.y", "bins": 0}).status_code == 422


def test_cpk_table(quinn):
    body = quinn.get(A + "/cpk").json()
    row = next(r for r in body["parameters"] if (r["name"], r["source"]) == ("gyro.bias.x", "unit"))
    assert row["n"] == 6 and row["cpk"] == pytest.approx(cpk_of(row["mean"], row["sigma"], -15.0, 15.0))
    assert any(r["name"] == "noise.accel" and r["cpk"] is not None for r in body["measurements"])
