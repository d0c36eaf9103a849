"""E-stop and alarms as a safety function, against a separate `station-sim` and an outside Modbus master.

Everything about the gimbal is asserted from the drive's own registers, read over raw Modbus: a START, HOME
or ENABLE sent to a latched drive would be refused and turn its alarm register from 5 (ESTOP) into 2
(COMMAND_WHILE_ALARMED); an ALARM RESET would clear it."""

from __future__ import annotations

import asyncio
import json
import time

import pytest
import sqlalchemy as sa

from db.engine import default_url
from db.schema import audit_events, runs
from db.store import RecordStore
from tests.service.helpers import fast_recipe
from tests.station.plate import at_step, ideal_model_file, run_sim_plate
from tests.station.simproc import LoggingProxy, station, station_sim

pytestmark = pytest.mark.timeout(900)  # three runs and five CLI calls; slow on a loaded 2-core machine
ESTOP, DRIVE_FAULT = 5, 7


def _latched(regs, code: int = ESTOP) -> bool:
    return regs.alarm == code and regs.bit("ALARM") and not regs.bit("ENABLED") and not regs.bit("READY")


async def _wait_for_turn(master, run: asyncio.Task, timeout: float = 120.0) -> None:
    """Until the outer axis is on its way round (the x turn), or fail if the run ended first."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if run.done():
            rc, _, err = run.result()
            raise AssertionError(f"the run ended before the x turn: rc {rc}\n{err[-2000:]}")
        r = master.read("outer")
        if r.bit("MOVING") and abs(r.encoder_mdeg) > 60_000:
            return
        await asyncio.sleep(0.003)
    raise AssertionError("no x turn within the timeout")


def _store(tmp_path) -> RecordStore:
    return RecordStore(default_url(str(tmp_path)))


async def test_an_outside_estop_stays_latched_until_a_technician_clears_it(tmp_path):
    recipe = fast_recipe(tmp_path)  # 100 Hz streams: a separate simulator keeps up on a loaded machine
    async with station_sim("--units", "2", "--speed", "10", "--seed", "3", "--ideal-fixture") as sim:
        m = sim.master()
        proxy = await LoggingProxy(sim.host, sim.port).start()  # every write the station sends the drives
        try:
            units = [a for p in sim.unit_ports for a in ("--unit", p)]
            run_args = ("run", "--recipe", str(recipe), "--gimbal", proxy.url, *units, "--speed", "10",
                        "--json", "--data-dir", str(tmp_path), "--fixture-model", ideal_model_file())
            run = asyncio.create_task(station(*run_args))
            await _wait_for_turn(m, run)
            for axis in ("outer", "inner"):
                m.command(axis, "estop")  # mbpoll -r 11 -1 ... 4, from outside the station
            both = time.monotonic()
            halted = m.read_all()
            reads = 0
            while not run.done():  # every look while the station stops and cleans up
                now = m.read_all()
                for axis, r in now.items():
                    assert _latched(r), (axis, r)  # 5 still: no START/HOME/ENABLE was refused, no RESET
                    assert not r.bit("MOVING") and r.encoder_mdeg == halted[axis].encoder_mdeg, (axis, r)
                reads += 1
                await asyncio.sleep(0.01)
            assert reads > 5
            rc, out, err = run.result()
            assert rc == 1, err[-2000:]
            res = json.loads(out)
            assert res["exit_status"] == "abort"
            for u in res["units"]:
                assert u["outcome"] == "ABORTED" and u["failure_code"] == "ESTOP", json.dumps(u)[:1500]
                # the drive's own code is kept in the record
                assert "alarm 5 ESTOP" in u["failure_message"] and "stays latched" in u["failure_message"], u
                assert "outer axis: E-STOP latched, alarm 5 (ESTOP)" in u["failure_message"], u
            after_run = m.read_all()
            assert all(_latched(r) for r in after_run.values()), after_run
            # after the e-stop the station wrote the drives no START, HOME, ENABLE or ALARM RESET. At most a
            # STOP: the station stops an axis it has just read unlatched (the partner of a faulted one), and
            # under load that read can come just before the outside master's ESTOP lands; this drive's alarm
            # register still says 5 (checked above). That a latched axis gets no STOP at all is tested where
            # the timing is the test's own (test_estop_driver.py).
            late = [(round(w[0] - both, 3), *w[1:]) for w in proxy.writes if w[0] > both]
            assert all(w[2:] == (6, 10, [2]) for w in late), (late, halted, after_run, err[-2000:])
            n_writes = len(proxy.writes)

            # a second run on the latched gimbal is refused before anything is written to it
            rc, out, err = await station(*run_args)
            assert rc == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
            assert "latched" in err and "outer axis: E-STOP latched, alarm 5 (ESTOP)" in err, err
            assert "inner axis" in err and "station gimbal clear" in err, err
            assert m.read_all() == after_run  # same registers: nothing moved, nothing reset
            assert len(proxy.writes) == n_writes  # not a single write
            with _store(tmp_path) as store, store.engine.connect() as conn:
                assert conn.execute(sa.select(sa.func.count()).select_from(runs)).scalar_one() == 2

            rc, out, _ = await station("gimbal", "status", "--gimbal", proxy.url)
            assert rc == 1 and "E-STOP latched, alarm 5 (ESTOP)" in out
            # clearing wants a person's yes: without a terminal and without --yes, nothing is written
            rc, _, err = await station("gimbal", "clear", "--gimbal", proxy.url, "--data-dir", str(tmp_path))
            assert rc == 2 and "not confirmed" in err and "Traceback" not in err
            assert m.read_all() == after_run and len(proxy.writes) == n_writes

            rc, out, err = await station("gimbal", "clear", "--gimbal", proxy.url, "--yes", "--json",
                                         "--operator", "tech-tom", "--reason", "cable snag freed",
                                         "--data-dir", str(tmp_path))
            assert rc == 0, err
            cleared = json.loads(out)
            assert cleared["cleared"] and [a["alarm_code"] for a in cleared["before"]] == [ESTOP, ESTOP]
            # ALARM RESET to each latched drive, and nothing else (no ENABLE: the next run enables)
            assert [(w[1], *w[2:]) for w in proxy.writes[n_writes:]] == [(1, 6, 10, [16]), (2, 6, 10, [16])]
            for r in m.read_all().values():
                assert r.alarm == 0 and r.bit("READY") and not r.bit("ESTOP") and not r.bit("ENABLED"), r
            with _store(tmp_path) as store, store.engine.connect() as conn:
                ev = conn.execute(sa.select(audit_events).where(audit_events.c.action == "gimbal.clear")).all()
            assert len(ev) == 1 and ev[0].actor == "tech-tom" and ev[0].target_id == proxy.url
            assert json.loads(ev[0].after)["cleared"] is True and "cable snag" in ev[0].after
            assert json.loads(ev[0].before)["axes"][0]["alarm_code"] == ESTOP

            # cleared by a person: the next run enables the drives and goes through
            rc, out, err = await station(*run_args)
            res = json.loads(out)
            assert res["exit_status"] in ("success", "fail"), err[-2000:]
            assert all(u["outcome"] in ("PASS", "FAIL") for u in res["units"]), res["units"]
            assert not any(r.alarm for r in m.read_all().values())
        finally:
            m.close()
            await proxy.close()


async def test_a_drive_alarm_keeps_its_code_and_refuses_the_next_plate(tmp_path):
    def trip(bay):
        return at_step(20, lambda: bay.gimbal.outer.raise_fault())  # the drive trips mid-recipe
    trip.wants_bay = True

    from fixtures.bay import BaySettings, SimBay
    from station.engine.runner import StationInfo
    from station.fixture_use import FixtureUse
    from station.recipes.compiler import compile_recipe
    from station.runs import BayEndpoints, run_plate

    recipe = fast_recipe(tmp_path)
    result, bay = await run_sim_plate(tmp_path, units=2, speed=10, observers=[trip], recipe=recipe,
                                      ideal_fixture=True)
    for s in result.report.slots:
        assert (s.outcome, s.failure_code) == ("ERROR", "GIMBAL_DRIVE_FAULT"), s.failure_message
        assert "alarm 7 (DRIVE_FAULT)" in s.failure_message and "stays latched" in s.failure_message
    snap = bay.gimbal.outer.snapshot()
    assert snap.alarm == DRIVE_FAULT  # not COMMAND_WHILE_ALARMED: the station sent the drive nothing after
    assert [code for _, code in bay.gimbal.outer.alarm_history] == [DRIVE_FAULT]

    # the engine itself refuses too (defence in depth below the CLI's check): nothing written to the drives
    plan, _ = compile_recipe(recipe)
    async with SimBay(BaySettings(units=1, speed=10, modbus_port=0, ideal_fixture=True)) as bay2:
        bay2.gimbal.inner.raise_fault()
        ep = bay2.endpoints()
        endpoints = BayEndpoints(f"tcp://127.0.0.1:{ep['modbus']['port']}", [ep["units"][0]["port"]])
        res = await run_plate(plan, endpoints, StationInfo(operator="pytest"), tmp_path, time_scale=10,
                              fixture=FixtureUse())
        (slot,) = res.report.slots
        # the gimbal monitor or the engine's own read sees it first: either way the drive's code is named
        assert slot.failure_code in ("GIMBAL_LATCHED", "GIMBAL_DRIVE_FAULT"), slot.failure_message
        assert "inner axis: alarm latched, alarm 7 (DRIVE_FAULT)" in slot.failure_message, slot.failure_message
        assert [code for _, code in bay2.gimbal.inner.alarm_history] == [DRIVE_FAULT]
        assert not bay2.gimbal.outer.snapshot().status & 2  # the clean axis was not enabled either
