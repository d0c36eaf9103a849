"""UnitDriver, exchange by exchange, against the golden frames of docs/protocol.md (tests/protocol/golden.py):
the driver must write exactly the golden request bytes and understand exactly the golden answers. Frames the
golden set has at another sequence number are encoded from the golden messages (the codec is held to the
golden bytes by tests/protocol/test_golden.py)."""

from __future__ import annotations

import asyncio
from dataclasses import replace

import pytest

from station.devices.unit import UnitNak
from station.protocol.framing import encode_frame
from station.protocol.messages import CalData, CalResult, Cmd, Content, Nak, Resp
from tests.devices.expected import ExchangeError, ExpectedPort, expected_unit
from tests.protocol.golden import BY_NAME, CAL_DATA, IDENTITY, SAMPLES_ALL, STATUS

ALL = int(Content.RAW | Content.CAL | Content.EULER)


def g(name: str) -> bytes:
    return BY_NAME[name].wire


def ack(seq: int, cmd: Cmd) -> bytes:
    return encode_frame(Resp.ACK, seq, bytes([cmd]))


@pytest.fixture(autouse=True)
def _lock_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("STATION_LOCK_DIR", str(tmp_path))  # the driver's port lock, by name


async def test_bring_up_identify_status_and_stream():
    exchanges = [
        (g("identify"), g("identity")),
        (g("status_req"), g("status")),
        (g("stream_start"), g("ack_stream_start")),
        (None, g("samples_all")),  # the stream, unasked
    ]
    async with expected_unit(exchanges) as drv:
        assert await drv.identify() == IDENTITY
        assert await drv.status() == STATUS
        await drv.stream_start(500, ALL)
        for _ in range(200):  # the reader takes the stream's frame off the port
            if drv.samples.records:
                break
            await asyncio.sleep(0.005)
        got = drv.samples.since(0)
        assert list(got["tick"]) == [1000, 1001]
        for name in SAMPLES_ALL.records.dtype.names:
            assert list(got[name]) == list(SAMPLES_ALL.records[name]), name


async def test_calibrate_asks_status_first_then_takes_the_cal_result_event():
    exchanges = [
        (g("identify"), g("identity")),
        (g("status_req"), g("status")),
        (encode_frame(Cmd.STATUS, 3), encode_frame(Resp.STATUS, 3, STATUS.pack())),  # not BUSY: go on
        (g("calibrate"), g("ack_calibrate")),
        (None, g("cal_result")),
    ]
    async with expected_unit(exchanges) as drv:
        await drv.identify()
        await drv.status()
        assert await drv.calibrate() == BY_NAME["cal_result"].message


async def test_save_path_nak_read_back_unlock_and_reboot():
    ram = CalData(0, CAL_DATA.values)
    exchanges = [
        (g("identify"), g("identity")),
        (g("status_req"), g("status")),
        (g("stream_start"), g("ack_stream_start")),
        (encode_frame(Cmd.STREAM_STOP, 4), ack(4, Cmd.STREAM_STOP)),
        (encode_frame(Cmd.SET_CAL, 5, ram.pack()), g("nak_locked")),  # refused, not retried
        (encode_frame(Cmd.GET_CAL, 6, b"\x00"), encode_frame(Resp.CAL_DATA, 6, ram.pack())),
        (g("get_cal"), g("cal_data")),
        (g("unlock"), ack(8, Cmd.UNLOCK)),
        (g("reboot"), ack(9, Cmd.REBOOT)),
        (None, g("boot")),
    ]
    async with expected_unit(exchanges) as drv:
        await drv.identify()
        await drv.status()
        await drv.stream_start(500, ALL)
        await drv.stream_stop()
        with pytest.raises(UnitNak) as nak:
            await drv.set_cal(ram)
        assert (nak.value.command, nak.value.reason) == (Cmd.SET_CAL, Nak.LOCKED)
        assert (await drv.get_cal(0)).values == (await drv.get_cal(1)).values == CAL_DATA.values
        await drv.unlock()
        assert await drv.reboot() == IDENTITY
        assert drv.boots == 1


async def test_a_lost_answer_to_an_idempotent_command_is_asked_again_with_the_next_seq():
    exchanges = [
        (g("identify"), None),  # lost
        (encode_frame(Cmd.IDENTIFY, 2), encode_frame(Resp.IDENTITY, 2, IDENTITY.pack())),
    ]
    async with expected_unit(exchanges) as drv:
        assert await drv.identify() == IDENTITY
        assert drv.link_stats()["retries"] == 1


async def test_a_lost_ack_to_calibrate_is_settled_by_status_never_by_sending_it_again():
    pending = replace(STATUS, last_result=int(CalResult.PENDING))
    exchanges = [
        (encode_frame(Cmd.STATUS, 1), encode_frame(Resp.STATUS, 1, STATUS.pack())),
        (encode_frame(Cmd.CALIBRATE, 2), None),  # the ACK is lost
        (encode_frame(Cmd.STATUS, 3), encode_frame(Resp.STATUS, 3, pending.pack())),  # capturing: it was received
        (None, g("cal_result")),
    ]
    async with expected_unit(exchanges) as drv:
        assert await drv.calibrate() == BY_NAME["cal_result"].message


# ---- the harness itself fails when it must -------------------------------------------------------------
async def test_an_unexpected_write_fails():
    with pytest.raises(ExchangeError, match="unexpected write a55a00000501"):
        async with expected_unit([(g("identify"), g("identity"))]) as drv:
            await drv.status()  # STATUS where IDENTIFY was expected


async def test_a_left_over_exchange_fails():
    with pytest.raises(ExchangeError, match="1 expected exchange"):
        async with expected_unit([(g("identify"), g("identity")), (g("status_req"), g("status"))]) as drv:
            await drv.identify()


def test_a_write_after_the_last_exchange_fails():
    port = ExpectedPort([])
    with pytest.raises(ExchangeError, match="no exchange left"):
        port.write(g("identify"))
    with pytest.raises(ExchangeError):
        port.finish()  # and the problem is kept, should the driver have swallowed the error
