"""UnitDriver against the simulated bay over real ptys (and TCP for socket://)."""

from __future__ import annotations

import asyncio
import contextlib
import os
import time
from collections.abc import AsyncIterator

import numpy as np
import pytest

from fixtures.bay import BaySettings, SimBay
from station.devices.unit import UnitDriver, UnitLinkLost, UnitNak, UnitTimeout
from station.protocol.messages import (
    GYRO_LSB_DPS,
    TEMP_LSB_C,
    CalResult,
    CalState,
    Cmd,
    Content,
    Event,
    Nak,
    Resp,
    StatusFlag,
)

pytestmark = pytest.mark.timeout(60)
SPEED = 20
SCALE = 5  # the driver's time_scale: below the bay's speed, so timeouts keep slack on a loaded machine


@contextlib.asynccontextmanager
async def bay_and_driver(speed: float = SPEED, world_clock: bool = False,
                         **kw) -> AsyncIterator[tuple[SimBay, UnitDriver]]:
    settings = {k: kw.pop(k) for k in ("defects", "transport") if k in kw}
    async with SimBay(BaySettings(units=kw.pop("units", 1), speed=speed, **settings)) as bay:
        if world_clock:  # as the station runs a simulated bay: the world's time, the station's patient floors
            kw["clock"] = bay.clock
        else:
            kw.setdefault("time_scale", SCALE)
            # the fine-grained timing tests below want the driver's short floors, not the station's patient ones
            kw.setdefault("min_wall_s", 0.02)
            kw.setdefault("link_min_wall_s", 0.02)
        async with UnitDriver(bay.units[kw.pop("slot", 0)].port.path, **kw) as drv:
            yield bay, drv


async def test_identify_status_get_cal() -> None:
    async with bay_and_driver() as (bay, drv):
        ident = await drv.identify()
        assert (ident.serial, ident.model, ident.firmware) == (bay.units[0].serial, "NT-ARS", "1.4.0")
        st = await drv.status()
        assert st.cal_state == CalState.GYRO_BIAS and st.last_result == CalResult.NONE
        assert st.flags & StatusFlag.NVM_VALID and 1500 < st.temp_centi_c < 4000
        ram, nvm = await drv.get_cal(0), await drv.get_cal(1)
        assert (ram.source, nvm.source) == (0, 1)
        assert ram.values["gyro_scale"] == (1.0, 1.0) and ram.values == nvm.values
        assert drv.link_ok and drv.link_stats()["timeouts"] == 0


async def test_stream_500hz_two_seconds_without_gaps() -> None:
    async with bay_and_driver() as (bay, drv):
        await drv.stream_start(500, int(Content.RAW | Content.CAL | Content.EULER))
        assert drv.streaming
        t0 = (await drv.status()).tick + 1  # the first tick processed after the status answer
        await bay.clock.sleep(2.2)
        await drv.stream_stop()
        recs = drv.samples.window(t0, t0 + 1000)
        assert len(recs) == 1000 and np.all(np.diff(recs["tick"]) == 1)
        assert np.allclose(np.linalg.norm(np.c_[recs["ax"], recs["ay"], recs["az"]], axis=1), 1.0, atol=0.05)
        assert set(recs.dtype.names) >= {"tick", "ax_raw", "temp_raw", "gx", "roll", "pitch"}
        stats = drv.link_stats()
        assert stats["sample_gaps"] == 0 and stats["crc_errors"] == 0 and stats["dropped_bytes"] == 0
        assert len(drv.samples.since(t0)) >= 1000


async def test_stream_rate_validated_locally() -> None:
    async with bay_and_driver() as (_, drv):
        with pytest.raises(ValueError):
            await drv.stream_start(499)
        with pytest.raises(ValueError):
            await drv.stream_start(500, 8)
        await drv.stream_start(25, int(Content.EULER))
        await asyncio.sleep(0.2)
        await drv.stream_stop()
        recs = drv.samples.since(0)
        assert len(recs) > 0 and np.all(np.diff(recs["tick"]) == 20) and recs.dtype.names == ("tick", "roll", "pitch")


