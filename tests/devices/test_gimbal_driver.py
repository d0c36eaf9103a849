"""The station's gimbal driver against the simulated gimbal on a real Modbus TCP socket (and RTU on a pty).

The driver runs with time_scale = the simulation's speed, so its timeouts and reported durations are in
simulated seconds.
"""

from __future__ import annotations

import asyncio
import copy
import time

import pytest

from fixtures.clock import SimClock
from fixtures.gimbal import NT_DRIVE_PROFILE, AxisSettings, Gimbal, GimbalServer
from station.devices.gimbal import (
    DEFAULT_DRIVE_PROFILE,
    DriveProfile,
    GimbalDriver,
    GimbalFault,
    GimbalLinkError,
    MoveInterrupted,
    MoveTimeout,
)
from station.devices.gimbal_profile import DriveMotion
from station.motion_limits import trapezoid_time

pytestmark = pytest.mark.timeout(30)

# a wall-paced clock: a host's stall costs SPEED times its length in simulated time. At 20 a 30 ms stall under
# two busy loops made a move's arrival 0.6 s late; at 5 it takes 120 ms
SPEED = 5.0
WALL = 5.0  # wall-clock bound on any single wait in these tests


class Bay:
    def __init__(self, gimbal: Gimbal, server: GimbalServer, driver: GimbalDriver) -> None:
        self.gimbal, self.server, self.driver = gimbal, server, driver


@pytest.fixture
async def bay():
    gimbal = Gimbal(SimClock(SPEED))
    server = await GimbalServer.start(gimbal, port=0)
    driver = GimbalDriver(f"tcp://127.0.0.1:{server.port}", timeout_s=0.5, retries=0, time_scale=SPEED)
    try:
        await driver.connect()
        yield Bay(gimbal, server, driver)
    finally:
        await driver.close()
        await server.stop()


async def wait(status):
    async with asyncio.timeout(WALL):
        return await status.wait()


async def until(pred, wall_s=WALL):
    async with asyncio.timeout(wall_s):
        while not pred():
            await asyncio.sleep(0.001)


# ---- the profile as data ------------------------------------------------------------------------------
def test_default_profile_is_the_documented_map():
    assert DriveProfile.from_dict(NT_DRIVE_PROFILE) == DEFAULT_DRIVE_PROFILE
    s = AxisSettings()
    assert DEFAULT_DRIVE_PROFILE.motion == DriveMotion(s.max_velocity, s.max_accel, s.max_decel, s.home_velocity, 0.0)


def test_profile_from_toml_and_codec():
    text = """
    [drive]
    name = "other"
    scale = 100
    word_order = "low_first"
    units = { outer = 5, inner = 7 }
    operations = { absolute = 1 }
    commands = { start = 1, stop = 2, estop = 4, home = 8, alarm_reset = 16, enable = 32, disable = 64 }
    status_bits = { ENABLED = 0, MOVING = 1, IN_POSITION = 2, ALARM = 3, ESTOP = 4 }
    alarm_codes = { NONE = 0, OOPS = 9 }
    motion = { max_velocity = 90.0 }
    [drive.fields]
    target = [0, "int32"]
    velocity = [2, "uint32"]
    accel = [4, "uint32"]
    decel = [6, "uint32"]
    operation = [8, "uint16"]
    command = { address = 10, type = "uint16" }
    status = [16, "uint16"]
    alarm = [17, "uint16"]
    encoder = [18, "int32"]
    commanded = [20, "int32"]
    velocity_actual = [22, "int32"]
    """
    p = DriveProfile.from_toml(text, "drive")
    assert p.units == {"outer": 5, "inner": 7} and p.motion.max_velocity == 90.0
    assert p.encode(-37500, "int32") == [0x6D84, 0xFFFF]
    assert DEFAULT_DRIVE_PROFILE.encode(-37500, "int32") == [0xFFFF, 0x6D84]
    assert p.decode([0x6D84, 0xFFFF], "int32") == -37500
    assert p.alarm_name(9) == "OOPS" and p.alarm_name(3) == "ALARM_3"
    with pytest.raises(ValueError, match="lacks"):
        DriveProfile.from_dict({**NT_DRIVE_PROFILE, "commands": {"start": 1}})


def test_trapezoid_time_matches_the_worked_example():
    assert trapezoid_time(37.5, 60.0, 120.0, 360.0) == pytest.approx(0.958, abs=1e-3)
    assert trapezoid_time(20.0, 60.0, 120.0, 360.0) == pytest.approx(2 / 3)  # exactly reaches 60 °/s


def test_bad_url():
    with pytest.raises(ValueError):
        GimbalDriver("http://127.0.0.1:502")


