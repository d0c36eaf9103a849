"""End to end (Modbus TCP, a pty, the station's engine): on a fixture that rings after every move, the standard
recipe's model settles give the unit still captures, and the one step whose settle the recipe sets to 0 gets
MOVED from the unit's firmware; the station captures again once (the ring has died away 2 s later) and goes on.
Two rejections in a row would fail the unit with CAL_MOVED; a ring cannot outlast one capture, so it does not."""

from __future__ import annotations

from fixtures.bay import BaySettings, SimBay
from station.engine.runner import StationInfo
from station.fixture_use import from_sim_truth
from station.protocol.messages import CalResult
from station.recipes.compiler import compile_recipe
from station.recording.reader import read_run, unit_recording
from station.runs import BayEndpoints, run_plate
from tests.station.plate import STANDARD

SPEED = 20
SERIAL = "NTR0000001"
# a slow, lightly damped ring on both axes: 0.37° and 11.6 °/s after a stop from 360 °/s², e^-1 in 0.16 s
RINGING = """
[outer]
ring_hz = 5.0
ring_damping = 0.2
ring_compliance = 1.0
[inner]
ring_hz = 5.0
ring_damping = 0.2
ring_compliance = 1.0
"""
ZERO = ('phase = "face-pass1"\nface = "-z"\n', 'phase = "face-pass1"\nface = "-z"\nsettle = 0.0\n')


async def test_a_settle_of_0_gets_moved_and_the_model_settles_do_not(tmp_path):
    text = STANDARD.read_text(encoding="utf-8")
    assert 'settle = "model"' in text and text.count(ZERO[0]) == 1
    recipe = tmp_path / "one-settle-0.toml"
    recipe.write_text(text.replace(*ZERO), encoding="utf-8")
    fixture_file = tmp_path / "ringing.toml"
    fixture_file.write_text(RINGING, encoding="utf-8")
    plan, _ = compile_recipe(recipe)
    settings = BaySettings(units=1, speed=SPEED, seed=5, serials=[SERIAL], modbus_port=0, fixture_file=fixture_file)
    async with SimBay(settings) as bay:
        model = from_sim_truth(bay.fixture.truth())
        assert model.fixture_model().settle_after((360.0, 360.0)) > 0.5  # this ring needs more than the old 0.5 s
        ep = bay.endpoints()
        endpoints = BayEndpoints(f"tcp://127.0.0.1:{ep['modbus']['port']}", [ep["units"][0]["port"]], [SERIAL])
        result = await run_plate(plan, endpoints, StationInfo(operator="pytest"), tmp_path, time_scale=SPEED,
                                 clock=bay.clock, fixture=model)
    (slot,) = result.report.slots
    assert slot.outcome == "PASS", (slot.failure_code, slot.failure_message)
    cal = [w for w in unit_recording(read_run(result.mcap_path), SERIAL).windows if w.kind == "calibrate"]
    moved = [(w.phase, w.face) for w in cal if w.result == CalResult.MOVED]
    assert moved == [("face-pass1", "-z")], [(w.phase, w.face, w.result) for w in cal]
    again = [w.result for w in cal if (w.phase, w.face) == ("face-pass1", "-z")]
    assert again == [CalResult.MOVED, CalResult.OK]  # captured again once, and the ring was gone
    assert len(cal) == 17  # the 16 commands and the one repeat
