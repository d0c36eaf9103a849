"""The paced reads of every unit link on one event loop, from one timer on a shared grid.

While only a stream flows, a link is read every `period` (station.devices.unit_link, `_wait_input`). Read by
its own task, each paced read cost a future, a timer, a task wake-up and the loop's pass for it: most of the
driver's CPU at 500 Hz. Here one callback per grid slot reads every paced link in turn; a link's task sleeps
until the link must be read as soon as bytes come again (an answer awaited, a fast stream, the port failed)."""

from __future__ import annotations

import asyncio
import weakref
from typing import Protocol


class PacedLink(Protocol):
    def _paced_read(self) -> bool:
        """One paced read; False when the link leaves the pacer (its task has been woken)."""
        ...


class ReadPacer:
    """The links read on one loop's grid of `period` seconds of its clock."""

    def __init__(self, loop: asyncio.AbstractEventLoop, period: float) -> None:
        self._loop, self.period = loop, period
        self._links: dict[PacedLink, None] = {}  # in the order they joined: the order they are read
        self._timer: asyncio.TimerHandle | None = None
        self.ticks = 0  # wake-ups so far

    def add(self, link: PacedLink) -> None:
        self._links[link] = None
        if self._timer is None:
            self._timer = self._loop.call_at(self._next_slot(), self._tick)

    def discard(self, link: PacedLink) -> None:
        self._links.pop(link, None)

    def __contains__(self, link: PacedLink) -> bool:
        return link in self._links

    def _next_slot(self) -> float:
        # the first grid point after now (float division can land one slot short: step on then)
        now = self._loop.time()
        slot = (now // self.period + 1) * self.period
        return slot if slot > now else slot + self.period

    def _tick(self) -> None:
        self._timer, self.ticks = None, self.ticks + 1
        for link in list(self._links):
            if link in self._links and not link._paced_read():
                self._links.pop(link, None)
        if self._links:
            self._timer = self._loop.call_at(self._next_slot(), self._tick)


_PACERS: weakref.WeakKeyDictionary[asyncio.AbstractEventLoop, ReadPacer] = weakref.WeakKeyDictionary()


def pacer(loop: asyncio.AbstractEventLoop, period: float) -> ReadPacer:
    """The loop's pacer for `period` (one per loop: its links share the grid, so one wake-up reads them all)."""
    p = _PACERS.get(loop)
    if p is None or p.period != period:
        p = _PACERS[loop] = ReadPacer(loop, period)
    return p
