"""The batch dispatcher: on every station report, record what became of the plates it was given, and hand
each idle bay that takes batch work the next plate from the line's queue (db.batches).

A reported outcome is believed only as far as it can be checked: the acknowledgement or finished unit must be
for a plate given to the reporting station (its bay, its command), and a PASS or FAIL must name a run the
central records hold, for that serial and station. The run may still be on its way (the station forwards its
records in the background), so a finished unit whose run is missing waits up to `run_wait_s`, re-checked on
each report; then, or at once for anything else that does not fit, it is refused, audited and (if the plate
was this station's) the unit goes back to the queue."""

from __future__ import annotations

import logging
import time
import uuid

import sqlalchemy as sa

from db.batches import STATION_FAULTS, BatchQueue
from db.schema import runs
from web.line_models import Command, FinishedUnit, StationReport

log = logging.getLogger(__name__)


class BatchDispatcher:
    def __init__(self, queue: BatchQueue, expire_every_s: float = 5.0, refusals=None, run_wait_s: float = 600.0,
                 clock=time.monotonic) -> None:
        self.queue = queue
        self.expire_every_s = expire_every_s
        self.refusals = refusals  # web.refusals.Refusals, or None: refusals are only logged
        self.run_wait_s = run_wait_s
        self.clock = clock
        self._last_expire = 0.0
        self.dispatched = 0
        # finished units whose run has not reached the central records yet: key -> (unit, first seen)
        self.waiting: dict[tuple[str, str, str], tuple[FinishedUnit, float]] = {}

    def __call__(self, report: StationReport) -> list[Command]:
        for ack in report.acks:
            if self.queue.acknowledge(ack.id, ack.ok, ack.message, station=report.station) == "foreign":
                self._refuse(report.station, "ack", f"command {ack.id} gave its plate to another station", ack.id)
        now = self.clock()
        for unit in report.finished:
            if unit.batch_id and unit.batch_id != "local":
                key = (report.station, unit.command_id or "", unit.serial)
                self.waiting.setdefault(key, (unit, now))
        for key, (unit, since) in list(self.waiting.items()):
            if key[0] == report.station:
                self._settle(report.station, key, unit, since, now)
        if now - self._last_expire > self.expire_every_s:
            self._last_expire = now
            if n := self.queue.expire_unacknowledged():
                log.warning("%d batch units went back to the queue: their start was never acknowledged", n)
        commands = []
        for bay in report.bays:
            if bay.state != "idle" or not bay.accepts_batch or bay.holding:  # holding: the operator's plate
                continue
            cid = f"batch-{uuid.uuid4()}"
            serials = self.queue.claim(report.station, bay.bay, bay.plate_size, cid)
            if not serials:
                break  # the queue is empty
            batch_id = self._batch_of(serials[0])
            commands.append(Command(id=cid, type="start", bay=bay.bay, serials=serials, operator="batch",
                                    batch_id=batch_id))
            self.dispatched += 1
        return commands

    def _settle(self, station: str, key: tuple, unit: FinishedUnit, since: float, now: float) -> None:
        """Apply, refuse or keep waiting on one finished unit."""
        item = self.queue.assignment(unit.command_id, unit.serial) if unit.command_id else None
        if item is None or item["station"] != station or item["bay"] != unit.bay:
            del self.waiting[key]
            if item is None or item["station"] is not None:
                self._refuse(station, "finished", f"{unit.serial} under command {unit.command_id} is no plate of "
                             f"this station's bay {unit.bay}", unit.serial, run_id=unit.run_id)
            return  # (a unit released back to the queue and reported again is forgotten quietly)
        if item["state"] != "assigned":
            del self.waiting[key]  # reported again after it was settled (at-least-once delivery)
            return
        problem = self._run_problem(station, unit)
        if problem == "missing" and unit.outcome in STATION_FAULTS:
            problem = None  # a fault only sends the unit back to the queue: no verdict to prove, no need to wait
        if problem == "missing" and now - since < self.run_wait_s:
            return  # the run is still being forwarded: ask again on the next report
        del self.waiting[key]
        assert unit.command_id is not None  # an assignment was found under it, above
        if problem is None:  # an operator's abort stays done: she re-queues it herself
            self.queue.finish(unit.command_id, unit.serial, unit.outcome, unit.run_id,
                              requeue=not unit.operator_abort)
            return
        why = (f"run {unit.run_id} did not reach the central records within {self.run_wait_s:g} s"
               if problem == "missing" else problem)
        self._refuse(station, "finished", why, unit.serial, run_id=unit.run_id)
        self.queue.release(unit.command_id, unit.serial, f"the station's finished report was refused: {why}")

    def _run_problem(self, station: str, unit: FinishedUnit) -> str | None:
        """None when the unit's run is in the central records for this serial and station; "missing" when it is
        not there (yet); else why the report cannot be true."""
        if unit.run_id is None:
            # a unit that never ran (station fault) has no record; a verdict always has one
            return None if unit.outcome in STATION_FAULTS else f"a {unit.outcome} needs a run id"
        try:
            run_id = uuid.UUID(unit.run_id)
        except ValueError:
            return f"run id {unit.run_id!r} is not a UUID"
        with self.queue.store.engine.connect() as conn:
            row = conn.execute(sa.select(runs.c.serial, runs.c.station, runs.c.outcome).where(
                runs.c.run_id == run_id)).first()
        if row is None:
            return "missing"
        if row.serial != unit.serial or row.station != station:
            return f"run {run_id} is of {row.serial} at station {row.station}"
        if row.outcome != unit.outcome and unit.outcome not in STATION_FAULTS:
            return f"run {run_id} is stored {row.outcome}, reported {unit.outcome}"
        return None

    def _refuse(self, station: str, what: str, why: str, key: str, **detail) -> None:
        if self.refusals is None:
            log.warning("refused %s from station %s: %s", what, station, why)
            return
        self.refusals.refuse(f"station:{station}"[:64], station, what, why, key=key, **detail)

    def _batch_of(self, serial: str) -> str | None:
        from db.schema import batch_items

        with self.queue.store.engine.connect() as conn:
            bid = conn.execute(sa.select(batch_items.c.batch_id).where(
                batch_items.c.serial == serial, batch_items.c.state == "assigned")).scalar()
        return str(bid) if bid else None
