"""RecordStore: the records writer for one database (SQLite file or PostgreSQL), migrated on open."""

from __future__ import annotations

import uuid
from collections.abc import Callable
from datetime import datetime
from typing import Any

import sqlalchemy as sa

from db import append, chain
from db.engine import make_engine, migrate, normalize_url
from db.fixture_records import FixtureRecordsMixin
from db.models import (
    DISPOSITION_KINDS,
    RUN_OUTCOMES,
    ChainHead,
    Disposition,
    RunRecord,
    StoredRun,
    UnitStatus,
    utcnow,
)
from db.policy import Policy, RetestLimitError
from db.schema import audit_events, dispositions, runs, users
from db.signing import HeadPublisher, publish_quietly
from db.status import unit_status
from db.users import UsersMixin

DISPOSING_ROLES = ("quality", "admin")


class RecordStore(UsersMixin, FixtureRecordsMixin):
    """Append-only, hash-chained records. `write_run` returns only after its transaction has committed."""

    def __init__(
        self,
        url: str,
        *,
        policy: Policy | None = None,
        clock: Callable[[], datetime] = utcnow,
        migrate_on_open: bool = True,
        create_dir: bool = True,
        signer: HeadPublisher | None = None,
        heads_chain: str = "local",
        **engine_kwargs: Any,
    ) -> None:
        self.url = normalize_url(url)
        # with a signer, every stored run's head is signed and published (db/signing.py)
        self.signer = signer
        self.heads_chain = heads_chain
        self.policy = policy or Policy()
        self.clock = clock
        # Two engines on SQLite: `engine` for reads (and for callers' queries), `write_engine` for appends.
        self.engine = make_engine(self.url, create_dir=create_dir, **engine_kwargs)
        self.write_engine = self.engine
        if self.engine.dialect.name == "sqlite":
            self.write_engine = make_engine(
                self.url, sqlite_begin="IMMEDIATE", create_dir=create_dir, **engine_kwargs
            )
        try:
            if migrate_on_open:
                migrate(self.write_engine)
        except BaseException:
            self.close()
            raise

    @property
    def dialect(self) -> str:
        return self.engine.dialect.name

    def close(self) -> None:
        self.engine.dispose()
        self.write_engine.dispose()

    def __enter__(self) -> RecordStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- runs ---------------------------------------------------------------------------------------------

    def write_run(self, record: RunRecord) -> StoredRun:
        """Store one run (idempotent by run_id). The serial must match the policy's pattern."""
        self.policy.check_serial(record.serial)
        with self.write_engine.begin() as conn:
            append.lock_chain(conn)
            old = conn.execute(
                sa.select(runs.c.serial, runs.c.attempt, runs.c.seq, runs.c.row_hash).where(
                    runs.c.run_id == record.run_id
                )
            ).first()
            if old is not None:
                if old.serial != record.serial:
                    raise ValueError(f"run {record.run_id} is already stored for another serial {old.serial}")
                return StoredRun(
                    run_id=record.run_id,
                    serial=old.serial,
                    attempt=old.attempt,
                    seq=old.seq,
                    row_hash=old.row_hash,
                    duplicate=True,
                )
            attempt, seq, h = append.insert_run(conn, record, self.clock())
        publish_quietly(self.signer, self.write_engine, self.heads_chain, seq, h)
        return StoredRun(run_id=record.run_id, serial=record.serial, attempt=attempt, seq=seq, row_hash=h)

    def has_run(self, run_id: uuid.UUID) -> bool:
        with self.engine.connect() as conn:
            return conn.execute(sa.select(runs.c.seq).where(runs.c.run_id == run_id)).first() is not None

    # -- dispositions and status --------------------------------------------------------------------------

    def add_disposition(
        self,
        run_id: uuid.UUID | str,
        kind: str,
        user: str,
        justification: str,
        new_outcome: str | None = None,
        details: dict | None = None,
    ) -> Disposition:
        """A quality decision about a run, as a new row referring to it (the run itself is never changed).

        kind: override (needs new_outcome), retest (one more attempt allowed), scrap, correction (details say
        which stored values were wrong and what they should have been)."""
        run_id = uuid.UUID(str(run_id))
        if kind not in DISPOSITION_KINDS:
            raise ValueError(f"disposition kind must be one of {DISPOSITION_KINDS}, got {kind!r}")
        if not justification or not justification.strip():
            raise ValueError("a disposition needs a justification")
        if kind == "override" and new_outcome not in RUN_OUTCOMES:
            raise ValueError(f"an override needs new_outcome in {RUN_OUTCOMES}")
        if kind != "override" and new_outcome is not None:
            raise ValueError("new_outcome is only for overrides")
        if kind == "correction" and not details:
            raise ValueError("a correction needs details (field: corrected value)")
        at = self.clock()
        with self.write_engine.begin() as conn:
            append.lock_chain(conn)
            self._check_disposer(conn, user)
            run = conn.execute(
                sa.select(runs.c.serial, runs.c.outcome).where(runs.c.run_id == run_id)
            ).first()
            if run is None:
                raise KeyError(f"no run {run_id}")
            d = Disposition(
                disposition_id=uuid.uuid4(),
                run_id=run_id,
                serial=run.serial,
                kind=kind,
                actor=user,
                justification=justification,
                new_outcome=new_outcome,
                details=details,
                at=at,
            )
            content = chain.disposition_content(d.model_dump())
            event_id, _, _ = append.append_audit(
                conn,
                at,
                user,
                f"disposition.{kind}",
                "runs",
                str(run_id),
                before={"outcome": run.outcome},
                after=content,
            )
            row = d.model_dump()
            row["details"] = None if details is None else chain.canonical_json(details)
            conn.execute(dispositions.insert().values(**row, audit_event_id=event_id))
        return d

    def record_event(self, actor: str, action: str, target_table: str, target_id: str,
                     before: Any = None, after: Any = None) -> uuid.UUID:
        """Append one audit event about something outside the runs (e.g. a technician clearing a
        gimbal's e-stop); it joins the hash chain like every other event."""
        with self.write_engine.begin() as conn:
            event_id, _, _ = append.append_audit(conn, self.clock(), actor[:64], action[:64], target_table[:64],
                                                 str(target_id)[:64], before, after)
        return event_id

    def _check_disposer(self, conn, user: str) -> None:
        row = conn.execute(
            sa.select(users.c.role, users.c.disabled_at).where(users.c.username == user)
        ).first()
        if row is None or row.disabled_at is not None:
            raise PermissionError(f"{user!r} is not an active user")
        if row.role not in DISPOSING_ROLES:
            raise PermissionError(
                f"{user!r} has role {row.role!r}; dispositions need one of {DISPOSING_ROLES}"
            )

    def unit_status(
        self, serial: str, max_attempts: int | None = None, recipe_name: str | None = None
    ) -> UnitStatus:
        with self.engine.connect() as conn:
            run_rows = conn.execute(
                sa.select(runs.c.run_id, runs.c.attempt, runs.c.outcome, runs.c.recipe_name)
                .where(runs.c.serial == serial)
                .order_by(runs.c.attempt)
            ).all()
            # Chain order, not wall-clock order: the store's clock may step backwards, the chain never does.
            disp_rows = conn.execute(
                sa.select(dispositions.c.run_id, dispositions.c.kind, dispositions.c.new_outcome)
                .join(audit_events, audit_events.c.event_id == dispositions.c.audit_event_id)
                .where(dispositions.c.serial == serial)
                .order_by(audit_events.c.seq)
            ).all()
        return unit_status(serial, run_rows, disp_rows, self.policy, recipe_name, max_attempts)

    def check_can_test(self, serial: str, recipe_name: str) -> UnitStatus:
        """Call before starting a run: validates the serial and raises RetestLimitError if the unit may not be
        tested again. (write_run never refuses a run for this: a run that happened is always stored.)"""
        self.policy.check_serial(serial)
        status = self.unit_status(serial, recipe_name=recipe_name)
        if not status.can_test:
            raise RetestLimitError(f"{serial}: {status.status}, {status.reason}")
        return status

    # -- chain --------------------------------------------------------------------------------------------

    def chain_head(self) -> ChainHead | None:
        with self.engine.connect() as conn:
            seq, h = append.chain_tail(conn)
        return None if seq == 0 else ChainHead(seq=seq, row_hash=h)

    def publish_head(self) -> dict | None:
        """Sign and publish the current tail now; raises on failure."""
        return None if self.signer is None else self.signer.publish(self.write_engine, self.heads_chain)

    def publish_heads(self) -> None:
        """The hourly head of `station serve`: published, or a warning logged."""
        publish_quietly(self.signer, self.write_engine, self.heads_chain)

    def verify(self, expect_head: str | None = None, heads_file=None, chain_name: str | None = None):
        from db.verify import verify_chain

        with self.engine.connect() as conn:
            return verify_chain(conn, expect_head, heads_file, chain_name or self.heads_chain)
