"""The line's batch queue in the central database: submit a list of serial numbers, let idle bays claim a
plate at a time, follow each unit to its record.

States: queued -> assigned (a start command was sent to a bay) -> done (its record exists), or back to
queued when the bay refused the plate, the command was never acknowledged, or the attempt ended for a
reason that is not the unit's (ERROR, ABORTED, INTERRUPTED) and tries remain; refused when a serial cannot
be tested (malformed, retest limit) or keeps failing to start; cancelled by a user. A unit a person aborted
is done (ABORTED) and goes back only when someone re-queues it (`requeue_aborted`)."""

from __future__ import annotations

import uuid
from collections import Counter
from datetime import UTC, datetime, timedelta

import sqlalchemy as sa

from db.schema import batch_items, batches

MAX_TRIES = 3
STATION_FAULTS = frozenset({"ERROR", "ABORTED", "INTERRUPTED"})
ACTIVE = ("queued", "assigned")


class BatchError(ValueError):
    pass


def _now() -> datetime:
    return datetime.now(UTC)


class BatchQueue:
    def __init__(self, store, ack_timeout_s: float = 30.0) -> None:
        self.store = store
        self.ack_timeout_s = ack_timeout_s

    def submit(self, serials: list[str], user: str, note: str = "") -> dict:
        serials = [s.strip() for s in serials if s and s.strip()]
        if not serials:
            raise BatchError("a batch needs at least one serial number")
        if len(serials) > 10_000:
            raise BatchError("a batch holds at most 10000 serial numbers")
        bad = []
        for s in serials:
            try:
                self.store.policy.check_serial(s)
            except ValueError as exc:
                bad.append(str(exc))
        if bad:
            raise BatchError("; ".join(bad[:5]) + (f" (and {len(bad) - 5} more)" if len(bad) > 5 else ""))
        dupes = sorted(s for s, n in Counter(serials).items() if n > 1)  # linear: 10,000 serials cost ms
        if dupes:
            raise BatchError(f"serial numbers repeated in the batch: {', '.join(dupes[:10])}")
        batch_id, now = uuid.uuid4(), _now()
        with self.store.write_engine.begin() as conn:
            busy = conn.execute(sa.select(batch_items.c.serial).where(
                batch_items.c.serial.in_(serials), batch_items.c.state.in_(ACTIVE))).scalars().all()
            if busy:
                raise BatchError(f"already queued or in a bay: {', '.join(sorted(busy)[:10])}")
            conn.execute(batches.insert().values(batch_id=batch_id, created_at=now, created_by=user,
                                                 note=note[:500], total=len(serials)))
            conn.execute(batch_items.insert(), [
                {"batch_id": batch_id, "position": i, "serial": s, "state": "queued", "acked": False, "tries": 0}
                for i, s in enumerate(serials)])
        out = self.get(batch_id)
        if out is None:  # batches are never deleted: the one just committed is there
            raise BatchError(f"batch {batch_id} vanished after it was stored")
        return out

    def claim(self, station: str, bay: str, n: int, command_id: str) -> list[str]:
        """The next `n` queued serials, assigned to `station`/`bay` under `command_id`."""
        with self.store.write_engine.begin() as conn:
            q = (sa.select(batch_items.c.item_id, batch_items.c.serial).where(batch_items.c.state == "queued")
                 .order_by(batch_items.c.item_id).limit(n))
            if conn.dialect.name == "postgresql":
                q = q.with_for_update(skip_locked=True)  # two dashboards never hand out the same unit
            rows = conn.execute(q).all()
            if not rows:
                return []
            conn.execute(batch_items.update().where(batch_items.c.item_id.in_([r.item_id for r in rows])).values(
                state="assigned", station=station, bay=bay, command_id=command_id, acked=False,
                assigned_at=_now(), tries=batch_items.c.tries + 1, message=None))
        return [r.serial for r in rows]

    def acknowledge(self, command_id: str, ok: bool, message: str = "", station: str | None = None) -> str:
        """What the station said of a start: "applied", "unknown" (no plate of the queue under that command) or
        "foreign" (the plate was given to another station than `station`; nothing changes)."""
        with self.store.write_engine.begin() as conn:
            owner = conn.execute(sa.select(batch_items.c.station).where(
                batch_items.c.command_id == command_id, batch_items.c.state == "assigned").limit(1)).first()
            if owner is None:
                return "unknown"
            if station is not None and owner.station != station:
                return "foreign"
            if ok:
                conn.execute(batch_items.update().where(batch_items.c.command_id == command_id,
                                                        batch_items.c.state == "assigned").values(acked=True))
            else:
                self._release(conn, batch_items.c.command_id == command_id, f"the bay refused the plate: {message}")
            return "applied"

    def assignment(self, command_id: str, serial: str) -> dict | None:
        """The queue's unit `serial` given out under `command_id` (any state), or None."""
        with self.store.engine.connect() as conn:
            row = conn.execute(sa.select(batch_items.c.state, batch_items.c.station, batch_items.c.bay).where(
                batch_items.c.command_id == command_id, batch_items.c.serial == serial)).mappings().first()
        return dict(row) if row else None

    def release(self, command_id: str, serial: str, why: str) -> int:
        """Put one assigned unit back in the queue (or give up on it after MAX_TRIES)."""
        with self.store.write_engine.begin() as conn:
            return self._release(conn, sa.and_(batch_items.c.command_id == command_id,
                                               batch_items.c.serial == serial), why)

    def finish(self, command_id: str | None, serial: str, outcome: str, run_id: str | None,
               requeue: bool = True) -> None:
        """`requeue=False` for a unit a person aborted: it is done, not retried behind her back."""
        cond = [batch_items.c.serial == serial, batch_items.c.state == "assigned"]
        if command_id:
            cond.append(batch_items.c.command_id == command_id)
        with self.store.write_engine.begin() as conn:
            if outcome in STATION_FAULTS and not requeue:
                conn.execute(batch_items.update().where(*cond).values(
                    state="done", outcome=outcome, run_id=run_id, finished_at=_now(),
                    message="aborted by the operator: re-queue it to test it again"))
            elif outcome in STATION_FAULTS:
                self._release(conn, sa.and_(*cond), f"attempt ended {outcome} (not the unit's fault)",
                              outcome=outcome, run_id=run_id)
            else:
                conn.execute(batch_items.update().where(*cond).values(
                    state="done", outcome=outcome, run_id=run_id, finished_at=_now()))

    def expire_unacknowledged(self) -> int:
        """A start command whose station never answered (it died first): its units go back to the queue."""
        cutoff = _now() - timedelta(seconds=self.ack_timeout_s)
        with self.store.write_engine.begin() as conn:
            return self._release(conn, sa.and_(batch_items.c.state == "assigned", ~batch_items.c.acked,
                                               batch_items.c.assigned_at < cutoff),
                                 "the station never acknowledged the start")

    def _release(self, conn, where, why: str, outcome: str | None = None, run_id: str | None = None) -> int:
        base = sa.and_(where, batch_items.c.state == "assigned")
        retry = conn.execute(batch_items.update().where(base, batch_items.c.tries < MAX_TRIES).values(
            state="queued", station=None, bay=None, command_id=None, acked=False, message=why[:500],
            outcome=outcome, run_id=run_id))
        gave_up = conn.execute(batch_items.update().where(base, batch_items.c.tries >= MAX_TRIES).values(
            state="refused", message=f"{why} — gave up after {MAX_TRIES} tries"[:500], outcome=outcome,
            run_id=run_id, finished_at=_now()))
        return retry.rowcount + gave_up.rowcount

    def requeue_aborted(self, batch_id: uuid.UUID | str, user: str) -> int:
        """A technician's or operator's explicit re-queue of the batch's units a person aborted."""
        with self.store.write_engine.begin() as conn:
            return conn.execute(batch_items.update().where(
                batch_items.c.batch_id == uuid.UUID(str(batch_id)), batch_items.c.state == "done",
                batch_items.c.outcome == "ABORTED").values(
                state="queued", station=None, bay=None, command_id=None, acked=False, outcome=None, run_id=None,
                finished_at=None, message=f"re-queued by {user}")).rowcount

    def cancel(self, batch_id: uuid.UUID | str, user: str) -> int:
        with self.store.write_engine.begin() as conn:
            return conn.execute(batch_items.update().where(
                batch_items.c.batch_id == uuid.UUID(str(batch_id)), batch_items.c.state == "queued").values(
                state="cancelled", message=f"cancelled by {user}", finished_at=_now())).rowcount

    def get(self, batch_id: uuid.UUID | str, items: bool = True) -> dict | None:
        bid = uuid.UUID(str(batch_id))
        with self.store.engine.connect() as conn:
            b = conn.execute(sa.select(batches).where(batches.c.batch_id == bid)).mappings().first()
            if b is None:
                return None
            counts = dict(conn.execute(sa.select(batch_items.c.state, sa.func.count()).where(
                batch_items.c.batch_id == bid).group_by(batch_items.c.state)).all())
            rows = conn.execute(sa.select(batch_items).where(batch_items.c.batch_id == bid)
                                .order_by(batch_items.c.position)).mappings().all() if items else []
        out = {**_plain(b), "counts": {s: counts.get(s, 0) for s in ("queued", "assigned", "done", "refused",
                                                                      "cancelled")}}
        if items:
            out["items"] = [{k: v for k, v in _plain(r).items() if k not in ("batch_id", "item_id")} for r in rows]
        return out

    def list(self, limit: int = 50) -> list[dict]:
        with self.store.engine.connect() as conn:
            ids = conn.execute(sa.select(batches.c.batch_id).order_by(batches.c.created_at.desc())
                               .limit(limit)).scalars().all()
        return [b for i in ids if (b := self.get(i, items=False)) is not None]

    def queued_count(self) -> int:
        with self.store.engine.connect() as conn:
            return conn.execute(sa.select(sa.func.count()).where(batch_items.c.state == "queued")).scalar_one()


def _plain(row) -> dict:
    return {k: (str(v) if isinstance(v, uuid.UUID) else v.isoformat() if isinstance(v, datetime) else v)
            for k, v in dict(row).items()}
