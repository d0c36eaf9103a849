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
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
from collections.abc import AsyncIterator, Callable, Mapping
from typing import Any, Protocol
from urllib.parse import parse_qs, urlsplit

from pymodbus.client import AsyncModbusSerialClient, AsyncModbusTcpClient
from pymodbus.exceptions import ConnectionException, ModbusIOException

from station import clock as clk

from .gimbal_profile import (
    DEFAULT_PROFILE,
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

__all__ = ["DEFAULT_PROFILE", "AxisStatus", "DriveProfile", "GimbalDriver", "GimbalError", "GimbalFault",
           "GimbalLatched", "GimbalLinkError", "GimbalRequestError", "GimbalStatus", "MoveInterrupted", "MoveStatus",
           "MoveTimeout", "PositionError"]

log = logging.getLogger(__name__)

_BUSES: dict[tuple[asyncio.AbstractEventLoop, str], _Link] = {}  # shared serial buses, by loop and port


class ModbusClient(Protocol):
    """What the driver needs of a Modbus client: pymodbus' async TCP and serial clients, or a test's transport.
    Requests return a response with `isError()` and, for reads, `registers`."""

    @property
    def connected(self) -> bool: ...

    async def connect(self) -> bool: ...

    def close(self) -> None: ...

    async def read_holding_registers(self, address: int, *, count: int, device_id: int) -> Any: ...

    async def write_register(self, address: int, value: int, *, device_id: int) -> Any: ...

    async def write_registers(self, address: int, values: list[int], *, device_id: int) -> Any: ...


class _Link:
    """One Modbus connection (a TCP socket or a serial bus) and the lock that serialises its requests."""

    def __init__(self, name: str, factory: Callable[..., ModbusClient], timeout_s: float) -> None:
        self.name, self._factory, self._timeout_s = name, factory, timeout_s
        self.lock = asyncio.Lock()
        self.client: ModbusClient | None = None
        self.refs = 0
        self._stale = False  # an abandoned request may still be answered: reopen before the next one

    async def open(self) -> None:
        async with self.lock:
            if self.client is None or not self.client.connected:
                await self._reopen()

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None

    async def call(self, method: str, *args, **kw):
        async with self.lock:
            last: BaseException | None = None
            for attempt in range(2):
                try:
                    if self.client is None or self._stale or not self.client.connected:
                        if attempt or self.client is not None:
                            log.warning("%s: reconnecting (%s)", self.name, last or "link down")
                        await self._reopen()
                    rr = await getattr(self.client, method)(*args, **kw)
                except GimbalLinkError as exc:
                    last = exc
                    continue
                except (ConnectionException, ModbusIOException, OSError) as exc:
                    last, self._stale = exc, True
                    continue
                except asyncio.CancelledError:
                    self._stale = True  # on RTU a late answer to this request would match the next one
                    raise
                if rr.isError():
                    raise GimbalRequestError(f"{self.name}: {method}{args} unit {kw.get('device_id')}: {rr}")
                return rr
            raise GimbalLinkError(f"{self.name}: no answer after a reconnect: {last}") from last

    async def _reopen(self) -> None:
        self.close()

        def on_connect(up: bool) -> None:
            # pymodbus would let a request wait out its timeout on a socket the server closed: fail it now.
            fut = getattr(client.ctx, "response_future", None)
            if not up and fut is not None and not fut.done():
                fut.set_exception(ConnectionException("connection lost"))

        client = self._factory(trace_connect=on_connect)
        try:
            async with asyncio.timeout(self._timeout_s + 1.0):
                ok = await client.connect()
        except (TimeoutError, OSError) as exc:
            client.close()
            raise GimbalLinkError(f"{self.name}: cannot connect: {exc}") from exc
        if not ok:
            client.close()
            raise GimbalLinkError(f"{self.name}: cannot connect")
        self.client, self._stale = client, False


def _parse_url(url: str) -> tuple[str, str, dict]:
    """("tcp", url, {host, port}) or ("rtu", port path, serial settings); ValueError for anything else."""
    u = urlsplit(url)
    if u.scheme == "tcp":
        return "tcp", url, {"host": u.hostname or "127.0.0.1", "port": u.port or 502}
    path = u.netloc + u.path  # rtu:///dev/ttyS0 has the path; rtu://COM3 the netloc
    if u.scheme != "rtu" or not path:
        raise ValueError(f"gimbal URL must be tcp://HOST:PORT or rtu:///dev/PORT?baud=N, not {url!r}")
    q = {k: v[-1] for k, v in parse_qs(u.query).items()}
    return "rtu", path, {"port": path, "baudrate": int(q.get("baud", 115200)), "parity": q.get("parity", "N"),
                         "bytesize": int(q.get("bytesize", 8)), "stopbits": int(q.get("stopbits", 1))}


def _link_for(url: str, timeout_s: float, retries: int) -> tuple[_Link, str | None]:
    """A new TCP link, or the shared link of a serial bus (with its registry key)."""
    kind, name, params = _parse_url(url)
    common = {**params, "timeout": timeout_s, "retries": retries, "reconnect_delay": 0}  # we reconnect
    if kind == "tcp":
        return _Link(name, lambda **kw: AsyncModbusTcpClient(**common, **kw), timeout_s), None
    key = (asyncio.get_running_loop(), os.path.realpath(name))
    if key not in _BUSES:  # the first driver's serial settings and timeouts hold for the bus
        _BUSES[key] = _Link(f"rtu:{name}", lambda **kw: AsyncModbusSerialClient(**common, **kw), timeout_s)
    return _BUSES[key], key[1]


class MoveStatus:
    """A move in progress (ophyd-style): ``await status.wait()`` returns the final `GimbalStatus` or raises
    `GimbalFault` (alarm/e-stop on an axis; the other axes are then stopped), `MoveTimeout` (not arrived by
    the deadline, e.g. a stall: the axes are stopped), `PositionError`, `MoveInterrupted` or
    `GimbalLinkError`. Arrived means IN_POSITION and not MOVING on every axis, and the encoder within the
    profile's tolerance of the target. `progress` is the fraction of the distance done (never decreases).
    A stall ends as GimbalFault FOLLOWING_ERROR if the drive trips before the deadline, else MoveTimeout;
    a move cut short without an alarm (a STOP from another client) also ends as MoveTimeout."""

    def __init__(self, driver: GimbalDriver, targets: Mapping[str, float], starts: Mapping[str, float],
                 timeout_s: float, t0: float | None = None) -> None:
        self.targets, self._starts, self.timeout_s = dict(targets), dict(starts), timeout_s
        self.done = self.success = False
        self.exception: BaseException | None = None
        self.progress = 0.0
        self.last: GimbalStatus | None = None
        self._driver, self._loop = driver, asyncio.get_running_loop()
        # elapsed_s counts from before the first START; the deadline from the last START's answer, so a slow
        # request (or a stalled process, many simulated seconds at 20×) does not eat the motion's margin.
        now = driver.clock.now()
        self._t0, self._t1 = now if t0 is None else t0, None
        self._deadline = now + timeout_s
        self._stop_reason: GimbalError | None = None
        self._wake = asyncio.Event()
        self._callbacks: list[Callable[[MoveStatus], None]] = []
        self._task = asyncio.create_task(self._run(), name=f"gimbal move {self.targets}")

    @property
    def elapsed_s(self) -> float:
        """Drive seconds since START (until done)."""
        return (self._driver.clock.now() if self._t1 is None else self._t1) - self._t0

    async def wait(self) -> GimbalStatus:
        await asyncio.shield(self._task)  # a cancelled waiter leaves the move watched
        if self.exception is not None:
            raise self.exception
        assert self.last is not None
        return self.last

    def add_callback(self, fn: Callable[[MoveStatus], None]) -> None:
        """Call fn(status) once the move is done (at once if it already is)."""
        if self.done:
            fn(self)
        else:
            self._callbacks.append(fn)

    def interrupt(self, reason: GimbalError) -> None:
        """End the watch with `reason` at the next poll, without touching the drives."""
        self._stop_reason = self._stop_reason or reason
        self._wake.set()

    async def _run(self) -> None:
        d = self._driver
        try:
            while True:
                polled_at = d.clock.now()  # judge the deadline by when the status was asked for
                sts = {a: await d.read_axis(a) for a in self.targets}
                self.last = GimbalStatus(sts)
                if self._stop_reason is not None:
                    raise self._stop_reason
                for st in sts.values():
                    if st.faulted:
                        raise GimbalFault.from_status(st)
                self._update_progress(sts)
                if all(st.arrived for st in sts.values()):
                    self._verify(sts)
                    self.progress = 1.0
                    return
                if polled_at >= self._deadline:
                    raise MoveTimeout(f"move to {self.targets} not done after {self.elapsed_s:.3f} s "
                                      f"(timeout {self.timeout_s:.3f} s): {sts}")
                with contextlib.suppress(TimeoutError):
                    await clk.wait_for(d.clock, self._wake.wait(), d.poll_s)
        except Exception as exc:
            self.exception = exc
            if isinstance(exc, GimbalFault | MoveTimeout | PositionError):
                # a pair must not go on with one axis faulted; a latched axis has halted already and
                # gets nothing (a command to it could overwrite the alarm code that says why it stopped)
                log.warning("gimbal move failed (%s): stopping the unlatched of %s", exc, list(self.targets))
                await d.stop_unlatched(self.targets)
        finally:
            self._t1 = d.clock.now()
            self.done, self.success = True, self.exception is None
            d._moves.discard(self)
            for fn in self._callbacks:
                try:
                    fn(self)
                except Exception:
                    log.exception("move status callback failed")

    def _update_progress(self, sts: Mapping[str, AxisStatus]) -> None:
        total = sum(abs(self.targets[a] - self._starts[a]) for a in sts)
        if total <= 0:
            return
        done = 0.0
        for a, st in sts.items():
            span = self.targets[a] - self._starts[a]
            if span:
                done += abs(span) * min(1.0, max(0.0, (st.position - self._starts[a]) / span))
        self.progress = max(self.progress, done / total)

    def _verify(self, sts: Mapping[str, AxisStatus]) -> None:
        tol = self._driver.profile.tolerance_deg
        for a, st in sts.items():
            if abs(st.position - self.targets[a]) > tol:
                raise PositionError(f"{a} axis ended at {st.position:.4f}°, target {self.targets[a]:.4f}° "
                                    f"(tolerance {tol}°)")


class GimbalDriver:
    """The gimbal's drive pair. Axis names and unit ids come from the profile (outer = 1, inner = 2)."""

    def __init__(self, url: str, profile: DriveProfile = DEFAULT_PROFILE, timeout_s: float = 1.0, retries: int = 2,
                 time_scale: float = 1.0, poll_s: float = 0.05, margin_s: float = 1.0,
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
        with clk.hold(self.clock):  # a request takes no simulated time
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
        timeout = self._timeout(sts, goals, velocity, accel, decel) if timeout_s is None else timeout_s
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
        status = MoveStatus(self, goals, {a: sts[a].position for a in goals}, timeout, t0)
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

    def _timeout(self, sts, goals, velocity: float, accel: float, decel: float) -> float:
        """Drive seconds: predicted trapezoid × 1.5 + margin; a moving axis first brakes (and may return)."""
        dec = min(decel or self.profile.motion.max_decel, self.profile.motion.max_decel)
        worst = 0.0
        for a, goal in goals.items():
            v0 = abs(sts[a].velocity)
            brake_t, brake_d = v0 / dec, v0 * v0 / (2 * dec)
            dist = abs(goal - sts[a].position) + 2 * brake_d
            worst = max(worst, brake_t + self.profile.move_time(dist, velocity, accel, decel))
        return worst * 1.5 + self.margin_s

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
