"""A station service's side: it posts its status and gets back the commands (and batch work) waiting for it.

Only a station account (role `station`) reports, and only as the one station it is bound to: anything else is
403 and a `station.refused` audit event, so no technician or other station can collect a station's commands,
answer for it or claim its plates."""

from __future__ import annotations

from fastapi import APIRouter, Depends, HTTPException, Request
from fastapi.concurrency import run_in_threadpool

from web.line_models import ReportAnswer, StationReport
from web.permissions import allowed
from web.security import Principal, authenticate

router = APIRouter(prefix="/api/v1", tags=["stations"])


async def _reporter(station: str, request: Request) -> Principal:
    """`require("station.report")`, except that a logged-in caller without it (a person) is audited too."""
    p = authenticate(request)
    if p is None:
        raise HTTPException(401, "log in first", headers={"WWW-Authenticate": "Bearer"})
    if not allowed(p.role, "station.report"):
        why = f"{p.username} is a {p.role}, not a station account"
        await run_in_threadpool(request.app.state.refusals.refuse, p.username, station[:64], "report", why,
                                key=station)
        raise HTTPException(403, f"the {p.role} role may not station.report: {why}")
    return p


_reporter.permission = "station.report"  # type: ignore[attr-defined]  # read by the permission-matrix test
STATION_REPORT = Depends(_reporter)


@router.post("/stations/{station}/report", response_model=ReportAnswer,
             summary="A station reports its status; the answer carries the commands queued for it",
             responses={403: {"description": "the credentials are not this station's account"},
                        422: {"description": "the body is not a StationReport"}})
async def report(station: str, body: StationReport, request: Request,
                 who: Principal = STATION_REPORT) -> ReportAnswer:
    st = request.app.state
    if who.role != "station" or who.station is None or who.station != station or body.station != station:
        claimed = body.station if body.station != station else station
        why = (f"{who.username} is bound to station {who.station}" if who.station
               else f"{who.username} is a {who.role}, not a station account")
        await run_in_threadpool(st.refusals.refuse, who.username, claimed[:64], "report", why, key=claimed)
        raise HTTPException(403, f"these credentials may not report as station {claimed!r}: {why}")
    for ack in body.acks:  # the hub ignores them; the attempt is worth a record
        c = st.hub.get_command(ack.id)
        if c is not None and c["station"] != station:
            await run_in_threadpool(st.refusals.refuse, who.username, station, "ack",
                                    f"command {ack.id} is for station {c['station']}", key=ack.id)
    return await st.hub.report(body, reporter=who.username)
