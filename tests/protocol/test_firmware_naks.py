"""The simulated firmware's answers to malformed commands, over a real pty with pyserial."""

from __future__ import annotations

import asyncio

import pytest

from fixtures.bay import BaySettings, SimBay
from station.protocol.framing import encode_frame
from station.protocol.messages import (
    UNLOCK_KEY,
    Cmd,
    Identity,
    Nak,
    NakInfo,
    Resp,
    StreamStart,
    pack_u32,
)
from tests.simclient import UnitClient

pytestmark = pytest.mark.timeout(60)

CASES = [
    # (command type, payload, expected NAK reason)
    (Cmd.IDENTIFY, b"\x00", Nak.BAD_LENGTH),
    (Cmd.STATUS, b"\x01\x02", Nak.BAD_LENGTH),
    (Cmd.STREAM_START, b"\xf4\x01", Nak.BAD_LENGTH),
    (Cmd.STREAM_STOP, b"\x00", Nak.BAD_LENGTH),
    (Cmd.CALIBRATE, b"\x00", Nak.BAD_LENGTH),
    (Cmd.SET_CAL, b"\x00" * 96, Nak.BAD_LENGTH),  # length is checked before the lock
    (Cmd.SAVE, b"\x00", Nak.BAD_LENGTH),
    (Cmd.RESET, b"\x00", Nak.BAD_LENGTH),
    (Cmd.REBOOT, b"\x00", Nak.BAD_LENGTH),
    (Cmd.UNLOCK, pack_u32(UNLOCK_KEY)[:3], Nak.BAD_LENGTH),
    (0x42, b"", Nak.UNKNOWN_COMMAND),
    (0x00, b"", Nak.UNKNOWN_COMMAND),
    (Resp.ACK, b"\x01", Nak.UNKNOWN_COMMAND),  # answer codes are not commands
    (0xFF, b"\x01\x02", Nak.UNKNOWN_COMMAND),
    (Cmd.STREAM_START, StreamStart(499, 7).pack(), Nak.BAD_ARG),
    (Cmd.STREAM_START, StreamStart(500, 0).pack(), Nak.BAD_ARG),
    (Cmd.STREAM_START, StreamStart(500, 8).pack(), Nak.BAD_ARG),
    (Cmd.GET_CAL, b"\x02", Nak.BAD_ARG),
    # firmware 1.4.0 answers a wrong-length GET_CAL with BAD_ARG, not BAD_LENGTH (documented inconsistency)
    (Cmd.GET_CAL, b"", Nak.BAD_ARG),
    (Cmd.GET_CAL, b"\x00\x00", Nak.BAD_ARG),
    (Cmd.UNLOCK, pack_u32(UNLOCK_KEY ^ 1), Nak.BAD_ARG),
    (Cmd.SET_CAL, bytes(97), Nak.LOCKED),
]


async def test_malformed_commands_are_naked_with_their_reason() -> None:
    async with SimBay(BaySettings(units=1, speed=20)) as bay:
        client = UnitClient(bay.units[0].port.path)
        try:
            for cmd, payload, reason in CASES:
                reply = await client.request(cmd, payload, timeout=2.0)
                assert reply.type == Resp.NAK, (cmd, payload)
                assert NakInfo.unpack(reply.payload) == NakInfo(int(cmd), int(reason)), (cmd, payload)
            # after all that the unit still answers normally
            assert (await client.identify()).model == "NT-ARS"
        finally:
            client.close()


async def test_bad_crc_gets_no_answer_and_the_link_goes_on() -> None:
    async with SimBay(BaySettings(units=1, speed=20)) as bay:
        client = UnitClient(bay.units[0].port.path)
        try:
            bad = bytearray(encode_frame(Cmd.IDENTIFY, 77))
            bad[-1] ^= 0xFF
            client.ser.write(bytes(bad) + b"\x00\xa5\x5a\x10")  # plus junk ending in a partial header
            await asyncio.sleep(0.2)
            client.pump()
            assert 77 not in client._replies
            reply = await client.request(Cmd.IDENTIFY)
            assert reply.type == Resp.IDENTITY
            assert Identity.unpack(reply.payload).serial == bay.units[0].serial
        finally:
            client.close()
