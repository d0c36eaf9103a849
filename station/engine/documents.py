"""The document stream of a run: start, descriptors, event pages, stop, delivered to subscribers that each
read from their own queue. A lossless subscriber (recorder, records writer) gets an unbounded queue; a live
view gets a bounded one that drops its oldest pages when it falls behind, so no subscriber blocks the engine."""

from __future__ import annotations

import asyncio
import logging
import time
import uuid
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Start:
    run_uid: str
    time: float  # wall clock, UNIX seconds
    station: str
    bay: str
    operator: str
    recipe: dict  # name, version, sha256
    software_version: str
    fixture_id: str
    units: list[dict]  # slot, serial, port
    # a case-frame run's fixture model: {"model": station.calib.fixture.FixtureModel's dict, "version", "source"},
    # so that `station analyze` recomputes the case-frame matrix from the recording alone; None: fixture frame
    fixture: dict | None = None
    kind: Literal["start"] = "start"


@dataclass(frozen=True)
class Descriptor:
    """Declares a stream of event pages: its data keys with dtype, shape, unit and source. Maps one to one
    onto an MCAP channel and its JSON schema."""

    uid: str
    name: str  # e.g. "unit/NTA0010001/samples", "gimbal", "steps", "io", "measurements"
    data_keys: dict[str, dict]  # key -> {"dtype": "number"|"integer"|"string"|..., "shape": [], "unit": ..}
    source: str = ""
    kind: Literal["descriptor"] = "descriptor"


@dataclass(frozen=True)
class EventPage:
    """A block of events of one descriptor: `data[key]` is a list with one value per event; `time` the
    events' times (simulated/station seconds since the run's start)."""

    descriptor: str
    time: Sequence[float] | np.ndarray
    data: Mapping[str, Sequence[Any] | np.ndarray]  # columns (high-rate samples stay arrays)
    kind: Literal["event_page"] = "event_page"


@dataclass(frozen=True)
class Stop:
    run_uid: str
    time: float
    exit_status: str  # success | fail | error | abort
    reason: str
    results: dict = field(default_factory=dict)  # per-unit outcomes, measurements, parameters
    kind: Literal["stop"] = "stop"


Document = Start | Descriptor | EventPage | Stop


class Subscription:
    """One subscriber's queue. Unbounded (maxsize 0) it keeps everything. Bounded, it drops its oldest event
    page when full, and never a start, descriptor or stop: those may take it past the bound (there are few),
    and they keep their order with the pages around them."""

    def __init__(self, name: str, maxsize: int = 0) -> None:
        self.name = name
        self.maxsize = maxsize
        self._docs: deque[Document | None] = deque()
        self._ready = asyncio.Event()
        self.dropped = 0

    def offer(self, doc: Document | None) -> None:
        full = doc is not None and self.maxsize and len(self._docs) >= self.maxsize
        if doc is not None and full and not self._drop_oldest_page() and doc.kind == "event_page":
            self.dropped += 1  # nothing but structure queued: the newest page is the one to lose
            return
        self._docs.append(doc)
        self._ready.set()

    def _drop_oldest_page(self) -> bool:
        for i, old in enumerate(self._docs):
            if old is not None and old.kind == "event_page":
                del self._docs[i]
                self.dropped += 1
                return True
        return False

    def qsize(self) -> int:
        return len(self._docs)

    async def get(self) -> Document | None:
        while not self._docs:
            self._ready.clear()
            await self._ready.wait()
        return self._docs.popleft()

    async def get_all(self) -> list[Document | None]:
        """Everything queued, once there is something: a busy subscriber's one wake-up per batch, not per page."""
        while not self._docs:
            self._ready.clear()
            await self._ready.wait()
        docs = list(self._docs)
        self._docs.clear()
        return docs

    async def __aiter__(self):
        while (doc := await self.get()) is not None:
            yield doc


class DocumentBus:
    def __init__(self) -> None:
        self._subs: list[Subscription] = []

    def subscribe(self, name: str, maxsize: int = 0) -> Subscription:
        sub = Subscription(name, maxsize)
        self._subs.append(sub)
        return sub

    def unsubscribe(self, sub: Subscription) -> None:
        if sub in self._subs:
            self._subs.remove(sub)

    def emit(self, doc: Document) -> None:
        for sub in list(self._subs):
            sub.offer(doc)

    def close(self) -> None:
        for sub in list(self._subs):
            sub.offer(None)  # the end, past any bound


def new_uid() -> str:
    return str(uuid.uuid4())


def wall_time() -> float:
    return time.time()
