"""A station on the in-process world's clock reads in lockstep with it: no wall-clock wait between the world's
blocks and the station's reads (a paced read there made the world wait 20 ms of wall time per block, most of
an 8-unit run's wall time). Counted, not timed: the driver's paced reads and the world's wall-clock polls."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from fixtures.bay import BaySettings, SimBay
from station import clock as clk
from station.devices.unit import ALL_CONTENT, UnitDriver

pytestmark = pytest.mark.timeout(60)
STREAM_S = 5.0  # simulated seconds of streaming, in 100 sleeps on the clock (as the engine's waits do)


async def stream(bay: SimBay, make_clock) -> tuple[dict, list[dict], list[np.ndarray]]:
    """Stream every unit of `bay` for STREAM_S simulated seconds into drivers on `make_clock()`; the world's
    waits over that time, the drivers' link stats and the samples they hold."""
    drivers = [UnitDriver(u.port.path, clock=make_clock()) for u in bay.units]
    try:
        for d in drivers:
            await d.open()
            await d.stream_start(500, ALL_CONTENT)
        firsts = [(await d.status()).tick + 1 for d in drivers]
        before = dict(bay.waits)
        for _ in range(100):  # each a deadline the world stops its block at: a pass, and the readers' turn
            await bay.clock.sleep(STREAM_S / 100)
        waits = {k: bay.waits[k] - before[k] for k in before}
        recs = [d.samples.since(first) for d, first in zip(drivers, firsts, strict=True)]
        return waits, [d.link_stats() for d in drivers], recs
    finally:
        for d in drivers:
            await d.close()


async def test_the_worlds_clock_is_lockstep_and_its_readers_never_wait_on_the_wall_clock():
    assert clk.lockstep(SimBay(BaySettings(units=1)).clock) and not clk.lockstep(clk.WallClock(5.0))
    # as fast as the host allows (speed 1000 is beyond any): the world waits only for its readers
    async with SimBay(BaySettings(units=4, speed=1000.0, seed=3, modbus_port=0)) as bay:
        waits, stats, recs = await stream(bay, lambda: bay.clock)
    assert waits["passes"] >= 100
    assert [s["paced_reads"] for s in stats] == [0] * 4  # every read as soon as the world wrote
    # the world yields to its readers and finds them done: it (almost) never falls back to polling the ports
    # (a 1 ms poll per block, as before, counts one per pass)
    assert waits["polls"] <= waits["passes"] // 10, waits
    for s, r in zip(stats, recs, strict=True):
        assert (s["sample_gaps"], s["crc_errors"]) == (0, 0)
        assert len(r) >= STREAM_S * 500 * 0.9 and np.all(np.diff(r["tick"]) == 1)


async def test_a_reader_on_a_wall_clock_is_paced_and_the_world_polls_for_it():
    """Hardware's reader (paced every 20 ms while a slow stream flows) on the same world: the counts the test
    above relies on do see a wall-clock wait, so its assertions can fail."""
    async with SimBay(BaySettings(units=2, speed=5.0, seed=3, modbus_port=0)) as bay:
        waits, stats, _ = await stream(bay, lambda: clk.WallClock(5.0))
    assert all(s["paced_reads"] > 10 for s in stats), stats
    assert waits["polls"] > waits["passes"] // 10, waits


async def test_the_hosts_computing_between_captures_takes_no_simulated_time(tmp_path):
    """After pass 2 the station computes each unit's case-frame gravity matrix (in the analysis worker) and
    writes it: requests and computing hold the world, so the unit's clock barely moves between its last
    capture and the write, however slow the host. Were the computing not held, the world would run on at up to
    `speed` times its wall time (at speed 20, 50 ms of it is 500 ticks) and the cycle would grow with the load."""
    from station.results import Outcome
    from tests.station.plate import run_sim_plate

    result, _ = await run_sim_plate(tmp_path, 2, 20.0, seed=9127, ideal_fixture=True)
    for slot in result.report.slots:
        assert slot.outcome == Outcome.PASS, (slot.failure_code, slot.failure_message)
        last_capture = max(w.last_tick for w in slot.windows if w.kind == "calibrate")
        assert slot.cal_written_tick is not None
        # the last samples' arrival (a few of the engine's 10 ms waits on the clock), nothing more
        assert slot.cal_written_tick - last_capture <= 100, (slot.cal_written_tick, last_capture)


async def test_exchanges_cost_their_wire_time_and_the_world_never_runs_between_them():
    """A step's exchanges follow each other with only their wire time between them (UNIT_EXCHANGE_S each), even
    while a far deadline would let the world run whole blocks; exchanges on separate links overlap. Before, the
    world ran up to the station's next deadline between two exchanges, so a step's start moved with how often
    the station polled the gimbal."""
    from station.devices.unit_link import UNIT_EXCHANGE_S
    from station.protocol.messages import TICK_HZ

    wire = round(UNIT_EXCHANGE_S * TICK_HZ)
    async with SimBay(BaySettings(units=2, speed=1000.0, seed=3, modbus_port=0)) as bay:
        drivers = [UnitDriver(u.port.path, clock=bay.clock) for u in bay.units]
        far = asyncio.ensure_future(bay.clock.sleep(30.0))  # the world may run 250-sample blocks meanwhile
        try:
            for d in drivers:
                await d.open()
            await drivers[0].status()
            t0 = bay._sample
            for _ in range(10):
                await drivers[0].status()
            assert bay._sample - t0 == 10 * wire, (bay._sample - t0, wire)
            t0 = bay._sample
            await asyncio.gather(drivers[0].status(), drivers[1].status())  # two lines at once
            assert bay._sample - t0 == wire
            t0 = bay._sample
            await asyncio.gather(drivers[0].status(), drivers[0].status())  # one line: one after the other
            assert bay._sample - t0 == 2 * wire
        finally:
            far.cancel()
            for d in drivers:
                await d.close()
