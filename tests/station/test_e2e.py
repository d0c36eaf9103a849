"""End to end: the station calibrates simulated plates over real ptys and a real Modbus TCP socket."""

import asyncio

import numpy as np
import pytest

from db.store import RecordStore
from fixtures.unit.calset import CalSet
from station.cli.analyze import analyze_command
from station.recording.layout import PLATE_TOPICS, UNIT_TOPICS
from station.recording.reader import read_run
from station.results import Outcome
from tests.station.plate import at_step, run_sim_plate


def outcomes(result):
    return [(s.outcome, s.failure_code) for s in result.report.slots]


def seed_previous(bay):
    """Give every unit a distinctive stored calibration, so 'keeps its previous calibration' means something."""
    for i, unit in enumerate(bay.units):
        cal = unit.nvm.cal.copy()
        cal.gyro_bias = np.array([0.123 + i, -0.456])
        cal.accel_scale = np.array([1.01, 0.99, 1.002])
        unit.nvm.cal = cal
        unit.firmware.ram = cal.copy()


def same_cal(a: CalSet, b: CalSet) -> bool:
    return a.same_as(b)


def layout_watch(found: dict):
    """An observer: each descriptor's name -> (its keys are the layout's, the event keys it was not declared
    with). The recorder writes only declared keys, so an undeclared one would be lost from the recording."""

    def start(bus) -> asyncio.Task:
        sub = bus.subscribe("layout-watch")

        async def watch():
            described = {}
            async for doc in sub:
                if doc.kind == "descriptor":
                    name = doc.name.split("/")[-1] if doc.name.startswith("unit/") else doc.name
                    expected = UNIT_TOPICS.get(name) if doc.name.startswith("unit/") else PLATE_TOPICS.get(name)
                    described[doc.uid] = doc
                    found[doc.name] = [doc.data_keys == expected, set()]
                elif doc.kind == "event_page":
                    d = described[doc.descriptor]
                    found[d.name][1] |= set(doc.data) - set(d.data_keys)

        return asyncio.create_task(watch())

    return start


async def test_plate_of_eight_good_units_all_pass(tmp_path):
    store = RecordStore(f"sqlite:///{tmp_path}/records.sqlite")
    layout: dict = {}
    result, bay = await run_sim_plate(tmp_path, units=8, speed=10, seed=3, writer=store,
                                      observers=[layout_watch(layout)])
    assert outcomes(result) == [(Outcome.PASS, None)] * 8, [s.failure_message for s in result.report.slots]
    assert result.report.exit_status == "success"
    # the default fixture is realistic (drawn from the seed: sim-3); with no model yet it was characterised
    # first, stored, and every unit calibrated in its case frame with it
    assert store.latest_fixture_model("sim-3")["version"] == 1
    assert {s.notes[0] for s in result.report.slots} == {"fixture model v1 from records store (sim-3)"}
    # the stored calibration is what was computed, and close to the truth
    for slot, unit in zip(result.report.slots, bay.units, strict=True):
        truth = bay.truth(unit.serial)
        stored = unit.nvm.cal
        np.testing.assert_allclose(stored.gyro_bias, truth["gyro_bias"], atol=0.05)
        np.testing.assert_allclose(stored.accel_bias, truth["accel_bias"], atol=1.5e-3)
        names = {m.name for m in slot.measurements}
        assert {"readback.match", "verify.level.roll_err", "agree.gyro.bias.x", "noise.accel"} <= names
        assert all(m.outcome == "PASS" for m in slot.measurements)
    # every attempt is stored, once
    assert len(result.stored) == 8 and len({s.run_id for s in result.stored}) == 8
    assert store.verify().ok if hasattr(store.verify(), "ok") else store.verify()
    store.close()
    # the recording reads back completely, every channel has a schema, and analysis reproduces the run
    run = read_run(result.mcap_path)
    assert not run.truncated and run.start and run.stop
    io = run.topics["io"]  # every command and every answer, per unit
    assert {"CALIBRATE", "ACK", "CAL_RESULT", "SAVE", "GET_CAL", "CAL_DATA"} <= set(io["frame"])
    sent = [f for f, d in zip(io["frame"], io["direction"], strict=True) if d == "tx"]
    assert sent.count("CALIBRATE") >= 8 * 16
    assert analyze_command(str(result.mcap_path), json_out=True) == 0
    # every stream the engine emits is the layout's, and no event carries a key its descriptor lacks
    assert {"io", "engine", "steps", "gimbal"} <= set(layout) and len(layout) == 4 + 8 * len(UNIT_TOPICS)
    assert {n: v for n, v in layout.items() if v != [True, set()]} == {}
    for slot in result.report.slots:  # the result names the slot (the reader's fallback for an unscanned one)
        assert [e["slot"] for e in run.events(f"unit/{slot.name}/result")] == [slot.slot]


