"""`station serve` refuses production on a bay whose fixture check is overdue or failed (station/service/
fixture_gate.py), says why on the operator's screen, and lets a technician override it with an audited reset:
through a live dashboard, with the checks in a real records store."""

from __future__ import annotations

import asyncio
import datetime as dt

import httpx
import pytest
import sqlalchemy as sa

from db.schema import audit_events
from db.store import RecordStore
from station.cli.serve import start_sim_bay
from station.service.config import load_config
from station.service.service import StationService
from tests.service.helpers import station_toml, wait_for
from tests.web.live import live_dashboard, station_token

pytestmark = pytest.mark.timeout(240)
FIXTURE = "sim-1"  # the simulated bay's fixture: the realistic one drawn from its seed, 1
# a model of both slots, so the service does not characterise the fixture at start
MODEL = {"level_x_deg": 0.0, "level_y_deg": 0.05, "outer_offset_deg": 0.02, "inner_offset_deg": -0.01,
         "nonorth_deg": 0.01, "mounts_deg": {"0": [0.1, -0.2, 0.3], "1": [0.0, 0.1, 0.0]},
         "reference_units": {"REF1": [0.0, 0.0, 0.0]}}


def _store(path, hours_ago: float = 0.0) -> RecordStore:
    when = dt.datetime.now(dt.UTC) - dt.timedelta(hours=hours_ago)
    return RecordStore(f"sqlite:///{path}", clock=lambda: when)


def _check(path, passed: bool, hours_ago: float) -> None:
    with _store(path, hours_ago) as s:
        version = (s.latest_fixture_model(FIXTURE) or {}).get("version") or s.add_fixture_model(FIXTURE, MODEL, "tess")
        s.add_fixture_check(FIXTURE, version, passed, {"rms_deg": 0.011 if passed else 0.056}, "tess")


def _config(tmp_path, dashboard: str = ""):
    path = station_toml(tmp_path, "st-f", {"bay-1": 2})
    path.write_text(path.read_text() + "fixture_check = true\ncheck_interval_h = 24\n" + dashboard)
    return load_config(path)


def _bay(client: httpx.Client) -> dict:
    line = client.get("/api/v1/line").json()
    return next(b for s in line["stations"] if s["station"] == "st-f" for b in s["bays"] if b["bay"] == "bay-1")


async def _command(client: httpx.Client, body: dict) -> dict:
    r = await asyncio.to_thread(client.post, "/api/v1/stations/st-f/bays/bay-1/commands", json=body)
    assert r.status_code == 202, r.text
    for _ in range(300):
        c = (await asyncio.to_thread(client.get, f"/api/v1/commands/{r.json()['id']}")).json()
        if c["status"] in ("ok", "failed"):
            return c
        await asyncio.sleep(0.05)
    raise AssertionError(f"the command never settled: {c}")


