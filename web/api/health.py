"""`/healthz` for monitoring: the process answers and the records store can be read."""

from __future__ import annotations

import time

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

router = APIRouter(tags=["health"])
_STARTED = time.time()


@router.get("/healthz", summary="Liveness and the records store's reachability (no login needed)")
def healthz(request: Request) -> JSONResponse:
    store = request.app.state.store
    try:
        head = store.chain_head()
        db = {"ok": True, "dialect": store.dialect, "chain_seq": head.seq if head else 0}
    except Exception as exc:  # a health probe reports, it does not raise
        db = {"ok": False, "error": f"{type(exc).__name__}: {exc}"[:300]}
    hub = request.app.state.hub
    body = {"ok": db["ok"], "uptime_s": round(time.time() - _STARTED, 1), "db": db,
            "stations": hub.station_count() if hasattr(hub, "station_count") else None}
    return JSONResponse(body, status_code=200 if db["ok"] else 503)