@pytest.mark.parametrize(("defect", "codes"), [
    ("gyro-bias", {"gyro.bias.x", "gyro.bias.y"}),
    ("dead-axis", {"CAL_AMBIGUOUS"}),
    ("stuck-axis", {"CAL_AMBIGUOUS"}),
    ("noisy", {"noise.accel", "noise.gyro"}),
    ("gyro-scale", {"gyro.scale.x"}),
    ("loose-mount", {"tilt.stability"}),
    ("flaky-link", {"link.frame_error_rate", "link.sample_loss", "LINK_ERRORS"}),
    ("silent", {"NO_RESPONSE"}),
    ("temp-open", {"CAL_SENSOR_FAULT"}),
])
async def test_each_defect_fails_with_its_code_and_the_good_unit_passes(tmp_path, defect, codes):
    result, _ = await run_sim_plate(tmp_path, units=2, speed=20, seed=5, defects={"1": defect}, ideal_fixture=True)
    (bad, bad_code), (good, good_code) = outcomes(result)
    assert bad in (Outcome.FAIL, Outcome.ERROR)
    assert bad_code in codes, result.report.slots[0].failure_message
    assert (good, good_code) == (Outcome.PASS, None), result.report.slots[1].failure_message


async def test_estop_mid_run_aborts_with_the_gimbal_stopped_and_calibrations_kept(tmp_path):
    captured = {}

    def press(bay):
        def go():
            bay.gimbal.estop()  # the button on the fixture, not a command from the station
            captured["pressed"] = bay.clock.now()
        return at_step(20, go)
    press.wants_bay = True

    def before(bay):
        seed_previous(bay)
        captured["previous"] = [u.nvm.cal.copy() for u in bay.units]

    result, bay = await run_sim_plate(tmp_path, units=3, speed=20, observers=[press], before=before, ideal_fixture=True)
    assert outcomes(result) == [(Outcome.ABORTED, "ESTOP")] * 3
    for axis in (bay.gimbal.outer, bay.gimbal.inner):
        assert axis.state()[1] == 0.0  # not moving
    for unit, prev in zip(bay.units, captured["previous"], strict=True):
        assert same_cal(unit.nvm.cal, prev)  # nothing was saved
        assert same_cal(unit.firmware.ram, prev)  # and the previous calibration is active again


async def test_a_unit_whose_link_drops_ends_error_while_the_others_finish(tmp_path):
    def unplug(bay):
        return at_step(20, lambda: bay.units[0].close())
    unplug.wants_bay = True

    result, _ = await run_sim_plate(tmp_path, units=3, speed=20, observers=[unplug], ideal_fixture=True)
    got = outcomes(result)
    assert got[0] == (Outcome.ERROR, "LINK_LOST"), result.report.slots[0].failure_message
    assert got[1:] == [(Outcome.PASS, None)] * 2


async def test_operator_abort_restores_previous_calibration(tmp_path):
    holder = {}

    def abort_obs(bay):
        return at_step(30, lambda: holder["engine"].abort("operator pressed abort"))
    abort_obs.wants_bay = True

    def before(bay):
        seed_previous(bay)
        holder["previous"] = [u.nvm.cal.copy() for u in bay.units]

    import station.runs as runs

    orig = runs.Engine

    class Spy(orig):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            holder["engine"] = self

    runs.Engine = Spy
    try:
        result, bay = await run_sim_plate(tmp_path, units=2, speed=20, observers=[abort_obs], before=before,
                                          ideal_fixture=True)
    finally:
        runs.Engine = orig
    assert outcomes(result) == [(Outcome.ABORTED, "ABORTED")] * 2
    for unit, prev in zip(bay.units, holder["previous"], strict=True):
        assert same_cal(unit.firmware.ram, prev) and same_cal(unit.nvm.cal, prev)


async def test_pause_waits_at_a_checkpoint_and_stop_ends_at_the_next(tmp_path):
    holder, seen = {}, {}

    import station.runs as runs

    orig = runs.Engine

    class Spy(orig):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            holder["engine"] = self

    async def pause_then_stop():
        engine = holder["engine"]
        engine.pause()
        seen["paused_state"] = engine.sm.state.value
        step = engine.step_index
        await asyncio.sleep(0.5)  # paused: the step in hand finishes, the next one waits at its gate
        seen["moved_on"] = engine.step_index > step + 1
        engine.resume()
        engine.stop()

    def obs(bay):
        return at_step(10, pause_then_stop)
    obs.wants_bay = True

    runs.Engine = Spy
    try:
        result, _ = await run_sim_plate(tmp_path, units=1, speed=20, observers=[obs], ideal_fixture=True)
    finally:
        runs.Engine = orig
    assert seen == {"paused_state": "paused", "moved_on": False}
    assert outcomes(result) == [(Outcome.ABORTED, "STOPPED")]
