"""Audit events for what the dashboard refuses a station's credentials: a report posted as another station, an
acknowledgement of another station's command, a finished unit for a plate the station was not given or with a
run id the central records do not hold. Each lands in the hash chain as `station.refused`.

A misconfigured station repeats its mistake every heartbeat, so one kind of refusal is recorded at most once
per `every_s` per (account, station, what, key); the log says each time."""

from __future__ import annotations

import logging
import threading
import time

log = logging.getLogger(__name__)
MAX_KEYS = 10_000  # beyond this the throttle forgets (and records again), it never grows without bound


class Refusals:
    def __init__(self, store, every_s: float = 60.0, clock=time.monotonic) -> None:
        self.store, self.every_s, self.clock = store, every_s, clock
        self._last: dict[tuple, float] = {}
        self._lock = threading.Lock()
        self.recorded = 0

    def refuse(self, actor: str, station: str, what: str, why: str, key: str = "", **detail) -> bool:
        """Log and (unless recorded lately) audit one refusal; True when an audit event was written."""
        log.warning("refused %s from %s for station %s: %s", what, actor, station, why)
        k, now = (actor, station, what, key), self.clock()
        with self._lock:
            if now - self._last.get(k, -self.every_s) < self.every_s:
                return False
            if len(self._last) >= MAX_KEYS:
                self._last.clear()
            self._last[k] = now
        try:
            self.store.record_event(actor, "station.refused", "stations", station,
                                    after={"what": what, "why": why[:300], **detail})
        except Exception:  # the refusal stands even when the records store cannot take its event
            log.exception("could not audit a refused %s from %s", what, actor)
            return False
        self.recorded += 1
        return True
