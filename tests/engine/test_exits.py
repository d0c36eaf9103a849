"""Every way out of a run, on fake devices: pass, fail, stop, abort, e-stop (operator and button), a drive
fault, a latched gimbal, a crash in a step, cancellation. For each: the report and the units' fates, what the
devices were sent on the way out (park only after a clean end; nothing that moves or re-arms the gimbal after
an e-stop or a fault; every unit that did not pass rebooted to its stored calibration), and the run's documents
in order: start, descriptors before their pages, stop last."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, replace

import pytest

from station.devices.unit import UnitTimeout
from station.engine.devices import Gimbal, Unit
from station.engine.plan import Calibrate, Settle
from station.protocol.messages import CalResult
from station.results import Outcome
from tests.engine.conftest import PLAN, Run, run_engine
from tests.engine.fakes import FakeUnit

ENGINE_TOPICS = ["io", "engine", "steps", "gimbal"]
PARK = [("stop",), ("move", 0.0, 0.0)]


def check_documents(run: Run) -> None:
    """Start first, stop last, one each; every page after its descriptor; the engine's states from start to
    finish; each step begun ends before the next begins (only the one interrupted may not); one result per unit
    described, agreeing with the stop document."""
    kinds = [d.kind for d in run.documents]
    assert kinds[0] == "start" and kinds[-1] == "stop", kinds
    assert kinds.count("start") == kinds.count("stop") == 1
    declared: list[str] = []
    for d in run.documents[1:-1]:
        if d.kind == "descriptor":
            assert d.name not in declared, f"{d.name} declared twice"
            declared.append(d.name)
        else:
            assert d.kind == "event_page", d.kind
            assert d.descriptor in declared, f"a page of {d.descriptor} before its descriptor"
    assert declared[:4] == ENGINE_TOPICS
    states = [(p.data["event"][0], p.data["state"][0]) for p in run.pages("engine")]
    assert states[0] == ("start", "running") and states[-1] == ("finish", "idle"), states
    phases = [(p.data["index"][0], p.data["phase"][0]) for p in run.pages("steps")]
    begun = run.steps_begun()
    assert begun == sorted(set(begun)), "a step began twice or out of order"
    want = [(i, ph) for i in begun for ph in ("begin", "end")]
    assert phases in (want, want[:-1]), phases
    stop = run.stop
    assert stop.run_uid == run.documents[0].run_uid == run.engine.run_uid
    if run.report is not None:
        assert stop.exit_status == run.report.exit_status
    described = [n.split("/")[1] for n in declared if n.startswith("unit/") and n.endswith("/result")]
    for name in described:  # a run cut short gives its units' fates in the stop only
        results = run.pages(f"unit/{name}/result")
        assert len(results) <= 1, f"{name}: {len(results)} result pages"
        if run.report is not None and run.report.exit_status in ("success", "fail"):
            assert len(results) == 1, f"{name}: no result page"
        for page in results:
            assert page.data["outcome"][0] == stop.results[name]["outcome"]
            assert page.data["failure_code"][0] == stop.results[name]["failure_code"]
    assert sorted(stop.results) == sorted(s.name for s in run.engine.slots)


def fates(run: Run) -> dict[str, tuple[str | None, str | None]]:
    return {s.name: (s.outcome, s.failure_code) for s in run.engine.slots}


def after(commands: list[tuple], first: tuple) -> list[tuple]:
    return commands[commands.index(first) + 1:]


def check_units_put_back(run: Run, units: list[FakeUnit], prepared: bool = True) -> None:
    """Every port closed, every stream stopped; a unit that did not pass is rebooted at the end, so its stored
    calibration is active again; one that passed is left as it is."""
    outcome = {s.name: s.outcome for s in run.engine.slots}
    for u in units:
        assert not u.is_open and u.streaming_content is None, u.serial
        if not prepared:
            assert "reboot" not in u.calls and "stream_start" not in u.calls  # only identified: left alone
            continue
        last = len(u.calls) - 1 - u.calls[::-1].index("stream_stop")  # cleanup's first command
        if outcome[u.serial] == Outcome.PASS:
            assert u.calls[last:] == ["stream_stop", "close"], (u.serial, u.calls)
        else:
            assert u.calls[-2:] == ["reboot", "close"] and u.ram == u.nvm, (u.serial, u.calls)


def test_the_fakes_are_the_engines_devices(gimbal, units):
    assert isinstance(gimbal, Gimbal) and all(isinstance(u, Unit) for u in units)


async def test_pass(gimbal, units, clock):
    run = await run_engine(gimbal, units, clock)
    assert run.report.exit_status == "success", run.report.reason
    assert fates(run) == {u.serial: (Outcome.PASS, None) for u in units}
    assert gimbal.commands[0] == ("enable",) and gimbal.commands[-2:] == PARK
    for u in units:
        assert u.calls.count("reboot") == 1 and "save" in u.calls  # the run's own reboot only
        assert u.nvm == u.ram and u.nvm["gyro_bias"] == (0.0, 0.0)  # the new calibration is stored
    names = {m.name: m for m in run.engine.slots[0].measurements}
    assert names["temperature"].value == pytest.approx(25.0) and names["readback.match"].outcome == Outcome.PASS
    assert run.steps_begun() == list(range(len(PLAN.steps)))
    check_units_put_back(run, units)
    check_documents(run)
    samples = run.pages(f"unit/{units[0].serial}/samples")
    assert samples and sum(len(p.time) for p in samples) > 2000  # the stream went into the record


async def test_a_unit_outside_a_limit_fails_alone(gimbal, units, clock):
    units[1].temp_c = 45.0
    run = await run_engine(gimbal, units, clock)
    assert run.report.exit_status == "fail"
    assert fates(run) == {units[0].serial: (Outcome.PASS, None), units[1].serial: (Outcome.FAIL, "temperature")}
    assert "save" not in units[1].calls and units[1].nvm["gyro_bias"] == (0.01, -0.02)  # its old set stays
    assert gimbal.commands[-2:] == PARK
    check_units_put_back(run, units)
    check_documents(run)


async def test_a_unit_that_stores_the_wrong_set_gets_its_previous_calibration_back(gimbal, units, clock):
    units[0].save_corrupts = True
    run = await run_engine(gimbal, units, clock)
    assert run.report.exit_status == "fail"
    assert fates(run)[units[0].serial] == (Outcome.FAIL, "readback.match")
    assert units[0].calls[-6:] == ["stream_stop", "unlock", "set_cal", "save", "reboot", "close"]
    assert units[0].nvm["gyro_bias"] == pytest.approx((0.01, -0.02))  # put back
    check_units_put_back(run, units)
    check_documents(run)


async def test_a_rejected_capture_fails_with_the_units_own_code(gimbal, units, clock):
    units[0].cal_result = CalResult.MOVED  # twice: the engine captures again once
    run = await run_engine(gimbal, units, clock)
    assert fates(run) == {units[0].serial: (Outcome.FAIL, "CAL_MOVED"), units[1].serial: (Outcome.PASS, None)}
    assert units[0].calls.count("calibrate") == 2
    check_units_put_back(run, units)
    check_documents(run)


async def test_a_unit_that_stops_answering_is_an_error_of_that_unit_only(gimbal, units, clock):
    units[0].errors["calibrate"] = UnitTimeout("no answer to CALIBRATE after 3 attempts")
    run = await run_engine(gimbal, units, clock)
    assert run.report.exit_status == "error"
    assert fates(run) == {units[0].serial: (Outcome.ERROR, "NO_RESPONSE"), units[1].serial: (Outcome.PASS, None)}
    assert gimbal.commands[-2:] == PARK  # a unit's error is no reason to leave the gimbal unparked
    check_units_put_back(run, units)
    check_documents(run)


# a stop lets the step in hand finish and ends at the next checkpoint; an abort cuts the step in hand
@pytest.mark.parametrize(("ask", "code", "last_phase"), [("stop", "STOPPED", "end"), ("abort", "ABORTED", "begin")])
async def test_stop_and_abort_end_the_run_and_park(gimbal, units, clock, ask, code, last_phase):
    run = await run_engine(gimbal, units, clock, at={2: lambda e, _t: getattr(e, ask)()})
    assert run.report.exit_status == "abort"
    assert fates(run) == {u.serial: (Outcome.ABORTED, code) for u in units}
    assert run.steps_begun() == [0, 1, 2]  # step 3 (the checkpoint) never begins
    assert [p.data["phase"][0] for p in run.pages("steps")][-1] == last_phase
    assert gimbal.commands[-2:] == PARK
    check_units_put_back(run, units)
    check_documents(run)


async def test_operator_estop_halts_the_gimbal_and_sends_nothing_that_moves_it_again(gimbal, units, clock):
    run = await run_engine(gimbal, units, clock, at={4: lambda e, _t: e.estop()})
    assert run.report.exit_status == "abort"
    assert fates(run) == {u.serial: (Outcome.ABORTED, "ESTOP") for u in units}
    assert ("estop",) in gimbal.commands
    assert after(gimbal.commands, ("estop",)) == [("stop_unlatched", ("outer", "inner"))]
    assert "stays latched" in run.engine.slots[0].failure_message  # the drive's own code is kept in the record
    check_units_put_back(run, units)
    check_documents(run)


async def test_estop_button_on_the_fixture(gimbal, units, clock):
    gimbal.on_move = lambda index: gimbal.press_estop() if index == 2 else None  # during the turn
    run = await run_engine(gimbal, units, clock)
    assert run.report.exit_status == "abort"
    assert fates(run) == {u.serial: (Outcome.ABORTED, "ESTOP") for u in units}
    assert ("estop",) not in gimbal.commands  # the button did it: the station sends no ESTOP of its own
    assert after(gimbal.commands, ("move", 90.0, 0.0)) == [("stop_unlatched", ("outer", "inner"))]
    check_units_put_back(run, units)
    check_documents(run)


async def test_a_drive_fault_during_a_move_leaves_the_gimbal_alone(gimbal, units, clock):
    gimbal.fault_on_move = 2
    run = await run_engine(gimbal, units, clock)
    assert run.report.exit_status == "error"
    assert fates(run) == {u.serial: (Outcome.ERROR, "GIMBAL_DRIVE_FAULT") for u in units}
    assert after(gimbal.commands, ("move", 90.0, 0.0)) == [("stop_unlatched", ("outer", "inner"))]
    check_units_put_back(run, units)
    check_documents(run)


async def test_a_latched_gimbal_refuses_the_plate_before_anything_moves_or_changes(gimbal, units, clock):
    gimbal.latch("inner", "FOLLOWING_ERROR")
    run = await run_engine(gimbal, units, clock)
    assert run.report.exit_status == "error"
    assert fates(run) == {u.serial: (Outcome.ERROR, "GIMBAL_LATCHED") for u in units}
    assert gimbal.commands == [("stop_unlatched", ("outer", "inner"))]  # no ENABLE, no move, no ALARM RESET
    assert run.steps_begun() == []
    check_units_put_back(run, units, prepared=False)
    check_documents(run)


async def test_a_crash_in_a_step_ends_the_run_as_an_error_and_cleans_up(gimbal, units, clock):
    """A bug (not a fault the gimbal reported) ends the run ERROR; cleanup reads the gimbal, finds it clear and
    parks it, as after any end the drives do not object to (today's rule: only an e-stop or a fault, or a drive
    that reads latched, leaves it where it is)."""
    gimbal.crash_on_move = 2
    run = await run_engine(gimbal, units, clock)
    assert run.report.exit_status == "error"
    assert fates(run) == {u.serial: (Outcome.ERROR, "STEP_CRASH") for u in units}
    assert "RuntimeError: gimbal driver bug" in run.report.reason
    assert ("move", 90.0, 0.0) not in gimbal.commands and gimbal.commands[-2:] == PARK
    check_units_put_back(run, units)
    check_documents(run)


@dataclass(frozen=True)
class Dance:
    """A step kind the engine has no executor for (a recipe compiled by a newer station, say)."""

    label: str = "dance"


async def test_a_step_the_engine_cannot_execute_is_a_crash(gimbal, units, clock):
    plan = replace(PLAN, steps=(Settle(0.1), Dance(), Calibrate("gyro-bias")))
    run = await run_engine(gimbal, units, clock, plan=plan)
    assert fates(run) == {u.serial: (Outcome.ERROR, "STEP_CRASH") for u in units}
    assert "no executor for Dance" in run.report.reason
    assert not any("calibrate" in u.calls for u in units)
    check_units_put_back(run, units)
    check_documents(run)


async def test_cancellation_cleans_up_records_the_stop_and_propagates(gimbal, units, clock):
    run = await run_engine(gimbal, units, clock, at={2: lambda _e, task: task.cancel()})
    assert isinstance(run.raised, asyncio.CancelledError) and run.report is None
    assert fates(run) == {u.serial: (Outcome.ABORTED, "CANCELLED") for u in units}
    assert run.stop.exit_status == "abort" and "cancelled" in run.stop.reason
    assert gimbal.commands[-2:] == PARK
    check_units_put_back(run, units)
    check_documents(run)


async def test_a_gimbal_read_cancelled_in_preflight_cancels_the_run_as_a_units_does(gimbal, units, clock):
    """Preflight's gimbal read comes back from its gather as an exception only when it was cancelled (it returns
    its own failures as refusals): the run is cancelled, as when a unit's preflight is, not crashed on it."""
    read, reads = gimbal.read, []

    async def cancelled_first(*args, **kw):
        reads.append(1)
        if len(reads) == 1:
            raise asyncio.CancelledError
        return await read(*args, **kw)

    gimbal.read = cancelled_first
    run = await run_engine(gimbal, units, clock)
    assert isinstance(run.raised, asyncio.CancelledError) and run.report is None
    assert fates(run) == {u.serial: (Outcome.ABORTED, "CANCELLED") for u in units}
    assert run.steps_begun() == []
    check_documents(run)


async def test_pause_holds_at_the_checkpoint_until_resumed(gimbal, units, clock):
    held: list[tuple] = []

    async def pause_then_resume(engine, _task):
        engine.pause()
        for _ in range(200):  # the calibration (2 s) ends, then the run comes to the checkpoint (step 3)
            if engine.step_index == 3:
                break
            await clock.sleep(0.1)
        await clock.sleep(3.0)  # and stays there, paused
        held.append((engine.step_index, engine.sm.state.value, len(gimbal.commands)))
        engine.resume()

    run = await run_engine(gimbal, units, clock, at={2: pause_then_resume})
    assert run.report.exit_status == "success", run.report.reason
    assert held == [(3, "paused", 3)]  # enable and two moves: the turn (step 4) not begun
    states = [p.data["state"][0] for p in run.pages("engine")]
    assert states == ["running", "paused", "running", "idle"]
    check_documents(run)
