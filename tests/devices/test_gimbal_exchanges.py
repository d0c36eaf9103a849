"""GimbalDriver, request by request, against the register map as docs/gimbal-registers.md states it: the
command bits, the status bits, the alarm codes and the worked example's registers are read from the page
itself, so the driver, its profile and the page cannot drift apart unnoticed."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from pymodbus.exceptions import ModbusIOException

from station.devices.gimbal import GimbalFault, GimbalRequestError
from tests.devices.expected import MODBUS_EXCEPTION, ExchangeError, ExpectedModbus, expected_gimbal

DOC = (Path(__file__).resolve().parents[2] / "docs" / "gimbal-registers.md").read_text()
OUTER, INNER = 1, 2  # unit ids
COMMAND_REG, STATUS_BLOCK = 10, (16, 8)  # registers 16-23: status, alarm, encoder, commanded, velocity


def _section(title: str) -> str:
    return DOC.split(title, 1)[1].split("\n#", 1)[0]


def _rows(title: str) -> list[list[str]]:
    return [[c.strip() for c in line.strip().strip("|").split("|")]
            for line in _section(title).splitlines() if re.match(r"\|\s*\d", line)]


COMMAND = {row[1]: int(row[0]) for row in _rows("### Command register (10)")}  # "ENABLE" -> 32
STATUS_BIT = {row[1]: int(row[0]) for row in _rows("### Status register (16)")}  # "MOVING" -> 2
ALARM = {row[1]: int(row[0]) for row in _rows("### Alarm codes (17)")}  # "FOLLOWING_ERROR" -> 6
WORKED = [int(v) for v in re.search(r"\| value \|([^\n]+)", _section("## Worked example")).group(1).split("|")
          if v.strip()]


def u32(value: int) -> list[int]:  # 32-bit values: two registers, high word first
    value &= 0xFFFFFFFF
    return [value >> 16, value & 0xFFFF]


def status(*bits: str, alarm: str = "NONE", mdeg: int = 0, target: int | None = None) -> list[int]:
    word = sum(1 << STATUS_BIT[b] for b in bits)
    return [word, ALARM[alarm], *u32(mdeg), *u32(mdeg if target is None else target), *u32(0)]


def read(unit: int) -> tuple:
    return ("FC3", unit, *STATUS_BLOCK)


def command(unit: int, name: str) -> tuple:
    return ("FC6", unit, COMMAND_REG, COMMAND[name])


def test_the_page_is_read():
    assert COMMAND["START"] == 1 and COMMAND["ENABLE"] == 32 and STATUS_BIT["IN_POSITION"] == 3
    assert ALARM["ESTOP"] == 5 and len(WORKED) == 11


async def test_enable_writes_the_command_bit_to_each_drive_and_checks_it_took():
    ready = status("READY", "ENABLED", "IN_POSITION")
    async with expected_gimbal([(command(OUTER, "ENABLE"), None), (command(INNER, "ENABLE"), None),
                                (read(OUTER), ready), (read(INNER), ready)]) as drv:
        await drv.enable()


async def test_the_worked_example_move_writes_the_documented_registers_and_polls_to_arrival():
    still = status("READY", "ENABLED", "IN_POSITION")
    exchanges = [
        (read(OUTER), still),  # the driver looks before it moves (a latched drive gets no START)
        (("FC16", OUTER, 0, WORKED), None),  # parameters and START in one write: registers 0-10
        (read(OUTER), status("READY", "ENABLED", "MOVING", mdeg=-15000, target=-37500)),
        (read(OUTER), status("READY", "ENABLED", "IN_POSITION", mdeg=-37500)),
    ]
    async with expected_gimbal(exchanges, poll_s=0.01) as drv:
        move = await drv.move(outer=-37.5, velocity=60.0, accel=120.0)
        arrived = await move.wait()
    assert arrived.outer.position == -37.5 and arrived.outer.arrived
    assert WORKED[:2] == u32(-37500)  # 0xFFFF6D84, as the page says


async def test_a_latched_drive_gets_no_start_and_keeps_its_alarm_code():
    latched = status("ALARM", alarm="FOLLOWING_ERROR", mdeg=1200)
    async with expected_gimbal([(read(OUTER), latched)]) as drv:  # and nothing after it
        with pytest.raises(GimbalFault) as fault:
            await drv.move(outer=10.0)
    assert (fault.value.code, fault.value.name, fault.value.axis) == (6, "FOLLOWING_ERROR", "outer")


async def test_estop_reaches_both_drives():
    async with expected_gimbal([(command(OUTER, "ESTOP"), None), (command(INNER, "ESTOP"), None)]) as drv:
        await drv.estop()


async def test_stop_unlatched_reads_each_axis_and_stops_only_the_clear_one():
    exchanges = [(read(OUTER), status("ESTOP", "ALARM", alarm="ESTOP")),
                 (read(INNER), status("READY", "ENABLED", "MOVING")), (command(INNER, "STOP"), None)]
    async with expected_gimbal(exchanges) as drv:
        assert await drv.stop_unlatched(drv.axes) == ["inner"]


async def test_a_lost_answer_is_asked_again_once_on_a_fresh_connection():
    exchanges = [(read(OUTER), ModbusIOException("no answer")), (read(OUTER), status("READY")),
                 (read(INNER), status("READY"))]
    async with expected_gimbal(exchanges) as drv:
        st = await drv.read()
        client = drv._link.client
    assert st.latched == [] and isinstance(client, ExpectedModbus) and client.connects == 2


async def test_a_modbus_exception_response_is_a_request_error():
    async with expected_gimbal([(read(OUTER), MODBUS_EXCEPTION)]) as drv:
        with pytest.raises(GimbalRequestError):
            await drv.read_axis("outer")


# ---- the harness itself fails when it must -------------------------------------------------------------
async def test_an_unexpected_request_fails():
    with pytest.raises(ExchangeError, match="unexpected request"):
        async with expected_gimbal([(command(OUTER, "ENABLE"), None)]) as drv:
            await drv.stop()


async def test_a_left_over_request_fails():
    with pytest.raises(ExchangeError, match="1 expected exchange"):
        async with expected_gimbal([(command(OUTER, "ESTOP"), None), (command(INNER, "ESTOP"), None)]) as drv:
            await drv.estop("outer")
