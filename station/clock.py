"""The station's one source of time: the engine, the drivers' timeouts, settles and capture waits, the run's
document times and the cycle accounting all read a `Clock`.

- `WallClock`: the monotonic wall clock (hardware), optionally scaled.
- `TickClock`: a separate simulator's time, read from the units' own tick counters (every sample frame
  carries one), so a simulator that falls behind its speed makes the station's time run slower with it.
- In-process simulated bays bring their own clock (fixtures.bay.WorldClock, duck-typed): the world is the
  time master and wakes the station's sleepers itself.

A clock whose `lockstep` attribute is true (the in-process world's) also waits for the station to read what
the units sent before it goes on: a reader on it reads as soon as bytes come, never on a wall-clock period
(`lockstep()`), or each of the world's blocks would wait for that period.

`hold()` marks a request in flight, or the station's own computing: a world clock does not advance meanwhile
(an analysis takes no simulated time, however slow the host), a wall clock ignores it. An exchange's hold
names its time on the wire (`wire_s`: the request, the answer and the device's turnaround), which a world
clock charges when the answer is in, so a simulated link costs what a real one does and never what the host's
slowness adds. Timeouts
(`timeout`, `wait_for`) expire on the clock, and never before `min_wall` wall seconds, because links and a
busy event loop do not speed up.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Iterable
from typing import Protocol, TypeVar, runtime_checkable

from station.protocol.messages import TICK_HZ

T = TypeVar("T")


@runtime_checkable
class Clock(Protocol):
    def now(self) -> float:
        """Seconds on this clock (monotonic; the origin is arbitrary)."""

    async def sleep(self, seconds: float) -> None:
        """Return once `seconds` have passed on this clock."""


class WallClock:
    """The monotonic wall clock, `scale` times faster (scale 1: hardware)."""

    def __init__(self, scale: float = 1.0) -> None:
        if not scale > 0:
            raise ValueError("the clock's scale must be > 0")
        self.scale = float(scale)
        self._t0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._t0) * self.scale

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(max(0.0, seconds) / self.scale)

    def hold(self, max_wall_s: float | None = None, wire_s: float = 0.0, link: object = None
             ) -> contextlib.AbstractContextManager:
        return contextlib.nullcontext()


class TickClock:
    """A separate simulator's time, from its units' tick counters: while samples arrive, the clock is the
    newest tick (each unit's count put on the clock when first seen, or when it starts again from 0), running
    ahead of it by at most `lead_s`. With no fresh sample for `stale_wall_s` (before the streams start, after
    they stop, a dead link, a simulator starved of CPU) it runs on in real time, so timeouts still expire."""

    def __init__(self, scale: float, ticks: Callable[[], Iterable[int | None]], lead_s: float = 0.25,
                 stale_wall_s: float = 0.5) -> None:
        self.scale, self._ticks, self.lead_s, self.stale_wall_s = float(scale), ticks, lead_s, stale_wall_s
        self._last: dict[int, int] = {}
        self._offset: dict[int, float] = {}  # per unit: clock time of its tick 0
        self._base = 0.0  # clock time of the newest tick seen
        self._base_wall = time.monotonic()
        self._t = 0.0

    def _observe(self, wall: float) -> None:
        for key, tick in enumerate(self._ticks()):
            if tick is None:
                continue
            if key not in self._offset or tick < self._last[key]:  # a new unit, or one that restarted its count
                self._offset[key] = self._t - tick / TICK_HZ
            self._last[key] = tick
            if (t := tick / TICK_HZ + self._offset[key]) > self._base:
                self._base, self._base_wall = t, wall

    def now(self) -> float:
        wall = time.monotonic()
        self._observe(wall)
        since = wall - self._base_wall
        # fresh ticks: at most lead_s past the newest; stale: on at real time (a starved simulator is not a
        # fast one; a dead link still times out, by the drivers' wall-clock floors at the latest)
        ahead = min(since * self.scale, self.lead_s)
        if since >= self.stale_wall_s:
            ahead += since - self.stale_wall_s
        self._t = max(self._t, self._base + ahead)
        return self._t

    async def sleep(self, seconds: float) -> None:
        end = self.now() + max(0.0, seconds)
        while (left := end - self.now()) > 0:
            await asyncio.sleep(min(left / self.scale, 0.005))

    def hold(self, max_wall_s: float | None = None, wire_s: float = 0.0, link: object = None
             ) -> contextlib.AbstractContextManager:
        return contextlib.nullcontext()


def lockstep(clock) -> bool:
    """Whether the clock's time waits for the station's reads (see the module's doc)."""
    return bool(getattr(clock, "lockstep", False))


def hold(clock, max_wall_s: float | None = None, wire_s: float = 0.0, link: object = None
         ) -> contextlib.AbstractContextManager:
    """The clock's hold (see the module's doc) for at most `max_wall_s` (None: the clock's own bound), charging
    `wire_s` on `link` when it ends (one link's exchanges follow each other), or nothing for a clock without
    one."""
    fn = getattr(clock, "hold", None)
    if fn is None:
        return contextlib.nullcontext()
    kw: dict[str, object] = {} if max_wall_s is None else {"max_wall_s": max_wall_s}
    return fn(**kw, wire_s=wire_s, link=link) if wire_s else fn(**kw)


async def sleep(clock, seconds: float, min_wall: float = 0.0) -> None:
    """`seconds` on the clock and at least `min_wall` wall seconds."""
    t0 = time.monotonic()
    await clock.sleep(seconds)
    if (rest := min_wall - (time.monotonic() - t0)) > 0:
        await asyncio.sleep(rest)


@contextlib.asynccontextmanager
async def timeout(clock, seconds: float, min_wall: float = 0.0) -> AsyncIterator[None]:
    """Like asyncio.timeout, with the deadline `seconds` on the clock (and not before `min_wall` wall s)."""
    if isinstance(clock, WallClock):  # no timer task needed
        async with asyncio.timeout(max(max(0.0, seconds) / clock.scale, min_wall)):
            yield
        return
    loop = asyncio.get_running_loop()
    async with asyncio.timeout(None) as cm:

        async def alarm() -> None:
            await sleep(clock, seconds, min_wall)
            cm.reschedule(loop.time())

        timer = loop.create_task(alarm(), name="clock-timeout")
        try:
            yield
        finally:
            timer.cancel()


async def wait_for(clock, aw: Awaitable[T], seconds: float, min_wall: float = 0.0) -> T:
    """asyncio.wait_for on the clock: TimeoutError when `seconds` pass on it (and `min_wall` wall s)."""
    async with timeout(clock, seconds, min_wall):
        return await aw


def deadline_passed(clock, deadline: float, wall_deadline: float = -math.inf) -> bool:
    """True once the clock is past `deadline` and time.monotonic() past `wall_deadline`."""
    return clock.now() >= deadline and time.monotonic() >= wall_deadline
