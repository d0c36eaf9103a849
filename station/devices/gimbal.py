"""The station's driver for the two-axis gimbal: a pair of servo drives on Modbus TCP or RTU.

URL: ``tcp://HOST[:PORT]`` (port 502 by default) or ``rtu:///dev/ttyX?baud=115200&parity=N&bytesize=8&stopbits=1``
(query optional; those are the defaults). The register map is data (`DriveProfile`), never the fixture's code.

Time: move timeouts, poll intervals and reported durations are in *drive* seconds, on the driver's `clock`
(station.clock: the wall clock on hardware, a simulated bay's own time in its process; ``time_scale`` makes a
wall clock that runs that much faster). Every request is held on the clock (a simulated world stands still
while it is in flight). ``timeout_s`` (one request's answer) is wall-clock: links do not speed up.

Link: every request runs under the link's lock (one per TCP connection, one per serial bus: drivers opening
the same serial port share the port and its lock, RTU having no transaction id). A request that fails on the
link is retried once on a fresh connection, then raises `GimbalLinkError`; so the bound on a dead link is
about ``2 × (retries + 1) × timeout_s``. Retrying writes is safe because every write is idempotent: the
driver turns relative moves into absolute targets itself instead of using the drive's relative operation.
The links are station.devices.gimbal_link, a move in progress station.devices.gimbal_move.MoveStatus.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator, Mapping

from station import clock as clk

from .gimbal_link import _BUSES, ModbusClient, _Link, _link_for, _parse_url
from .gimbal_move import MoveStatus
from .gimbal_profile import (
    DEFAULT_DRIVE_PROFILE,
    MOVE_FIELDS,
    STATUS_FIELDS,
    AxisStatus,
    DriveProfile,
    GimbalError,
    GimbalFault,
    GimbalLatched,
    GimbalLinkError,
    GimbalRequestError,
    GimbalStatus,
    MoveInterrupted,
    MoveTimeout,
    PositionError,
)

__all__ = ["DEFAULT_DRIVE_PROFILE", "AxisStatus", "DriveProfile", "GimbalDriver", "GimbalError", "GimbalFault",
           "GimbalLatched", "GimbalLinkError", "GimbalRequestError", "GimbalStatus", "MoveInterrupted", "MoveStatus",
           "MoveTimeout", "PositionError"]

log = logging.getLogger(__name__)
# A read or write and its answer on the drives' link (Modbus RTU at 115 200 baud: ~30 bytes, the inter-frame
# gaps, the drive's turnaround): what an exchange costs a simulated world's clock (station.clock `hold`)
MODBUS_EXCHANGE_S = 0.005



class GimbalDriver:
    """The gimbal's drive pair. Axis names and unit ids come from the profile (outer = 1, inner = 2)."""

    def __init__(self, url: str, profile: DriveProfile = DEFAULT_DRIVE_PROFILE, timeout_s: float = 1.0,
                 retries: int = 2, time_scale: float = 1.0, poll_s: float = 0.05, margin_s: float = 1.0,
                 clock: clk.Clock | None = None, client: ModbusClient | None = None) -> None:
        """`client`: the Modbus client to use instead of the pymodbus one the URL names (a test's in-process
        transport); it gets this driver's own link (no bus sharing), and is connected again after a link error."""
        if time_scale <= 0:
            raise ValueError("time_scale must be > 0")
        self.url, self.profile, self.timeout_s, self.retries = url, profile, timeout_s, retries
        self.clock = clock if clock is not None else clk.WallClock(time_scale)
        self.time_scale, self.poll_s, self.margin_s = time_scale, poll_s, margin_s
        self.axes = tuple(profile.units)
        _parse_url(url)  # fail early on a bad URL
        self._client = client
        self._link: _Link | None = None
        self._bus_key: str | None = None
        self._moves: set[MoveStatus] = set()
        self._goals: dict[str, float] = {}  # the last target this driver sent, per axis

    # ---- lifecycle ----------------------------------------------------------------------------------
    async def connect(self) -> None:
        if self._link is not None:
            return
        if self._client is not None:
            client = self._client
            link, self._bus_key = _Link(self.url, lambda **_kw: client, self.timeout_s), None
        else:
            link, self._bus_key = _link_for(self.url, self.timeout_s, self.retries)
        link.refs += 1
        try:
            await link.open()
        except BaseException:
            self._release(link)
            raise
        self._link = link

    async def close(self) -> None:
        moves = list(self._moves)
        for m in moves:
            m.interrupt(MoveInterrupted("driver closed"))
        await asyncio.gather(*(m._task for m in moves), return_exceptions=True)
        if self._link is not None:
            link, self._link = self._link, None
            self._release(link)

    def _release(self, link: _Link) -> None:
        link.refs -= 1
        if link.refs <= 0:
            link.close()
            if self._bus_key is not None:
                _BUSES.pop((asyncio.get_running_loop(), self._bus_key), None)

    async def __aenter__(self) -> GimbalDriver:
        await self.connect()
        return self

    async def __aexit__(self, *_exc: object) -> None:
        await self.close()

    @property
    def lock(self) -> asyncio.Lock:
        """The link's lock: shared by every driver on the same serial bus."""
        if self._link is None:
            raise GimbalLinkError("not connected")
        return self._link.lock

    # ---- registers ----------------------------------------------------------------------------------
    async def _call(self, method: str, *args, **kw):
        if self._link is None:
            raise GimbalLinkError(f"{self.url}: not connected")
        with clk.hold(self.clock, wire_s=MODBUS_EXCHANGE_S, link=self._link):  # the host's slowness: no time
            return await self._link.call(method, *args, **kw)

    def _unit(self, axis: str) -> int:
        try:
            return self.profile.units[axis]
        except KeyError:
            raise ValueError(f"unknown axis {axis!r}; this gimbal has {self.axes}") from None

    def _pick(self, axis: str | None) -> tuple[str, ...]:
        if axis is None:
            return self.axes
        self._unit(axis)  # ValueError for an unknown axis
        return (axis,)

    async def read_axis(self, axis: str) -> AxisStatus:
        base, count = self.profile.span(STATUS_FIELDS)
        rr = await self._call("read_holding_registers", base, count=count, device_id=self._unit(axis))
        return self.profile.decode_status(axis, list(rr.registers), base)

    async def read(self) -> GimbalStatus:
        return GimbalStatus({a: await self.read_axis(a) for a in self.axes})

    async def command(self, name: str, axis: str | None = None) -> None:
        """Write one command bit (profile name, e.g. "enable") to one axis or all."""
        bit, addr = self.profile.commands[name], self.profile.fields["command"].address
        for a in self._pick(axis):
            await self._call("write_register", addr, bit, device_id=self._unit(a))

    # ---- commands -----------------------------------------------------------------------------------
    async def enable(self, axis: str | None = None) -> None:
        """ENABLE, then check it took: a drive with an alarm latched refuses (GimbalFault)."""
        await self.command("enable", axis)
        for a in self._pick(axis):
            st = await self.read_axis(a)
            if not st.enabled:
                raise GimbalFault.from_status(st)

    async def disable(self, axis: str | None = None) -> None:
        self._interrupt(self._pick(axis), "disabled")
        await self.command("disable", axis)

    async def alarm_reset(self, axis: str | None = None) -> None:
        """Clears a latched e-stop or alarm: a technician's action only, never the station's own."""
        await self.command("alarm_reset", axis)

    async def check_not_latched(self) -> GimbalStatus:
        """Read every axis; GimbalLatched if any holds an e-stop or an alarm. Writes nothing."""
        st = await self.read()
        if st.latched:
            raise GimbalLatched(st.latched)
        return st

    async def clear_latches(self) -> tuple[GimbalStatus, GimbalStatus]:
        """The technician's clear: ALARM RESET on the latched axes only (never ENABLE), then read the
        drives again. Returns (before, after); `after.latched` says what did not clear."""
        before = await self.read()
        for a in before.latched:
            await self.alarm_reset(a.axis)
        return before, await self.read()

    async def stop(self, axis: str | None = None) -> None:
        """Controlled stop at the drive's deceleration limit; a move being watched ends MoveInterrupted."""
        self._interrupt(self._pick(axis), "stopped")
        await self.command("stop", axis)

    async def estop(self, axis: str | None = None) -> None:
        """ESTOP every axis (even if one write fails); a watched move then ends with GimbalFault ESTOP."""
        errors = []
        for a in self._pick(axis):
            try:
                await self.command("estop", a)
            except GimbalError as exc:
                errors.append(exc)
        if errors:
            raise errors[0]

    async def stop_unlatched(self, axes) -> list[str]:
        """STOP each axis that reads clear just before (a latched one has halted, and a command it refuses
        would overwrite its alarm code); errors are swallowed. Returns the axes stopped."""
        stopped = []
        for a in axes:
            with contextlib.suppress(GimbalError):
                if not (await self.read_axis(a)).faulted:
                    await self.command("stop", a)
                    stopped.append(a)
        return stopped

    async def stop_quietly(self, axes) -> None:
        for a in axes:
            with contextlib.suppress(GimbalError):
                await self.command("stop", a)

    async def home(self, axis: str | None = None, timeout_s: float | None = None) -> MoveStatus:
        """HOME (to the profile's home position at its homing speed); returns at once like `move`."""
        m = self.profile.motion
        return await self._begin({a: m.home_position for a in self._pick(axis)}, m.home_velocity, 0.0, 0.0,
                                 False, timeout_s, home=True)

    async def move(self, outer: float | None = None, inner: float | None = None, *, velocity: float = 0.0,
                   accel: float = 0.0, decel: float = 0.0, relative: bool = False,
                   timeout_s: float | None = None) -> MoveStatus:
        """Start both axes (None = leave that axis alone) and return at once; deg, deg/s, deg/s², 0 = the
        drive's default. ``timeout_s`` (drive s) defaults to the predicted time × 1.5 + `margin_s`.
        Relative targets add to where the axis is, or to the target of this driver's running move."""
        targets = {a: t for a, t in (("outer", outer), ("inner", inner)) if t is not None}
        return await self.move_axes(targets, velocity=velocity, accel=accel, decel=decel, relative=relative,
                                    timeout_s=timeout_s)

    async def move_to(self, outer: float | None = None, inner: float | None = None, **kw) -> GimbalStatus:
        return await (await self.move(outer, inner, **kw)).wait()

    async def move_axes(self, targets: Mapping[str, float], *, velocity: float = 0.0, accel: float = 0.0,
                        decel: float = 0.0, relative: bool = False,
                        timeout_s: float | None = None) -> MoveStatus:
        """`move` for any axis names of the profile."""
        if min(velocity, accel, decel) < 0:
            raise ValueError("velocity, accel and decel must be >= 0 (0 = the drive's default)")
        return await self._begin(targets, velocity, accel, decel, relative, timeout_s)

    async def _begin(self, targets: Mapping[str, float], velocity: float, accel: float, decel: float,
                     relative: bool, timeout_s: float | None, home: bool = False) -> MoveStatus:
        if not targets:
            raise ValueError("move: no axis to move")
        sts = {a: await self.read_axis(a) for a in targets}
        for st in sts.values():
            if st.faulted:  # the drive would refuse, and its alarm code would then no longer say why it stopped
                raise GimbalFault.from_status(st)
        goals = {}
        for a, t in targets.items():
            # Where the drive's own relative move would start: the running move's target, or where it is.
            base = self._goals.get(a, sts[a].commanded) if sts[a].moving else sts[a].commanded
            goals[a] = base + t if relative else float(t)
        expected = self._expected(sts, goals, velocity, accel, decel)
        timeout = expected * 1.5 + self.margin_s if timeout_s is None else timeout_s
        self._interrupt(tuple(goals), "superseded by a new move")
        started: list[str] = []
        t0 = self.clock.now()  # before the first START: elapsed_s never undercounts
        try:
            for a, goal in goals.items():
                self._goals[a] = goal
                await (self.command("home", a) if home else self._start(a, goal, velocity, accel, decel))
                started.append(a)
        except BaseException:
            await self.stop_quietly(started)  # never leave one axis of a pair running alone
            raise
        status = MoveStatus(self, goals, {a: sts[a].position for a in goals}, timeout, t0, expected_s=expected)
        self._moves.add(status)
        return status

    async def _start(self, axis: str, goal: float, velocity: float, accel: float, decel: float) -> None:
        p, unit = self.profile, self._unit(axis)
        base, count = p.span(MOVE_FIELDS)
        regs = [0] * count
        for name, value in (("target", goal), ("velocity", velocity), ("accel", accel), ("decel", decel)):
            p.put(regs, base, name, value * p.scale)
        p.put(regs, base, "operation", p.operations["absolute"])
        if p.move_in_one_write:
            p.put(regs, base, "command", p.commands["start"])
            await self._call("write_registers", base, regs, device_id=unit)
            return
        pbase, pcount = p.span(MOVE_FIELDS[:-1])  # parameters, then the command word on its own
        await self._call("write_registers", pbase, regs[pbase - base : pbase - base + pcount], device_id=unit)
        await self._call("write_register", p.fields["command"].address, p.commands["start"], device_id=unit)

    def _expected(self, sts, goals, velocity: float, accel: float, decel: float) -> float:
        """Drive seconds the slowest axis' trapezoid takes (a moving axis first brakes, and may return); the
        move's timeout is 1.5 times this plus the margin."""
        dec = min(decel or self.profile.motion.max_decel, self.profile.motion.max_decel)
        worst = 0.0
        for a, goal in goals.items():
            v0 = abs(sts[a].velocity)
            brake_t, brake_d = v0 / dec, v0 * v0 / (2 * dec)
            dist = abs(goal - sts[a].position) + 2 * brake_d
            worst = max(worst, brake_t + self.profile.move_time(dist, velocity, accel, decel))
        return worst

    def _interrupt(self, axes, why: str) -> None:
        for m in list(self._moves):
            if set(m.targets) & set(axes):
                m.interrupt(MoveInterrupted(f"move to {m.targets} {why}"))

    # ---- monitoring ---------------------------------------------------------------------------------
    async def monitor(self, interval_s: float = 0.1) -> AsyncIterator[GimbalStatus]:
        """Yield the status every `interval_s` drive seconds; raise GimbalFault on an alarm or e-stop, and
        GimbalLinkError when the link is lost and cannot be re-established."""
        while True:
            st = await self.read()
            for ax in st.axes.values():
                if ax.faulted:
                    raise GimbalFault.from_status(ax)
            yield st
            await self.clock.sleep(interval_s)
