"""A fixture's metrology from the records store: its model versions and the checks made against them."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Path, Query, Request

from web.security import Principal, require

router = APIRouter(prefix="/api/v1", tags=["fixtures"])
RECORDS_READ = require("records.read")


def _plain(row: dict) -> dict:
    return {k: (v.isoformat() if hasattr(v, "isoformat") else v) for k, v in row.items()}


@router.get("/fixtures/{fixture_id}", summary="A fixture's model versions (oldest first) and its latest checks "
            "(newest first), each with its residuals", responses={404: {"description": "no such fixture"}})
def fixture(request: Request, fixture_id: str = Path(min_length=1, max_length=64),
            checks: int = Query(200, ge=1, le=1000, description="how many of the latest checks"),
            who: Principal = RECORDS_READ) -> dict:
    store = request.app.state.store
    models = store.fixture_models(fixture_id)
    recent = store.fixture_checks(fixture_id, checks)
    if not models and not recent:
        raise HTTPException(404, f"fixture {fixture_id!r} has no model and no check in the records")
    return {"fixture_id": fixture_id, "models": [_plain(m) for m in models], "checks": [_plain(c) for c in recent]}
