"""`/healthz` for monitoring: the process answers and the records store can be read. No login is needed, so it
says no more than that: no exception text, no database details (the log has them)."""

from __future__ import annotations

import logging
import time

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

log = logging.getLogger(__name__)
router = APIRouter(tags=["health"])
_STARTED = time.time()


@router.get("/healthz", summary="Liveness and the records store's reachability (no login needed)")
def healthz(request: Request) -> JSONResponse:
    store = request.app.state.store
    try:
        store.chain_head()
        db: dict[str, bool | str] = {"ok": True}
    except Exception:  # a health probe reports, it does not raise
        log.exception("healthz: the records store does not answer")
        db = {"ok": False, "error": "the records store does not answer (the dashboard's log says why)"}
    body = {"ok": db["ok"], "uptime_s": round(time.time() - _STARTED, 1), "db": db}
    return JSONResponse(body, status_code=200 if db["ok"] else 503)
