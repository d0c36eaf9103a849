"""The clock seam: the wall clock, the units' tick clock, and the in-process world as the time master."""

from __future__ import annotations

import asyncio
import math
import time

import pytest

from fixtures.bay import BaySettings, SimBay
from fixtures.clock import LEAD_WALL_S
from station import clock as clk
from station.protocol.messages import TICK_HZ

pytestmark = pytest.mark.timeout(60)


async def test_a_wall_clock_times_out_on_its_scale_but_not_before_the_wall_floor():
    c = clk.WallClock(10.0)
    never = asyncio.get_running_loop().create_future()
    t0 = time.monotonic()
    with pytest.raises(TimeoutError):
        await clk.wait_for(c, never, 1.0)  # 1 s on a 10x clock: 0.1 s wall
    assert 0.08 < time.monotonic() - t0 < 0.6
    t0 = time.monotonic()
    with pytest.raises(TimeoutError):
        await clk.wait_for(c, asyncio.get_running_loop().create_future(), 1.0, min_wall=0.4)
    assert time.monotonic() - t0 >= 0.39
    assert await clk.wait_for(c, asyncio.sleep(0, "done"), 1.0) == "done"


async def test_the_tick_clock_follows_the_units_ticks_and_runs_on_when_they_stop():
    ticks = [None, None]
    c = clk.TickClock(20.0, lambda: ticks, lead_s=0.25, stale_wall_s=0.3)
    ticks[:] = [1000, 5000]  # first sight: the counts are put on the clock where it stands
    t0 = c.now()
    ticks[:] = [1000 + TICK_HZ, 5000 + TICK_HZ // 2]  # unit 0 advanced 1 s, unit 1 0.5 s: the newest counts
    assert c.now() == pytest.approx(t0 + 1.0, abs=0.26)
    await asyncio.sleep(0.1)  # 2 s at 20x, but the ticks say 1 s: the clock leads them by lead_s at most
    assert c.now() <= t0 + 1.0 + 0.25 + 1e-9
    ticks[:] = [0, 5000 + TICK_HZ]  # unit 0 rebooted (its count starts again): put on the clock afresh
    before = c.now()
    ticks[:] = [2 * TICK_HZ, 5000 + TICK_HZ]  # and its new count moves the clock on from there
    assert c.now() == pytest.approx(before + 2.0, abs=0.26)
    before = c.now()
    await asyncio.sleep(0.8)  # no new tick for longer than stale_wall_s: the clock runs on in real time
    assert before + 0.25 + 0.45 < c.now() < before + 0.25 + 1.5  # not at 20x (16 s)
    t1 = c.now()
    await c.sleep(0.2)
    assert c.now() >= t1 + 0.2


@pytest.fixture
async def bay():
    async with SimBay(BaySettings(units=1, speed=20.0, seed=3, modbus_port=0)) as b:
        yield b


async def test_sleepers_wake_when_the_world_reaches_their_deadline(bay):
    for seconds in (0.37, 0.002, 1.5):
        t0 = bay.clock.now()
        await bay.clock.sleep(seconds)
        # the world stopped its block at the deadline and woke the sleeper before going on
        assert bay.clock.now() == pytest.approx(t0 + math.ceil(seconds * TICK_HZ - 1e-6) / TICK_HZ)


async def test_a_host_that_falls_behind_slows_the_world_instead_of_owing_it(bay):
    never = asyncio.get_running_loop().create_future()
    await bay.clock.sleep(0.1)
    before = bay.clock.now()
    # a timeout the 12 s of debt would fire, and the pace's lead and the wall time since never reach
    watchdog = asyncio.ensure_future(clk.wait_for(bay.clock, never, 10.0))
    time.sleep(0.6)  # the event loop is stuck: at 20x that would be 12 s of debt on a wall x speed clock
    t0 = time.monotonic()
    await asyncio.sleep(0.1)
    since = time.monotonic() - t0
    after = bay.clock.now()
    # no catching up: at most the pace's lead and the wall time since (and a block) went by
    assert after - before <= 20.0 * (since + LEAD_WALL_S) + 0.5, (after - before, since)
    assert not watchdog.done()  # so no timeout fired for the stall
    watchdog.cancel()


async def test_a_held_request_takes_no_simulated_time(bay):
    await bay.clock.sleep(0.05)
    with clk.hold(bay.clock):
        t0 = bay.clock.now()
        await asyncio.sleep(0.2)  # 4 s at 20x, were the world running
        assert bay.clock.now() == t0
    with clk.hold(bay.clock, max_wall_s=0.05):  # a hold lapses: a unit that never answers still times out
        t0 = bay.clock.now()
        await asyncio.sleep(0.3)
        assert bay.clock.now() > t0
