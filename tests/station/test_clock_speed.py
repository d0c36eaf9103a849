"""`--speed` never changes a result: the in-process world is the station's clock, so the cycle and the
stored parameters are the same at any speed and on a loaded host; only the wall time differs."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

from station.protocol.messages import TICK_HZ
from station.recipes.compiler import compile_recipe
from station.recipes.predict import predict
from station.recording.reader import read_run, unit_recordings
from station.results import Outcome
from tests.station.plate import STANDARD, ideal_model_file, run_sim_plate
from tests.station.test_cli import station

pytestmark = pytest.mark.timeout(900)
SEED = 9127
PREDICTED_S = predict(compile_recipe(STANDARD)[0]).total


def parameters(result) -> dict[str, tuple[float, float | None]]:
    (slot,) = result.report.slots
    assert slot.outcome == Outcome.PASS, (slot.failure_code, slot.failure_message)
    return {f"{p.source}:{p.name}": (p.value, p.sigma) for p in slot.parameters}


def assert_cycle_as_predicted(report) -> None:
    assert abs(report.sim_seconds - PREDICTED_S) <= 0.03 * PREDICTED_S, (report.sim_seconds, PREDICTED_S)


async def test_the_same_seed_gives_the_same_parameters_at_speed_1_5_and_20(tmp_path):
    runs = {}
    for speed in (20.0, 5.0, 1.0):  # speed 1 takes the plan's 90 s of wall time, or more on a loaded host
        result, _ = await run_sim_plate(tmp_path / f"x{speed:g}", 1, speed, seed=SEED, ideal_fixture=True)
        assert_cycle_as_predicted(result.report)
        runs[speed] = (parameters(result), result.report.sim_seconds)
    ref, ref_cycle = runs[1.0]
    assert ref
    for speed in (5.0, 20.0):
        params, cycle = runs[speed]
        assert params.keys() == ref.keys()
        assert abs(cycle - ref_cycle) <= 0.03 * ref_cycle
        z = {}
        for name, (value, _) in ref.items():
            # the unit reports no σ: the host's estimate of the same parameter has it (the matrix the unit stored
            # and read back is the firmware's own in the fixture frame: the host's accel.G)
            bare = name.split(":", 1)[1].replace("accel.G_stored.", "accel.G.")
            sigma = ref.get(f"host:{bare}", (0.0, None))[1]
            assert sigma, name
            z[name] = (params[name][0] - value) / (sigma * 2**0.5)  # the difference of two estimates
        # the runs see the same noise draws, but a capture or a turn may start a few ticks apart, so each
        # difference is at most noise-sized: judged as a family (about 30 parameters per speed), not one by one,
        # which at 3 σ each would fail now and then by chance alone. A speed-dependent bias moves them all.
        worst = max(z, key=lambda k: abs(z[k]))
        rms = (sum(v * v for v in z.values()) / len(z)) ** 0.5
        assert abs(z[worst]) <= 4.5, (speed, worst, z[worst], params[worst], ref[worst])
        assert rms <= 1.5, (speed, rms, sorted(z.items(), key=lambda kv: -abs(kv[1]))[:5])


async def test_a_plate_of_8_at_speed_20_passes_in_the_predicted_cycle_with_simulated_log_times(tmp_path):
    result, _ = await run_sim_plate(tmp_path, 8, 20.0, seed=SEED, ideal_fixture=True)
    rep = result.report
    assert [s.outcome for s in rep.slots] == [Outcome.PASS] * 8, [(s.failure_code, s.failure_message)
                                                                  for s in rep.slots]
    assert_cycle_as_predicted(rep)
    with open(result.mcap_path, "rb") as f:
        times = [m.log_time for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    span = (max(times) - min(times)) / 1e9
    assert abs(span - rep.sim_seconds) < 2.0, (span, rep.sim_seconds)  # simulated seconds, not wall


async def test_busy_loops_on_every_core_slow_the_run_but_not_its_cycle(tmp_path):
    hogs = [subprocess.Popen([sys.executable, "-c", "while 1: pass"]) for _ in range(2)]
    try:
        result, _ = await run_sim_plate(tmp_path, 2, 20.0, seed=SEED, ideal_fixture=True)
    finally:
        for h in hogs:
            h.kill()
            h.wait(timeout=10)
    rep = result.report
    assert [s.outcome for s in rep.slots] == [Outcome.PASS] * 2, [(s.failure_code, s.failure_message)
                                                                  for s in rep.slots]
    assert_cycle_as_predicted(rep)


async def test_against_a_separate_simulator_the_cycle_is_in_the_units_time(tmp_path):
    """station-sim in its own process: the station times its waits, and the cycle, by the units' tick counters."""
    sim = await asyncio.create_subprocess_exec(str(Path(sys.executable).with_name("station-sim")), "--units", "1",
                                               "--speed", "20", "--seed", str(SEED), "--modbus-port", "0",
                                               "--ideal-fixture", stdout=asyncio.subprocess.PIPE)
    try:
        ep = json.loads(await asyncio.wait_for(sim.stdout.readline(), 60))
        rc, out, err = await station("run", "--recipe", str(STANDARD), "--gimbal",
                                     f"tcp://127.0.0.1:{ep['modbus']['port']}", "--unit", ep["units"][0]["port"],
                                     "--speed", "20", "--json", "--no-records", "--data-dir", str(tmp_path),
                                     "--fixture-model", ideal_model_file(), timeout=600)
    finally:
        sim.terminate()
        await sim.wait()
    assert rc == 0, out or err
    res = json.loads(out)
    assert res["units"][0]["outcome"] == "PASS", res["units"][0]
    # the simulator does not wait for the station's requests, so each costs it up to `speed` times its wall
    # time: the cycle is longer than in one process, but it is what the units' own counters say it was
    (rec,) = unit_recordings(read_run(res["mcap"]))
    ticks = rec.samples["tick"]
    streamed = (int(ticks[-1]) - int(ticks[0])) / TICK_HZ
    assert streamed <= res["cycle_time_s"] <= streamed + 5.0, (streamed, res["cycle_time_s"])