# ---- motion -------------------------------------------------------------------------------------------
async def test_enable_move_wait_arrives_in_the_predicted_time(bay):
    d = bay.driver
    st = await d.read()
    assert st.outer.ready and not st.outer.enabled and st.outer.in_position and st.outer.alarm_name == "NONE"
    await d.enable()
    assert (await d.read_axis("inner")).enabled
    status = await d.move(outer=-37.5, inner=20.0, velocity=60.0, accel=120.0)
    assert not status.done
    final = await wait(status)
    assert status.done and status.success and status.exception is None and status.progress == 1.0
    assert final.outer.position == pytest.approx(-37.5, abs=0.01)
    assert final.inner.position == pytest.approx(20.0, abs=0.01)
    assert bay.gimbal.outer.position() == pytest.approx(-37.5, abs=1e-6)
    # The documented 0.958 s, plus polling latency (poll interval 0.05 simulated s, plus a loaded machine).
    assert 0.95 <= status.elapsed_s <= 0.958 + 2.0, status.elapsed_s


async def test_a_long_move_is_polled_at_the_cruise_rate_until_it_is_due(bay, monkeypatch):
    # the arrival needs the short poll, the cruise does not: each poll is a Modbus exchange per axis and, in a
    # simulated bay, a stop of the world (station/devices/gimbal_move.py CRUISE_POLL_S)
    from station.devices import gimbal_move

    d = bay.driver
    await d.enable()
    reads = []
    real_read_axis = d.read_axis

    async def counted(axis):
        reads.append(d.clock.now())
        return await real_read_axis(axis)

    monkeypatch.setattr(d, "read_axis", counted)
    status = await d.move(outer=150.0, velocity=30.0, accel=60.0)  # 5.5 s of drive time
    t0 = d.clock.now()
    await wait(status)
    due = trapezoid_time(150.0, 30.0, 60.0, 60.0)
    cruise = [t - t0 for t in reads if t - t0 < due - 2 * d.poll_s]
    assert 0 < len(cruise) <= due / gimbal_move.CRUISE_POLL_S + 2, cruise  # at 0.05 s it was ~100
    assert status.elapsed_s <= due + 0.5, status.elapsed_s  # still found on arrival (wall-paced clock: slack)


async def test_relative_moves_add_to_the_target(bay):
    d = bay.driver
    await d.enable()
    await d.move_to(outer=10.0, inner=-5.0)
    await wait(await d.move(outer=5.0, inner=-2.5, relative=True))
    st = await d.read()
    assert st.outer.position == pytest.approx(15.0, abs=0.01)
    assert st.inner.position == pytest.approx(-7.5, abs=0.01)
    # Relative while moving: adds to the running move's target, like the drive's own relative operation.
    first = await d.move(outer=300.0, velocity=45.0)  # 6.7 simulated s: long enough to catch mid-move
    await until(lambda: first.progress > 0.05)
    second = await d.move(outer=10.0, relative=True)
    await wait(second)
    with pytest.raises(MoveInterrupted):
        await wait(first)
    assert (await d.read_axis("outer")).position == pytest.approx(310.0, abs=0.01)


async def test_progress_increases_monotonically_and_callback_fires(bay):
    d = bay.driver
    await d.enable()
    status = await d.move(outer=300.0, inner=150.0, velocity=60.0, accel=180.0)  # 5.3 simulated s
    seen, called = [], []
    status.add_callback(called.append)
    async with asyncio.timeout(WALL):
        while not status.done:
            seen.append(status.progress)
            await asyncio.sleep(0.002)
    await wait(status)
    assert called == [status]
    assert seen == sorted(seen) and seen[-1] <= 1.0 == status.progress
    assert len({round(p, 2) for p in seen if 0.02 < p < 0.98}) >= 3  # it really moved through the range


async def test_home_goes_to_zero_and_sets_homed(bay):
    d = bay.driver
    await d.enable()
    await d.move_to(outer=12.0, inner=-6.0, velocity=180.0)
    await wait(await d.home())
    st = await d.read()
    assert st.outer.homed and st.inner.homed
    assert st.outer.position == pytest.approx(0.0, abs=0.01) and st.inner.position == pytest.approx(0.0, abs=0.01)


async def test_stop_interrupts_the_move_and_the_axis_comes_to_rest(bay):
    d = bay.driver
    await d.enable()
    status = await d.move(outer=300.0, velocity=45.0)
    await until(lambda: status.progress > 0.05)
    await d.stop()
    with pytest.raises(MoveInterrupted):
        await wait(status)
    await until(lambda: not bay.gimbal.outer.snapshot().status & 4)
    assert 10.0 < bay.gimbal.outer.position() < 300.0


