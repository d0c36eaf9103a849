"""Issue 6's line: two station processes with two simulated bays each, one dashboard process, one
PostgreSQL, all on 127.0.0.1. A batch of 64 goes through; a station killed mid-cycle loses nothing."""

from __future__ import annotations

import collections
import shutil

import pytest
import sqlalchemy as sa

from db.schema import runs
from db.store import RecordStore
from tests.db.pg import login_roles, temp_database
from tests.line.topology import Line, wait_until

pytestmark = [pytest.mark.postgres, pytest.mark.slow, pytest.mark.timeout(900)]


@pytest.fixture
def line(tmp_path):
    with temp_database("line") as url:
        RecordStore(url).close()  # migrated by the owner (here the superuser) before the programs' roles get grants
        with login_roles(url, ("st-a", "st-b")) as roles:  # the dashboard and each station: a role of their own
            ln = Line(tmp_path, url, role_urls=roles)
            try:
                yield ln
            finally:
                ln.close()
                keep = tmp_path.parent / "line-logs"  # the processes' logs survive the tmp dir's rotation
                keep.mkdir(exist_ok=True)
                for log in tmp_path.glob("*.log"):
                    shutil.copy(log, keep / f"{tmp_path.name}-{log.name}")


def central_runs(line: Line) -> dict[str, list[tuple[str, str, str]]]:
    with line.store.engine.connect() as conn:
        rows = conn.execute(sa.select(runs.c.serial, runs.c.outcome, runs.c.station, runs.c.bay)
                            .order_by(runs.c.seq)).all()
    out: dict[str, list] = collections.defaultdict(list)
    for serial, outcome, station, bay in rows:
        out[serial].append((outcome, station, bay))
    return dict(out)


def batch(line: Line, batch_id: str) -> dict:
    return line.api.get(f"/api/v1/batches/{batch_id}").json()


def start_line(line: Line) -> None:
    line.start_dashboard()
    line.start_station("st-a", seed=1)
    line.start_station("st-b", seed=11)
    wait_until(lambda: line.stations_online() == {"st-a", "st-b"}, 300, "both stations online", line)
    bays = {s["station"]: [b["bay"] for b in s["bays"]] for s in line.line()["stations"]}
    assert bays == {"st-a": ["bay-1", "bay-2"], "st-b": ["bay-1", "bay-2"]}


def test_two_stations_two_bays_each_calibrate_a_batch_of_64_with_one_record_per_unit(line):
    start_line(line)
    serials = [f"NTL{i:07d}" for i in range(1, 65)]
    r = line.api.post("/api/v1/batches", json={"serials": serials, "note": "line test"})
    assert r.status_code == 201, r.text
    bid = r.json()["batch_id"]
    wait_until(lambda: batch(line, bid)["counts"]["done"] == 64, 600, "64 units done", line, period=1.0)
    # the records reach the central store through each station's store-and-forward
    wait_until(lambda: sum(map(len, central_runs(line).values())) >= 64, 60, "64 central records", line)
    got = central_runs(line)
    assert sorted(got) == serials
    assert all(len(v) == 1 for v in got.values()), {s: v for s, v in got.items() if len(v) != 1}
    assert all(v[0][0] in ("PASS", "FAIL") for v in got.values())  # verdicts, no station faults
    assert {(v[0][1], v[0][2]) for v in got.values()} == {(s, b) for s in ("st-a", "st-b") for b in ("bay-1", "bay-2")}
    # and the dashboard shows them: each unit's history has its one attempt, the batch says how it ended
    items = batch(line, bid)["items"]
    assert {i["serial"]: i["outcome"] for i in items} == {s: v[0][0] for s, v in got.items()}
    for serial in (serials[0], serials[31], serials[63]):
        hist = line.api.get(f"/api/v1/units/{serial}").json()
        assert len(hist["attempts"]) == 1 and hist["attempts"][0]["outcome"] == got[serial][0][0]
    page = line.api.get("/api/v1/runs", params={"serial": "NTL", "limit": 200}).json()
    assert len(page["items"]) == 64
    summary = line.line()["summary"]
    assert summary["units_today"] >= 64 if "units_today" in summary else summary


def test_a_station_killed_mid_cycle_leaves_the_line_running_and_its_units_are_retested(line):
    start_line(line)
    serials = [f"NTK{i:07d}" for i in range(1, 33)]  # one plate per bay
    bid = line.api.post("/api/v1/batches", json={"serials": serials}).json()["batch_id"]

    def a_mid_cycle():
        st = {s["station"]: s for s in line.line()["stations"]}.get("st-a")
        return st and all(b["state"] == "running" and (b.get("step") or {}).get("index", 0) >= 10 for b in st["bays"])

    wait_until(a_mid_cycle, 120, "st-a's bays mid-cycle", line)
    a_serials = {i["serial"] for i in batch(line, bid)["items"] if i["station"] == "st-a"}
    assert len(a_serials) == 16
    line.kill("st-a")  # SIGKILL: no cleanup, no goodbye
    line.expected_dead = {"st-a"}
    wait_until(lambda: "st-a" not in line.stations_online(), 15, "st-a shown offline", line)
    assert {b["state"] for s in line.line()["stations"] if s["station"] == "st-a" for b in s["bays"]} == {"offline"}
    # st-b carries on and finishes its plates meanwhile
    b_serials = set(serials) - a_serials
    wait_until(lambda: {i["serial"] for i in batch(line, bid)["items"] if i["state"] == "done"} >= b_serials,
               240, "st-b's 16 units done", line, period=1.0)
    line.expected_dead = set()
    line.start_station("st-a", seed=1)
    # at restart st-a records the cut-off units as INTERRUPTED; the queue hands them out again and they are
    # retested (on whichever bay is idle first)
    wait_until(lambda: batch(line, bid)["counts"]["done"] == 32, 400, "all 32 units done", line, period=1.0)
    wait_until(lambda: sum(map(len, central_runs(line).values())) >= 48, 60, "48 central records", line)
    got = central_runs(line)
    for s in b_serials:
        assert len(got[s]) == 1 and got[s][0][0] in ("PASS", "FAIL"), (s, got[s])
    for s in a_serials:
        outcomes = [o for o, _, _ in got[s]]
        assert outcomes[0] == "INTERRUPTED" and outcomes[-1] in ("PASS", "FAIL") and len(outcomes) == 2, (s, got[s])
        assert got[s][0][1] == "st-a"
