"""`station serve` and the dashboard on a latched gimbal: a separate `station-sim` as the bay's hardware, an
outside Modbus master pressing the e-stop, the station service reporting to a live dashboard over HTTP."""

from __future__ import annotations

import asyncio
import json

import httpx
import pytest
import sqlalchemy as sa

from db.schema import audit_events
from db.store import RecordStore
from station.service.config import load_config
from station.service.service import StationService
from tests.service.helpers import fast_recipe, wait_for
from tests.station.simproc import station_sim
from tests.web.live import live_dashboard, station_token

pytestmark = pytest.mark.timeout(240)
ESTOP = 5
IDEAL_MODEL = {"level_x_deg": 0.0, "level_y_deg": 0.0, "outer_offset_deg": 0.0, "inner_offset_deg": 0.0,
               "nonorth_deg": 0.0, "mounts_deg": {"0": [0.0, 0.0, 0.0], "1": [0.0, 0.0, 0.0]}}


def _config(tmp_path, sim, base: str, token: str):
    recipe = fast_recipe(tmp_path)
    units = ", ".join(f'"{p}"' for p in sim.unit_ports)
    path = tmp_path / "station.toml"
    (tmp_path / "st-x").mkdir()
    with RecordStore(f"sqlite:///{tmp_path / 'st-x' / 'records.sqlite'}") as store:  # the station's own
        # about the e-stop: the bay's ideal fixture, modelled as such by a technician
        store.add_fixture_model("bay-1", IDEAL_MODEL, "tess")
    path.write_text(f'[station]\nname = "st-x"\ndata_dir = "{tmp_path / "st-x"}"\nrecipe = "{recipe}"\n'
                    f'speed = 6.0\nshutdown_grace_s = 0\n'
                    f'[dashboard]\nurl = "{base}"\ntoken = "{token}"\nheartbeat_s = 0.2\n'
                    f'[[bay]]\nname = "bay-1"\ngimbal = "{sim.gimbal_url}"\nunits = [{units}]\n'
                    "fixture_check = false\n")  # the gate has its own test (test_fixture_gate.py)
    return load_config(path)


def _bay(client: httpx.Client) -> dict:
    line = client.get("/api/v1/line").json()
    return next(b for s in line["stations"] if s["station"] == "st-x" for b in s["bays"] if b["bay"] == "bay-1")


async def _command(client: httpx.Client, body: dict) -> httpx.Response:
    return await asyncio.to_thread(client.post, "/api/v1/stations/st-x/bays/bay-1/commands", json=body)


async def _settled(client: httpx.Client, cid: str) -> dict:
    async def get():
        return (await asyncio.to_thread(client.get, f"/api/v1/commands/{cid}")).json()

    for _ in range(300):
        c = await get()
        if c["status"] in ("ok", "failed"):
            return c
        await asyncio.sleep(0.05)
    raise AssertionError(f"command {cid} never settled: {c}")


async def test_serve_refuses_a_latched_gimbal_until_a_technician_resets_it_from_the_dashboard(tmp_path):
    web = RecordStore(f"sqlite:///{tmp_path / 'dashboard.sqlite'}")
    async with station_sim("--units", "2", "--speed", "6", "--seed", "7", "--ideal-fixture") as sim:
        m = sim.master()
        with live_dashboard(web) as (base, _app):
            tokens = {u: web.create_api_token(u, "tests", actor="test") for u in ("tess", "olga", "quinn")}
            clients = {u: httpx.Client(base_url=base, timeout=10, headers={"Authorization": f"Bearer {t}"})
                       for u, t in tokens.items()}
            svc = await StationService(_config(tmp_path, sim, base, station_token(web, "st-x"))).start()
            try:
                olga, tess, quinn = clients["olga"], clients["tess"], clients["quinn"]
                await wait_for(lambda: svc.reports_sent > 0, 30, "the station's first report")
                for axis in ("outer", "inner"):  # the e-stop, pressed from outside while the bay is idle
                    await asyncio.to_thread(m.command, axis, "estop")
                latched = await asyncio.to_thread(m.read_all)

                r = await _command(olga, {"type": "start", "serials": sim_serials(sim)})
                assert r.status_code == 202, r.text
                c = await _settled(olga, r.json()["id"])
                assert c["status"] == "failed", c
                assert "latched" in c["message"] and "outer axis: E-STOP latched, alarm 5 (ESTOP)" in c["message"]
                await wait_for(lambda: _bay(olga)["state"] == "faulted", 20, "the bay to show faulted")
                assert [a["code"] for a in _bay(olga)["alarms"]] == ["GIMBAL_LATCHED"]
                assert await asyncio.to_thread(m.read_all) == latched  # nothing written: still 5, not moved

                r = await _command(olga, {"type": "reset"})  # an operator may not clear a latch
                assert r.status_code == 403, r.text
                r = await _command(tess, {"type": "reset", "reason": "e-stop released, cell clear"})
                assert r.status_code == 202, r.text
                c = await _settled(tess, r.json()["id"])
                assert c["status"] == "ok" and "cleared outer and inner" in c["message"], c
                for reg in (await asyncio.to_thread(m.read_all)).values():
                    assert reg.alarm == 0 and reg.bit("READY") and not reg.bit("ENABLED"), reg
                await wait_for(lambda: _bay(olga)["state"] == "idle", 20, "the bay to take work again")

                # audited twice: the dashboard's request (who, why) and the station's clear (the registers)
                ev = quinn.get("/api/v1/audit", params={"target_table": "bays", "action": "bay.reset"}).json()
                (req,) = ev["events"]
                assert req["actor"] == "tess" and req["target_id"] == "st-x/bay-1"
                assert "cell clear" in json.dumps(req["after"]) and "GIMBAL_LATCHED" in json.dumps(req["before"])
                local = RecordStore(f"sqlite:///{tmp_path / 'st-x' / 'records.sqlite'}")
                with local.engine.connect() as conn:
                    (row,) = conn.execute(sa.select(audit_events)
                                          .where(audit_events.c.action == "bay.reset")).all()
                local.close()
                assert row.actor == "tess"
                assert json.loads(row.after)["cleared"] is True
                assert [a["alarm_code"] for a in json.loads(row.before)["gimbal"]] == [ESTOP, ESTOP]

                r = await _command(olga, {"type": "start", "serials": sim_serials(sim)})
                assert r.status_code == 202, r.text
                c = await _settled(olga, r.json()["id"])
                assert c["status"] == "ok", c  # cleared by a person: plates start again
            finally:
                await svc.shutdown(grace_s=0)
                for c in clients.values():
                    c.close()
                m.close()
    web.close()


def sim_serials(sim) -> list[str]:
    return [u["serial"] for u in sim.endpoints["units"]]