# ---- faults -------------------------------------------------------------------------------------------
async def test_limit_violation_is_a_fault_with_the_alarm_name(bay):
    d = bay.driver
    await d.enable()
    status = await d.move(outer=450.0)
    with pytest.raises(GimbalFault) as ei:
        await wait(status)
    assert (ei.value.name, ei.value.code, ei.value.axis) == ("LIMIT_POSITIVE", 3, "outer")
    assert not status.success and status.exception is ei.value
    st = await d.read_axis("outer")
    assert st.limit_positive and st.alarm and st.position == 0.0
    await d.alarm_reset()
    await d.move_to(outer=-10.0)  # still enabled: a refused move does not disable the drive


async def test_estop_mid_move_faults_and_stops_then_reset_and_enable_recover(bay):
    d = bay.driver
    await d.enable()
    status = await d.move(outer=300.0, inner=-150.0, velocity=45.0)
    await until(lambda: status.progress > 0.05)
    bay.gimbal.estop()  # the button
    with pytest.raises(GimbalFault) as ei:
        await wait(status)
    assert ei.value.name == "ESTOP" and ei.value.code == 5
    st = await d.read()
    for ax in (st.outer, st.inner):
        assert ax.estop and not ax.moving and not ax.enabled and ax.velocity == 0.0
    assert 0.0 < st.outer.position < 300.0
    with pytest.raises(GimbalFault, match="COMMAND_WHILE_ALARMED"):
        await d.enable()  # refused while latched
    await d.alarm_reset()
    await d.enable()
    await d.move_to(outer=0.0, inner=0.0)
    st = await d.read()
    assert not st.outer.faulted and st.outer.position == pytest.approx(0.0, abs=0.01)


async def test_driver_estop_mid_move(bay):
    d = bay.driver
    await d.enable()
    status = await d.move(outer=300.0, velocity=45.0)
    await until(lambda: status.progress > 0.05)
    await d.estop()
    with pytest.raises(GimbalFault, match="ESTOP"):
        await wait(status)


async def test_drive_fault_mid_move_faults_and_stops_the_other_axis(bay):
    d = bay.driver
    await d.enable()
    bay.gimbal.inner.inject_fault(at_fraction=0.4)
    status = await d.move(outer=200.0, inner=120.0, velocity=30.0)
    with pytest.raises(GimbalFault) as ei:
        await wait(status)
    assert (ei.value.name, ei.value.axis) == ("DRIVE_FAULT", "inner")
    await until(lambda: not bay.gimbal.outer.snapshot().status & 4)  # the driver stopped the outer axis
    assert bay.gimbal.outer.position() < 190.0
    assert not (await d.read_axis("inner")).enabled


async def test_stall_trips_following_error_before_the_default_timeout(bay):
    """Documented: a stall ends as GimbalFault FOLLOWING_ERROR when the drive's following-error timeout is
    shorter than the move's deadline (the usual case), and as MoveTimeout otherwise."""
    d = bay.driver
    await d.enable()
    bay.gimbal.outer.inject_stall(short_deg=5.0, timeout_s=0.5)
    with pytest.raises(GimbalFault) as ei:
        await wait(await d.move(outer=60.0, velocity=20.0))  # fault at ~3.3 s, deadline 5.6 s
    assert (ei.value.name, ei.value.axis) == ("FOLLOWING_ERROR", "outer")


async def test_stall_without_following_error_is_a_move_timeout_and_the_axis_is_stopped(bay):
    d = bay.driver
    await d.enable()
    bay.gimbal.outer.inject_stall(short_deg=5.0, timeout_s=1000.0)
    status = await d.move(outer=60.0, timeout_s=2.0)
    t0 = time.monotonic()
    with pytest.raises(MoveTimeout):
        await wait(status)
    assert 2.0 <= status.elapsed_s < 6.0 and time.monotonic() - t0 < 6.0 / SPEED + 1.0
    st = await d.read_axis("outer")
    assert not st.in_position and st.position == pytest.approx(55.0, abs=0.01)
    await until(lambda: not bay.gimbal.outer.snapshot().status & 4)  # the driver sent STOP


# ---- the link -----------------------------------------------------------------------------------------
async def test_dropped_connection_reconnects_transparently(bay):
    d = bay.driver
    await d.read()
    assert bay.server.drop_connections() == 1
    t0 = time.monotonic()
    assert (await d.read_axis("outer")).ready  # no sleep: the driver notices and reconnects
    assert time.monotonic() - t0 < 1.0
    assert bay.server.connection_count == 1
    # And in the middle of a move: the watch survives a drop.
    await d.enable()
    status = await d.move(outer=30.0, inner=30.0)
    await until(lambda: status.progress > 0.1)
    bay.server.drop_connections()
    await wait(status)
    assert status.success


