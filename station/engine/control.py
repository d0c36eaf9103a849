"""How a run is interrupted: one exception type carrying what happened, raised into the running step."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Awaitable
from dataclasses import dataclass
from typing import TypeVar

T = TypeVar("T")


@dataclass
class RunInterrupted(Exception):
    kind: str  # "stop" | "abort" | "estop" | "fault"
    code: str
    message: str

    def __str__(self) -> str:
        return f"{self.kind}: {self.code}: {self.message}"


class Interrupter:
    """Holds the first interruption; `guard` runs a step until it finishes or an interruption arrives."""

    def __init__(self) -> None:
        self._event = asyncio.Event()
        self.reason: RunInterrupted | None = None

    def interrupt(self, reason: RunInterrupted) -> None:
        if self.reason is None or (reason.kind == "estop" and self.reason.kind != "estop"):
            self.reason = reason  # an e-stop outranks whatever came first
        self._event.set()

    @property
    def interrupted(self) -> bool:
        return self._event.is_set()

    def check(self) -> None:
        if self.reason is not None:
            raise self.reason

    async def guard(self, awaitable: Awaitable[T]) -> T:
        if self.reason is not None:
            if asyncio.iscoroutine(awaitable):
                awaitable.close()  # never started: say so, rather than leave it un-awaited
            raise self.reason
        task = asyncio.ensure_future(awaitable)
        waiter = asyncio.ensure_future(self._event.wait())
        try:
            done, _ = await asyncio.wait({task, waiter}, return_when=asyncio.FIRST_COMPLETED)
        except asyncio.CancelledError:
            task.cancel()
            waiter.cancel()
            with contextlib.suppress(BaseException):
                await task
            raise
        if task in done:
            waiter.cancel()
            return task.result()
        task.cancel()
        with contextlib.suppress(BaseException):
            await task
        assert self.reason is not None
        raise self.reason