async def test_calibrate_first_two_level_steps() -> None:
    async with bay_and_driver() as (_, drv):
        await drv.stream_start(500, int(Content.RAW))
        first = await drv.calibrate()
        assert (first.state, first.result, first.detail, first.count) == (CalState.GYRO_BIAS, CalResult.OK, 0, 1000)
        second = await drv.calibrate()
        assert (second.state, second.result) == (CalState.GYRO_SCALE_START, CalResult.OK)
        st = await drv.status()
        assert st.cal_state == CalState.GYRO_SCALE_TURNS and st.last_state == CalState.GYRO_SCALE_START
        # the capture's samples are in the stream buffer, found by the event's first tick
        cap = drv.samples.window(drv.samples.unwrap(first.first_tick), drv.samples.unwrap(first.first_tick) + 1000)
        assert len(cap) == 1000
        # the new bias is the mean of exactly those samples, temperature-compensated (from RAW: the CAL part
        # of the block in which a capture ends already carries the new bias, see the report)
        ram = await drv.get_cal(0)
        dtemp = cap["temp_raw"] * TEMP_LSB_C - 25.0
        gyro = [cap[f"g{a}_raw"] * GYRO_LSB_DPS - ram.values["gyro_tempco"][i] * dtemp for i, a in enumerate("xy")]
        assert np.allclose(ram.values["gyro_bias"], np.mean(gyro, axis=1), atol=1e-4)
        assert list(drv.cal_results) == [first, second]


async def test_naks_locked_and_incomplete() -> None:
    # the station's patient floors: with 20 ms ones a loaded host lost the NAK's answer, and the read-back
    # that settles a lost answer found RAM already equal to the set, so no NAK was seen
    async with bay_and_driver(min_wall_s=0.5, link_min_wall_s=0.5) as (_, drv):
        cal = await drv.get_cal(0)
        with pytest.raises(UnitNak) as info:
            await drv.set_cal(dict(cal.values, gyro_bias=(0.125, 0.0)))  # not RAM's: a read-back cannot agree
        assert (info.value.command, info.value.reason) == (Cmd.SET_CAL, Nak.LOCKED)
        await drv.unlock()
        changed = dict(cal.values, gyro_bias=(0.5, -0.25))
        await drv.set_cal(changed)
        assert (await drv.get_cal(0)).values["gyro_bias"] == (0.5, -0.25)
        assert (await drv.status()).flags & StatusFlag.RAM_DIRTY
        await drv.calibrate()  # gyro bias step done: the procedure is now half-way
        with pytest.raises(UnitNak) as info:
            await drv.save()
        assert (info.value.command, info.value.reason) == (Cmd.SAVE, Nak.INCOMPLETE)
        await drv.reset()
        st = await drv.status()
        assert st.cal_state == CalState.GYRO_BIAS and st.last_result == CalResult.NONE
        await drv.save()
        assert not (await drv.status()).flags & StatusFlag.RAM_DIRTY


async def test_silent_unit_times_out_and_flags_the_link() -> None:
    changes: list[tuple[bool, str]] = []
    async with bay_and_driver(defects={"1": "silent"}, retries=2, timeout_s=0.3,
                              on_link_change=lambda ok, why: changes.append((ok, why))) as (_, drv):
        t0 = time.monotonic()
        with pytest.raises(UnitTimeout):
            await drv.identify()
        assert time.monotonic() - t0 < 3 * 0.3 / SCALE + 0.5
        assert not drv.link_ok and drv.link_lost.is_set()
        assert drv.link_stats()["timeouts"] == 3 and drv.link_stats()["retries"] == 2
        assert changes[-1][0] is False and "IDENTIFY" in changes[-1][1]


async def test_flaky_link_identify_survives_and_stats_show_errors() -> None:
    async with bay_and_driver(speed=50, defects={"1": "flaky-link"}, retries=5, time_scale=10) as (bay, drv):
        for _ in range(60):
            assert (await drv.identify()).serial == bay.units[0].serial
        await drv.stream_start(500, int(Content.RAW | Content.CAL | Content.EULER))
        loop = asyncio.get_running_loop()
        deadline = loop.time() + 10.0
        while loop.time() < deadline:  # until the link has shown both kinds of damage
            await bay.clock.sleep(5.0)
            s = drv.link_stats()
            if s["crc_errors"] and s["sample_gaps"]:
                break
        await drv.stream_stop()
        s = drv.link_stats()
        assert s["crc_errors"] > 0 and s["sample_gaps"] > 0 and s["gap_events"] > 0
        assert s["timeouts"] == s["retries"]  # every lost answer was retried, and every retry settled it
        assert drv.link_ok


@pytest.mark.parametrize("transport", ["pty", "socket"])
async def test_link_loss_when_the_unit_port_closes(transport: str) -> None:
    lost = asyncio.Event()
    async with bay_and_driver(transport=transport,
                              on_link_change=lambda ok, why: None if ok else lost.set()) as (bay, drv):
        await drv.stream_start(100, int(Content.RAW))
        await asyncio.sleep(0.1)
        assert drv.link_ok
        await bay.units[0].close()
        await asyncio.wait_for(drv.link_lost.wait(), 2.0)
        assert lost.is_set() and not drv.link_ok and not drv.streaming
        with pytest.raises((UnitLinkLost, UnitTimeout)):
            await drv.identify()