async def test_stop_answering_raises_link_error_in_bounded_time_then_recovers(bay):
    d = bay.driver  # timeout_s=0.5, retries=0: one attempt, one reconnect, one more attempt
    bay.server.stop_answering()
    t0 = time.monotonic()
    with pytest.raises(GimbalLinkError):
        await d.read_axis("outer")
    assert time.monotonic() - t0 < 2 * 0.5 + 1.0
    bay.server.stop_answering(False)
    assert (await d.read_axis("outer")).ready


async def test_monitor_yields_then_raises_faults(bay):
    d = bay.driver
    seen = []
    with pytest.raises(GimbalFault, match="ESTOP"):
        async with asyncio.timeout(WALL):
            async for st in d.monitor(interval_s=0.05):
                seen.append(st)
                if len(seen) == 3:
                    bay.gimbal.estop()
    assert len(seen) == 3 and not seen[0].outer.faulted


async def test_monitor_raises_link_error_when_the_drive_goes_quiet(bay):
    with pytest.raises(GimbalLinkError):
        async with asyncio.timeout(WALL):
            async for _ in bay.driver.monitor(interval_s=0.05):
                bay.server.stop_answering()


async def test_connect_to_nothing_is_a_link_error():
    gimbal = Gimbal(SimClock(SPEED))
    server = await GimbalServer.start(gimbal, port=0)
    port = server.port
    await server.stop()
    d = GimbalDriver(f"tcp://127.0.0.1:{port}", timeout_s=0.3)
    with pytest.raises(GimbalLinkError):
        await d.connect()
    await d.close()


async def test_another_drives_map_as_data():
    """A low-word-first drive with other unit ids, addresses and units (centidegrees), described as data."""
    other = copy.deepcopy(NT_DRIVE_PROFILE)
    other.update(name="other", scale=100, word_order="low_first", units={"outer": 5, "inner": 7}, size=40)
    shift = {"status": 30, "alarm": 31, "encoder": 32, "commanded": 34, "velocity_actual": 36}
    for name, addr in shift.items():
        other["fields"][name] = (addr, *other["fields"][name][1:])
    gimbal = Gimbal(SimClock(SPEED))
    server = await GimbalServer.start(gimbal, port=0, profile=other)
    try:
        profile = DriveProfile.from_dict({**other, "move_in_one_write": False})  # parameters, then START
        async with GimbalDriver(f"tcp://127.0.0.1:{server.port}", profile, time_scale=SPEED) as d:
            await d.enable()
            await d.move_to(outer=-12.34, inner=5.67)
            st = await d.read()
            assert st.outer.position == pytest.approx(-12.34) and st.inner.position == pytest.approx(5.67)
            assert gimbal.outer.position() == pytest.approx(-12.34)
    finally:
        await server.stop()


# ---- RTU ----------------------------------------------------------------------------------------------
@pytest.fixture
async def rtu_bay():
    gimbal = Gimbal(SimClock(SPEED))
    server = await GimbalServer.start_rtu(gimbal, baudrate=115200)
    try:
        yield gimbal, server
    finally:
        await server.stop()


async def test_rtu_connect_read_move(rtu_bay):
    gimbal, server = rtu_bay
    async with GimbalDriver(f"rtu://{server.pty_path}?baud=115200", timeout_s=0.5, time_scale=SPEED) as d:
        assert (await d.read()).inner.ready
        await d.enable()
        status = await d.move(outer=25.0, inner=-15.0)
        await wait(status)
        assert gimbal.outer.position() == pytest.approx(25.0) and gimbal.inner.position() == pytest.approx(-15.0)


async def test_rtu_bus_lock_serialises_two_drivers_and_two_tasks(rtu_bay):
    _, server = rtu_bay
    url = f"rtu://{server.pty_path}"
    a = GimbalDriver(url, timeout_s=0.5, time_scale=SPEED)
    b = GimbalDriver(url, timeout_s=0.5, time_scale=SPEED)
    await a.connect()
    await b.connect()
    try:
        assert a.lock is b.lock  # one bus, one lock, one port
        client = a._link.client
        inflight = peak = 0
        original = client.read_holding_registers

        async def counting(*args, **kw):
            nonlocal inflight, peak
            inflight += 1
            peak = max(peak, inflight)
            try:
                await asyncio.sleep(0.001)  # widen the window two unlocked requests would overlap in
                return await original(*args, **kw)
            finally:
                inflight -= 1

        client.read_holding_registers = counting

        async def reads(drv, axis):
            return [(await drv.read_axis(axis)).axis for _ in range(15)]

        async with asyncio.timeout(WALL):
            got = await asyncio.gather(reads(a, "outer"), reads(b, "inner"), reads(a, "inner"))
        assert got == [["outer"] * 15, ["inner"] * 15, ["inner"] * 15]
        assert peak == 1
    finally:
        await a.close()
        assert b.lock is not None  # b still holds the bus
        await b.close()
