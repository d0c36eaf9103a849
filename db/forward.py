"""Store-and-forward: write locally (committed) first, forward to the central store in the background.

The local database is the queue: a run is pending while its local seq is above `forward_state.forwarded_seq`
for the central target. One thread forwards pending runs in local seq order, one at a time, and advances the
mark only after the central commit, so a crash at any point re-sends at most the run in flight, which the
central store recognises by its run_id (idempotent). The central store assigns its own attempt numbers
(other stations' attempts of the same unit are only known there) and its own chain.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from datetime import datetime
from typing import Any

import sqlalchemy as sa

from db.engine import redact
from db.models import RunRecord, StoredRun, utcnow
from db.policy import Policy
from db.queries import load_record
from db.schema import forward_state, runs
from db.signing import HeadPublisher
from db.store import RecordStore


def forward_status(conn: sa.Connection, target: str | None = None) -> list[dict]:
    """Per central target: pending run count, since when the oldest waits, last error (CLI, dashboard)."""
    q = sa.select(forward_state)
    if target is not None:
        q = q.where(forward_state.c.target == target)
    out = []
    for st in conn.execute(q).mappings():
        pending = sa.select(sa.func.count(), sa.func.min(runs.c.stored_at)).where(
            runs.c.seq > st["forwarded_seq"]
        )
        n, oldest = conn.execute(pending).one()
        out.append(
            {
                "target": st["target"],
                "forwarded_seq": st["forwarded_seq"],
                "pending_count": n,
                "oldest_pending_since": oldest,
                "last_error": st["last_error"],
                "last_error_at": st["last_error_at"],
                "updated_at": st["updated_at"],
            }
        )
    return out


class ForwardingStore:
    """A RecordsWriter for a station on a line: never blocks on the network, never loses a committed run."""

    def __init__(
        self,
        local_url: str,
        central_url: str,
        *,
        policy: Policy | None = None,
        clock: Callable[[], datetime] = utcnow,
        retry_interval: float = 1.0,
        max_backoff: float = 30.0,
        start: bool = True,
        central_kwargs: dict[str, Any] | None = None,
        central_check: Callable[[sa.Connection], None] | None = None,
        signer: HeadPublisher | None = None,
    ) -> None:
        # one key signs both chains: the local store's heads, and the central heads each forwarded run yields
        self.signer = signer
        self.local = RecordStore(local_url, policy=policy, clock=clock, signer=signer, heads_chain="local")
        self.central_url = central_url
        self.target = redact(central_url)
        self.policy = policy
        self.retry_interval = retry_interval
        self.max_backoff = max_backoff
        self._central_kwargs = central_kwargs or {}
        self._central_check = central_check  # raises when the central login must not be used (db.roles)
        self._central: RecordStore | None = None
        self._wake = threading.Event()
        self._publish_due = threading.Event()  # the forwarding thread publishes a central head when set
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        with self.local.write_engine.begin() as conn:
            if (
                conn.execute(
                    sa.select(forward_state.c.target).where(forward_state.c.target == self.target)
                ).first()
                is None
            ):
                conn.execute(
                    forward_state.insert().values(target=self.target, forwarded_seq=0, updated_at=clock())
                )
        if start:
            self.start()

    # -- RecordsWriter ------------------------------------------------------------------------------------

    def write_run(self, record: RunRecord) -> StoredRun:
        stored = self.local.write_run(
            record
        )  # committed locally before we return: that is the acknowledgement
        self._wake.set()
        return stored

    def publish_heads(self) -> None:
        """Sign and publish the local head now and the central one from the forwarding thread (which owns the
        central connection) as soon as the central store answers."""
        self.local.publish_heads()
        if self.signer is not None:
            self._publish_due.set()
            self._wake.set()

    def close(self, flush_timeout: float = 0.0) -> None:
        if flush_timeout > 0:
            self.flush(flush_timeout)
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join()
        self._drop_central()
        self.local.close()

    # -- visible state ------------------------------------------------------------------------------------

    def status(self) -> dict:
        with self.local.engine.connect() as conn:
            return forward_status(conn, self.target)[0]

    @property
    def pending_count(self) -> int:
        return self.status()["pending_count"]

    @property
    def oldest_pending_since(self) -> datetime | None:
        return self.status()["oldest_pending_since"]

    @property
    def last_error(self) -> str | None:
        return self.status()["last_error"]

    def flush(self, timeout: float) -> bool:
        """Wait until nothing is pending (True) or the timeout passes (False)."""
        deadline = time.monotonic() + timeout
        while self.pending_count:
            if time.monotonic() >= deadline:
                return False
            self._wake.set()
            time.sleep(0.05)
        return True

    # -- the forwarding thread ----------------------------------------------------------------------------

    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="records-forwarder", daemon=True)
            self._thread.start()

    def _run(self) -> None:
        backoff = self.retry_interval
        while not self._stop.is_set():
            try:
                sent = self.forward_pending()
                if self._publish_due.is_set():
                    self._central_store().publish_head()  # raises while the central store is away: retried
                    self._publish_due.clear()
                backoff = self.retry_interval
                if sent == 0:
                    self._wake.wait(self.retry_interval)
                    self._wake.clear()
            except Exception as exc:  # any failure of the central side: keep the run queued and retry later
                self._note_error(exc)
                self._drop_central()
                self._stop.wait(backoff)
                backoff = min(backoff * 2, self.max_backoff)

    def forward_pending(self, limit: int = 200) -> int:
        """Forward up to `limit` pending runs in order; returns how many were sent, raises on failure."""
        with self.local.engine.connect() as conn:
            mark = conn.execute(
                sa.select(forward_state.c.forwarded_seq).where(forward_state.c.target == self.target)
            ).scalar_one()
            todo = conn.execute(
                sa.select(runs.c.seq, runs.c.run_id)
                .where(runs.c.seq > mark)
                .order_by(runs.c.seq)
                .limit(limit)
            ).all()
        sent = 0
        for seq, run_id in todo:
            if self._stop.is_set():
                break
            with self.local.engine.connect() as conn:
                record = load_record(conn, run_id)
            if record is None:  # local runs are never deleted: this is a damaged local database
                raise LookupError(f"local run {run_id} (seq {seq}) is gone: it cannot be forwarded")
            self._central_store().write_run(record.model_copy(update={"attempt": None}))
            with self.local.write_engine.begin() as conn:
                conn.execute(
                    forward_state.update()
                    .where(forward_state.c.target == self.target)
                    .values(forwarded_seq=seq, updated_at=self.local.clock(), last_error=None)
                )
            sent += 1
        return sent

    def _central_store(self) -> RecordStore:
        if self._central is None:
            # create_dir=False: a central SQLite file on an absent mount must fail, not be created locally.
            central = RecordStore(self.central_url, policy=self.policy, create_dir=False, signer=self.signer,
                                  heads_chain="central", **self._central_kwargs)
            if self._central_check is not None:
                try:
                    with central.engine.connect() as conn:
                        self._central_check(conn)
                except BaseException:
                    central.close()
                    raise
            self._central = central
        return self._central

    def _drop_central(self) -> None:
        if self._central is not None:
            self._central.close()
            self._central = None

    def _note_error(self, exc: Exception) -> None:
        msg = f"{type(exc).__name__}: {exc}".splitlines()[0][:500]
        try:
            with self.local.write_engine.begin() as conn:
                conn.execute(
                    forward_state.update()
                    .where(forward_state.c.target == self.target)
                    .values(last_error=msg, last_error_at=self.local.clock())
                )
        except Exception:  # the local disk itself failing is reported by the next write_run, not here
            pass
