"""A gimbal move in progress (`MoveStatus`): polls the drives until every axis has arrived, faulted or timed out,
and stops the others when one fails. The driver (station.devices.gimbal) starts it."""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING

from station import clock as clk

from .gimbal_profile import (
    AxisStatus,
    GimbalError,
    GimbalFault,
    GimbalStatus,
    MoveTimeout,
    PositionError,
)

if TYPE_CHECKING:
    from .gimbal import GimbalDriver

log = logging.getLogger("station.devices.gimbal")  # the driver's logger, as before the split

# Until the move is due to end the drives are asked less often: the arrival is what needs the driver's short
# poll, and the station's monitor reads both drives every 0.1 s for alarms and e-stops meanwhile. Each poll
# is a Modbus exchange per axis and, in a simulated bay, a stop of the world's clock.
CRUISE_POLL_S = 0.25


class MoveStatus:
    """A move in progress (ophyd-style): ``await status.wait()`` returns the final `GimbalStatus` or raises
    `GimbalFault` (alarm/e-stop on an axis; the other axes are then stopped), `MoveTimeout` (not arrived by
    the deadline, e.g. a stall: the axes are stopped), `PositionError`, `MoveInterrupted` or
    `GimbalLinkError`. Arrived means IN_POSITION and not MOVING on every axis, and the encoder within the
    profile's tolerance of the target. `progress` is the fraction of the distance done (never decreases).
    A stall ends as GimbalFault FOLLOWING_ERROR if the drive trips before the deadline, else MoveTimeout;
    a move cut short without an alarm (a STOP from another client) also ends as MoveTimeout."""

    def __init__(self, driver: GimbalDriver, targets: Mapping[str, float], starts: Mapping[str, float],
                 timeout_s: float, t0: float | None = None, expected_s: float | None = None) -> None:
        self.targets, self._starts, self.timeout_s = dict(targets), dict(starts), timeout_s
        self.done = self.success = False
        self.exception: BaseException | None = None
        self.progress = 0.0
        self.last: GimbalStatus | None = None
        self._driver, self._loop = driver, asyncio.get_running_loop()
        # elapsed_s counts from before the first START; the deadline from the last START's answer, so a slow
        # request (or a stalled process, many simulated seconds at 20×) does not eat the motion's margin.
        now = driver.clock.now()
        self._t0 = now if t0 is None else t0
        self._t1: float | None = None  # the drive's time the move ended
        self._deadline = now + timeout_s
        self._due = None if expected_s is None else now + expected_s  # when the trapezoid ends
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
                    await clk.wait_for(d.clock, self._wake.wait(), self._next_poll_in(d.clock.now(), d.poll_s))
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

    def _next_poll_in(self, now: float, poll_s: float) -> float:
        """The driver's poll from one poll before the move is due to end; before that, at most CRUISE_POLL_S,
        landing on that point."""
        if self._due is None or now >= self._due - poll_s:
            return poll_s
        return max(poll_s, min(CRUISE_POLL_S, self._due - poll_s - now))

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
