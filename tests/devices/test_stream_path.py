"""The stream's cost-cutting paths end to end over real ptys: the driver's paced reads and whole-read decoding
keep every sample and still answer commands; the simulator's batched processing never lets an answer miss
the samples fed before it; the records the driver holds are the firmware's own, byte for byte."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from fixtures.bay import BaySettings, SimBay
from fixtures.unit import sim_unit
from station.devices.unit import ALL_CONTENT, UnitDriver
from station.protocol.framing import FrameParser
from station.protocol.messages import Content, Event
from station.protocol.samples import SampleBlock
from tests.simclient import UnitClient

pytestmark = pytest.mark.timeout(90)


@pytest.mark.parametrize("transport", ["pty", "socket"])
async def test_paced_stream_keeps_every_sample_while_commands_are_answered(transport: str) -> None:
    async with SimBay(BaySettings(units=2, speed=2, seed=3, transport=transport)) as bay:
        drivers = [UnitDriver(u.port.path, time_scale=2) for u in bay.units]
        try:
            for d in drivers:
                await d.open()
                await d.stream_start(500, ALL_CONTENT)
            t0 = [(await d.status()).tick + 1 for d in drivers]
            for _ in range(20):  # commands between stream reads: each answered, none retried
                for d in drivers:
                    await d.status()
                await bay.clock.sleep(0.1)
            await bay.clock.sleep(0.5)
            for d, first in zip(drivers, t0, strict=True):
                recs = d.samples.since(first)
                assert len(recs) >= 1100 and np.all(np.diff(recs["tick"]) == 1)  # >= 2.5 s went by
                s = d.link_stats()
                assert (s["sample_gaps"], s["crc_errors"], s["timeouts"], s["decode_errors"]) == (0, 0, 0, 0)
                assert s["blocks"] > 100  # several blocks a read, decoded together
        finally:
            for d in drivers:
                await d.close()


async def test_driver_holds_the_firmwares_records_byte_for_byte() -> None:
    async with SimBay(BaySettings(units=1, speed=5, seed=4)) as bay:
        unit = bay.units[0]
        sent: list[bytes] = []
        send = unit._send
        unit._send = lambda frames: (sent.extend(frames), send(frames))[1]
        async with UnitDriver(unit.port.path, time_scale=5) as drv:
            await drv.stream_start(250, int(Content.RAW | Content.EULER))
            await bay.clock.sleep(1.5)
            await drv.stream_stop()
            got = drv.samples.since(0)
        blocks = [SampleBlock.unpack(f.payload) for f in FrameParser().feed(b"".join(sent)) if f.type == Event.SAMPLES]
        want = np.concatenate([b.records for b in blocks])
        ticks = np.concatenate([drv.samples.unwrap(b.first_tick) + b.tick_step * np.arange(len(b.records))
                                for b in blocks])
        assert len(got) == len(want) > 300
        assert np.array_equal(got["tick"], ticks) and np.all(np.diff(got["tick"]) == 2)
        for name in want.dtype.names:
            assert np.array_equal(got[name], want[name]), name


async def test_batched_unit_answers_with_every_sample_fed_before_the_command() -> None:
    assert sim_unit.SIM_BATCH > 1  # what this test is about
    async with SimBay(BaySettings(units=1, speed=1, seed=5)) as bay:
        unit = bay.units[0]
        client = UnitClient(unit.port.path)
        try:
            for _ in range(15):
                fed = bay._sample - unit._tick0  # the world's samples fed to the unit so far
                st = await client.status()
                assert st.tick >= fed  # processed up to (at least) the command's arrival, never behind it
                await asyncio.sleep(0.013)
            assert unit._pending_n < sim_unit.SIM_BATCH
        finally:
            client.close()
