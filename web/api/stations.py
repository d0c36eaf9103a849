"""A station service's side: it posts its status and gets back the commands (and batch work) waiting for it."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request

from web.line_models import ReportAnswer, StationReport
from web.security import Principal, require

router = APIRouter(prefix="/api/v1", tags=["stations"])
STATION_REPORT = require("station.report")


@router.post("/stations/{station}/report", response_model=ReportAnswer,
             summary="A station reports its status; the answer carries the commands queued for it",
             responses={422: {"description": "the body is not a StationReport, or names another station"}})
async def report(station: str, body: StationReport, request: Request,
                 who: Principal = STATION_REPORT) -> ReportAnswer:
    if body.station != station:
        raise HTTPException(422, f"the report is for station {body.station!r} but was posted to {station!r}")
    return await request.app.state.hub.report(body, reporter=who.username)