async def test_stream_silence_is_link_loss() -> None:
    async with bay_and_driver(link_timeout_s=0.5) as (bay, drv):
        await drv.stream_start(500, int(Content.RAW))
        await asyncio.sleep(0.1)
        bay.units[0].model.defects = frozenset({"silent"})  # the unit stops talking, the port stays open
        await asyncio.wait_for(drv.link_lost.wait(), 2.0)
        assert drv.link_reason == "stream silent"
        bay.units[0].model.defects = frozenset()
        await asyncio.wait_for(_until(lambda: drv.link_ok), 2.0)  # frames again: the link is back


async def _until(cond) -> None:
    while not cond():
        await asyncio.sleep(0.01)


async def test_reboot_waits_for_the_boot_event() -> None:
    async with bay_and_driver() as (bay, drv):
        await drv.unlock()
        await drv.stream_start(500, int(Content.RAW))
        t0 = (await drv.status()).tick
        ident = await drv.reboot()
        assert ident is not None and ident.serial == bay.units[0].serial and drv.boots == 1
        assert not drv.streaming
        st = await drv.status()  # answered at once: the deaf half-second is over
        assert (st.tick - t0) >= 250 and not st.flags & (StatusFlag.UNLOCKED | StatusFlag.STREAMING)


async def test_socket_transport() -> None:
    # a transport test, not a timing one: on the world's clock, a loaded host cannot make the capture "late"
    async with bay_and_driver(transport="socket", world_clock=True) as (bay, drv):
        assert drv.port.startswith("socket://")
        assert (await drv.identify()).serial == bay.units[0].serial
        await drv.stream_start(500, int(Content.CAL))
        t0 = (await drv.status()).tick + 1
        await bay.clock.sleep(1.2)
        await drv.stream_stop()
        assert len(drv.samples.window(t0, t0 + 500)) == 500 and drv.link_stats()["sample_gaps"] == 0
        res = await drv.calibrate()
        assert res.result == CalResult.OK


async def test_false_header_on_a_quiet_line_does_not_hold_the_answer() -> None:
    # junk ending in a plausible header with LEN 1024 would hold the next answer until 1028 more bytes came
    async with bay_and_driver(retries=0, timeout_s=0.3, time_scale=1) as (bay, drv):
        os.write(bay.units[0].port.master, b"\x00\xa5\x5a\x00\x04")
        await asyncio.sleep(0.05)
        assert (await drv.identify()).serial == bay.units[0].serial
        assert drv.link_stats()["stalls"] >= 1


# ---- calibrate when frames are lost: drop chosen frames at the simulated unit's side -------------------
def _drop_outgoing(unit, pred, times: int = 1) -> list[bytes]:
    dropped: list[bytes] = []
    send = unit._send

    def filtered(frames: list[bytes]) -> None:
        keep = []
        for f in frames:
            if len(dropped) < times and pred(f):
                dropped.append(f)
            else:
                keep.append(f)
        send(keep)

    unit._send = filtered
    return dropped


async def test_calibrate_lost_event_recovered_from_status() -> None:
    async with bay_and_driver() as (bay, drv):
        dropped = _drop_outgoing(bay.units[0], lambda f: f[4] == Event.CAL_RESULT)
        res = await drv.calibrate()
        assert len(dropped) == 1
        assert (res.state, res.result, res.detail, res.count) == (CalState.GYRO_BIAS, CalResult.OK, 0, 0)
        assert (await drv.status()).cal_state == CalState.GYRO_SCALE_START


async def test_calibrate_lost_ack_is_not_resent() -> None:
    async with bay_and_driver() as (bay, drv):
        dropped = _drop_outgoing(bay.units[0], lambda f: f[4] == Resp.ACK)
        res = await drv.calibrate()
        assert len(dropped) == 1 and res.result == CalResult.OK and res.count == 1000
        st = await drv.status()
        assert st.cal_state == CalState.GYRO_SCALE_START  # exactly one step, not two


async def test_calibrate_lost_command_is_resent_once() -> None:
    # on the world's clock: the lost command's timeout then spans a fixed number of the unit's ticks (on a
    # scaled wall clock a host's stall let a capture's worth pass, and the driver rightly would not re-send)
    async with bay_and_driver(world_clock=True, min_wall_s=0.02, link_min_wall_s=0.02) as (bay, drv):
        fw = bay.units[0].firmware
        handle, ignored = fw.handle, []

        def deaf_once(frame, *args):
            if frame.type == Cmd.CALIBRATE and not ignored:
                ignored.append(frame)
                return []
            return handle(frame, *args)

        fw.handle = deaf_once
        res = await drv.calibrate()
        assert len(ignored) == 1 and res.result == CalResult.OK
        assert (await drv.status()).cal_state == CalState.GYRO_SCALE_START