async def test_an_overdue_check_refuses_a_plate_until_a_technician_overrides_it(tmp_path):
    records = tmp_path / "st-f" / "records.sqlite"
    records.parent.mkdir()
    _check(records, passed=True, hours_ago=30.0)  # passed, but 30 h ago: the interval is 24 h
    web = RecordStore(f"sqlite:///{tmp_path / 'dashboard.sqlite'}")
    with live_dashboard(web) as (base, _app):
        tokens = {u: web.create_api_token(u, "tests", actor="test") for u in ("tess", "olga")}
        olga, tess = (httpx.Client(base_url=base, timeout=10, headers={"Authorization": f"Bearer {tokens[u]}"})
                      for u in ("olga", "tess"))
        token = station_token(web, "st-f")
        cfg = _config(tmp_path, f'[dashboard]\nurl = "{base}"\ntoken = "{token}"\nheartbeat_s = 0.2\n')
        svc = await StationService(cfg, sim_factory=start_sim_bay).start()
        try:
            await wait_for(lambda: svc.reports_sent > 0, 30, "the station's first report")
            # the operator's screen shows why before anyone tries
            bay = await wait_for(lambda: (b := _bay(olga))["state"] == "faulted" and b, 20, "the bay to fault")
            assert [a["code"] for a in bay["alarms"]] == ["FIXTURE_CHECK_DUE"]
            assert "last checked 30.0 h ago" in bay["alarms"][0]["message"]
            # the dashboard refuses the plate itself: the station reports the bay faulted, with the reason
            r = await asyncio.to_thread(olga.post, "/api/v1/stations/st-f/bays/bay-1/commands",
                                        json={"type": "start", "serials": ["NTQ0000001", "NTQ0000002"]})
            assert r.status_code == 409 and "faulted" in r.text, r.text
            assert svc.bays["bay-1"].task is None  # nothing started

            reset = await _command(tess, {"type": "reset", "reason": "reference unit at calibration lab"})
            assert reset["status"] == "ok" and "fixture check overridden until" in reset["message"], reset
            await wait_for(lambda: _bay(olga)["state"] == "idle", 20, "the bay to take work again")
            go = await _command(olga, {"type": "start", "serials": ["NTQ0000001", "NTQ0000002"]})
            assert go["status"] == "ok", go
            await _command(olga, {"type": "abort", "reason": "test over"})
            await wait_for(lambda: svc.bays["bay-1"].state == "idle", 60, "the aborted run to clean up")
        finally:
            await svc.shutdown(grace_s=0)
    with RecordStore(f"sqlite:///{records}") as s, s.engine.connect() as conn:
        q = sa.select(audit_events).where(audit_events.c.action == "bay.fixture_override")
        ev = conn.execute(q).mappings().all()
    assert len(ev) == 1 and ev[0]["actor"] == "tess"
    web.close()


async def test_a_failed_check_refuses_until_a_passing_one_is_recorded(tmp_path, monkeypatch):
    monkeypatch.setattr("station.service.fixture_gate.CACHE_S", 0.0)
    records = tmp_path / "st-f" / "records.sqlite"
    records.parent.mkdir()
    _check(records, passed=False, hours_ago=1.0)
    svc = await StationService(_config(tmp_path), sim_factory=start_sim_bay).start()
    try:
        ack = await svc.execute({"id": "a", "type": "start", "bay": "bay-1", "serials": ["NTQ0000001"]})
        assert not ack["ok"] and "failed its last check (residual RMS 0.056°)" in ack["message"], ack
        assert [a["code"] for a in svc.bays["bay-1"].alarms] == ["FIXTURE_CHECK_FAILED"]
        _check(records, passed=True, hours_ago=0.0)  # `station fixture check`, from another process
        await wait_for(lambda: svc.bays["bay-1"].state == "idle", 10, "the bay to clear by itself")
        ack = await svc.execute({"id": "b", "type": "start", "bay": "bay-1", "serials": ["NTQ0000001"]})
        assert ack["ok"], ack
        await svc.execute({"id": "c", "type": "abort", "bay": "bay-1"})
        await wait_for(lambda: svc.bays["bay-1"].state == "idle", 60, "the aborted run to clean up")
    finally:
        await svc.shutdown(grace_s=0)


def test_the_gate_is_on_for_hardware_bays_and_off_for_simulated_ones_by_default(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('[station]\nname = "s"\n[[bay]]\nname = "hw"\ngimbal = "tcp://127.0.0.1:1"\nunits = ["/dev/x"]\n'
                    '[[bay]]\nname = "sim"\nsim = { units = 1 }\n[[bay]]\nname = "sim2"\nsim = { units = 1 }\n'
                    'fixture_check = true\ncheck_interval_h = 8\n')
    hw, sim, sim2 = load_config(path).bay
    assert hw.fixture_check_required and not sim.fixture_check_required and sim2.fixture_check_required
    assert hw.check_interval_h == 24 and sim2.check_interval_h == 8
