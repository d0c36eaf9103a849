"""Exports of matching runs, CSV or JSON, streamed in constant memory (records.read)."""

from __future__ import annotations

import contextlib
import queue
import threading
from datetime import UTC, datetime

from fastapi import APIRouter, Request
from fastapi.responses import StreamingResponse

from db import export as db_export
from db.models import RunOutcome
from web.api.records import Name64, Reader, SerialPrefix, Since, Until, run_filter
from web.permissions import allowed

router = APIRouter(prefix="/api/v1", tags=["records"])


class _QueueWriter:
    """A file-like object for db.export that hands chunks of ~64 KiB to the response through a bounded queue,
    so the export streams in constant memory; `stop` (the client went away) ends the export."""

    def __init__(self, q: queue.Queue, stop: threading.Event) -> None:
        self.q, self.stop, self.size = q, stop, 0
        self.buf: list[str] = []

    def write(self, s: str) -> int:
        self.buf.append(s)
        self.size += len(s)
        if self.size >= 1 << 16:
            self.flush()
        return len(s)

    def flush(self) -> None:
        if self.buf:
            self._put("".join(self.buf))
            self.buf, self.size = [], 0

    def _put(self, item) -> None:
        while True:
            if self.stop.is_set():
                raise _Cancelled
            try:
                self.q.put(item, timeout=0.5)
                return
            except queue.Full:
                continue


class _Cancelled(Exception):
    pass


def _streamed(store, fn):
    """Run `fn(conn, out)` in a thread; yield what it writes."""
    q_: queue.Queue = queue.Queue(maxsize=16)
    stop = threading.Event()
    out = _QueueWriter(q_, stop)
    done = object()

    def produce():
        try:
            with store.engine.connect() as conn:
                fn(conn, out)
            out.flush()
            out._put(done)
        except _Cancelled:
            pass
        except Exception as exc:  # handed to the response, which ends the body early
            with contextlib.suppress(_Cancelled):
                out._put(exc)

    def gen():
        t = threading.Thread(target=produce, name="export", daemon=True)
        t.start()
        try:
            while True:
                item = q_.get()
                if item is done:
                    return
                if isinstance(item, Exception):
                    raise item
                yield item
        finally:
            stop.set()

    return gen()


def _export_name(ext: str) -> str:
    return f"nt-ars-runs-{datetime.now(UTC).strftime('%Y%m%dT%H%M%SZ')}.{ext}"


@router.get("/export.csv", summary="Export matching runs as CSV (one row per run), streamed",
            response_class=StreamingResponse)
def export_csv(request: Request, p: Reader, serial: SerialPrefix = None,
               outcome: RunOutcome | None = None, station: Name64 = None, recipe: Name64 = None,
               since: Since = None, until: Until = None) -> StreamingResponse:
    f = run_filter(serial, outcome, station, recipe, since, until)
    body = _streamed(request.app.state.store, lambda conn, out: db_export.export_csv(conn, f, out))
    return StreamingResponse(body, media_type="text/csv; charset=utf-8",
                             headers={"Content-Disposition": f'attachment; filename="{_export_name("csv")}"'})


@router.get("/export.json", summary="Export matching runs' complete records as JSON, streamed",
            response_class=StreamingResponse)
def export_json(request: Request, p: Reader, serial: SerialPrefix = None,
                outcome: RunOutcome | None = None, station: Name64 = None, recipe: Name64 = None,
                since: Since = None, until: Until = None) -> StreamingResponse:
    f = run_filter(serial, outcome, station, recipe, since, until)
    store = request.app.state.store
    head = store.chain_head()
    head_d = None if head is None else {"seq": head.seq, "row_hash": head.row_hash}
    audit = allowed(p.role, "audit.read")  # the audit trail is for auditors, as on the unit page
    body = _streamed(store, lambda conn, out: db_export.export_json(conn, f, out, head=head_d, with_audit=audit))
    return StreamingResponse(body, media_type="application/json",
                             headers={"Content-Disposition": f'attachment; filename="{_export_name("json")}"'})
