"""The audit trail and the hash chain: read and verify, never write (audit.read)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, Request

from db import web_queries as wq
from web.api.records import Name64, Since, Until, run_filter, utc
from web.security import Principal, require

Auditor = Annotated[Principal, require("audit.read")]
router = APIRouter(prefix="/api/v1", tags=["records"])
# seqs are BIGINTs: a larger before_seq names no row, and SQLite cannot even bind it (it was a 500)
MAX_SEQ = 2**63 - 1


@router.get("/audit", summary="The audit trail, newest first")
def audit(request: Request, p: Auditor,
          target_table: Annotated[str | None, Query(pattern=r"^[a-z_]{1,64}$")] = None,
          target_id: Annotated[str | None, Query(min_length=1, max_length=64)] = None,
          actor: Name64 = None, action: Annotated[str | None, Query(min_length=1, max_length=64,
                                                                    description="actions beginning with this")] = None,
          since: Since = None, until: Until = None,
          before_seq: Annotated[int | None, Query(ge=1, le=MAX_SEQ,
                                                  description="older than this seq (next page)")] = None,
          limit: Annotated[int, Query(ge=1, le=500)] = 100) -> dict[str, Any]:
    run_filter(since=since, until=until)  # validates the window
    with request.app.state.store.engine.connect() as conn:
        events = wq.audit_trail(conn, target_table=target_table, target_id=target_id, actor=actor,
                                action_prefix=action, since=utc(since), until=utc(until), before_seq=before_seq,
                                limit=limit)
    nxt = events[-1]["seq"] if len(events) == limit else None
    return {"events": events, "next_before_seq": nxt}


@router.get("/chain/head", summary="The hash chain's current head (keep it outside the database)")
def chain_head(request: Request, p: Auditor) -> dict[str, Any]:
    head = request.app.state.store.chain_head()
    return {"head": None if head is None else f"{head.seq}:{head.row_hash}",
            **(head.model_dump() if head else {"seq": 0, "row_hash": None})}


@router.get("/chain/verify", summary="Walk the hash chain and name the first row that is not as written")
def chain_verify(request: Request, p: Auditor,
                 expect_head: Annotated[str | None, Query(pattern=r"^\d+:[0-9a-f]{64}$",
                                                          description="a head exported earlier, SEQ:SHA256")] = None
                 ) -> dict[str, Any]:
    res = request.app.state.store.verify(expect_head)
    prob = res.problem
    return {"ok": res.ok, "rows": res.rows, "runs": res.runs, "audit_events": res.audit_events,
            "head": None if res.head is None else f"{res.head.seq}:{res.head.row_hash}",
            "problem": None if prob is None else {"kind": prob.kind, "table": prob.table, "seq": prob.seq,
                                                  "row_id": prob.row_id, "detail": prob.detail, "text": str(prob)},
            "notes": res.notes}


