"""The batch dispatcher: on every station report, record what became of the plates it was given, and hand
each idle bay that takes batch work the next plate from the line's queue (db.batches)."""

from __future__ import annotations

import logging
import time
import uuid

from db.batches import BatchQueue
from web.line_models import Command, StationReport

log = logging.getLogger(__name__)


class BatchDispatcher:
    def __init__(self, queue: BatchQueue, expire_every_s: float = 5.0) -> None:
        self.queue = queue
        self.expire_every_s = expire_every_s
        self._last_expire = 0.0
        self.dispatched = 0

    def __call__(self, report: StationReport) -> list[Command]:
        for ack in report.acks:
            self.queue.acknowledge(ack.id, ack.ok, ack.message)
        for unit in report.finished:
            if unit.batch_id and unit.batch_id != "local":
                self.queue.finish(unit.command_id, unit.serial, unit.outcome, unit.run_id,
                                  requeue=not unit.operator_abort)
        now = time.monotonic()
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

    def _batch_of(self, serial: str) -> str | None:
        import sqlalchemy as sa

        from db.schema import batch_items

        with self.queue.store.engine.connect() as conn:
            bid = conn.execute(sa.select(batch_items.c.batch_id).where(
                batch_items.c.serial == serial, batch_items.c.state == "assigned")).scalar()
        return str(bid) if bid else None
