"""The gimbal driver's part of the e-stop latch, against the simulated drive pair on a real Modbus TCP socket:
it never sends a latched axis a START, a failed move stops only the unlatched partner, and the technician's
clear is ALARM RESET on the latched axes only (no ENABLE), read back."""

from __future__ import annotations

import asyncio
import os
import pty
import sys
from pathlib import Path

import pytest

from fixtures.clock import SimClock
from fixtures.gimbal import Alarm, Gimbal, GimbalServer
from station.devices.gimbal import GimbalDriver, GimbalFault, GimbalLatched

pytestmark = pytest.mark.timeout(60)
SPEED = 5.0  # wall-paced: at 20 a host stall of tens of ms is most of a simulated second (docs/performance.md)


@pytest.fixture
async def rig():
    gimbal = Gimbal(SimClock(SPEED))
    server = await GimbalServer.start(gimbal, port=0)
    driver = GimbalDriver(f"tcp://127.0.0.1:{server.port}", timeout_s=0.5, retries=0, time_scale=SPEED)
    try:
        await driver.connect()
        yield gimbal, driver
    finally:
        await driver.close()
        await server.stop()


async def test_no_start_reaches_a_latched_axis_and_its_code_stays(rig):
    gimbal, d = rig
    await d.enable()
    gimbal.estop()  # the button
    with pytest.raises(GimbalFault, match="ESTOP"):
        await d.move(outer=10.0, inner=5.0)  # raised before any START is written
    with pytest.raises(GimbalLatched, match=r"outer axis: E-STOP latched, alarm 5 \(ESTOP\)"):
        await d.check_not_latched()
    for axis in (gimbal.outer, gimbal.inner):
        assert axis.snapshot().alarm is Alarm.ESTOP  # not COMMAND_WHILE_ALARMED
        assert [code for _, code in axis.alarm_history] == [Alarm.ESTOP]


async def test_a_faulted_move_stops_the_partner_and_leaves_the_latched_axis_alone(rig):
    gimbal, d = rig
    await d.enable()
    status = await d.move(outer=300.0, inner=-300.0, velocity=60.0)
    async with asyncio.timeout(5):
        while status.progress < 0.05:
            await asyncio.sleep(0.002)
    stops: list[str] = []
    for axis in (gimbal.outer, gimbal.inner):
        orig = axis.stop
        axis.stop = (lambda a=axis, f=orig: (stops.append(a.name), f())[1])
    gimbal.outer.raise_fault(Alarm.DRIVE_FAULT)
    with pytest.raises(GimbalFault, match="DRIVE_FAULT"):
        await asyncio.wait_for(status.wait(), 5)
    assert stops == ["inner"]  # the partner braked; the tripped drive got nothing
    assert gimbal.outer.snapshot().alarm is Alarm.DRIVE_FAULT and not gimbal.inner.snapshot().alarm


async def test_the_clear_resets_only_latched_axes_and_reads_them_back(rig):
    gimbal, d = rig
    await d.enable()
    gimbal.inner.raise_fault(Alarm.DRIVE_FAULT)
    resets: list[str] = []
    for axis in (gimbal.outer, gimbal.inner):
        orig = axis.alarm_reset
        axis.alarm_reset = (lambda a=axis, f=orig: (resets.append(a.name), f())[1])
    before, after = await d.clear_latches()
    assert [a.axis for a in before.latched] == ["inner"] and before.inner.alarm_code == 7
    assert resets == ["inner"] and not after.latched
    assert after.outer.enabled and not after.inner.enabled  # re-arming is the next run's, on a clean drive


async def _clear_at_a_terminal(url: str, answer: str, data_dir) -> tuple[int, str]:
    """`station gimbal clear` with its stdin on a pty (a person at a terminal) typing `answer`."""
    master, slave = pty.openpty()
    try:
        proc = await asyncio.create_subprocess_exec(
            str(Path(sys.executable).with_name("station")), "gimbal", "clear", "--gimbal", url,
            "--data-dir", str(data_dir), stdin=slave, stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.STDOUT)
        os.write(master, answer.encode() + b"\n")
        out, _ = await asyncio.wait_for(proc.communicate(), 60)
        return proc.returncode, out.decode()
    finally:
        os.close(master)
        os.close(slave)


async def test_the_cli_clear_asks_a_person_first(rig, tmp_path):
    gimbal, d = rig
    gimbal.estop()
    url = d.url
    rc, out = await _clear_at_a_terminal(url, "n", tmp_path)
    assert rc == 2 and "not cleared" in out and "E-STOP latched, alarm 5 (ESTOP)" in out, out
    assert gimbal.outer.snapshot().alarm is Alarm.ESTOP and gimbal.inner.snapshot().alarm is Alarm.ESTOP
    rc, out = await _clear_at_a_terminal(url, "y", tmp_path)
    assert rc == 0 and "cleared" in out, out
    assert gimbal.outer.snapshot().alarm is Alarm.NONE and gimbal.inner.snapshot().alarm is Alarm.NONE
