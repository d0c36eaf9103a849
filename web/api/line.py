"""The line's status (one JSON picture and a server-sent-event stream of it) and the commands people give bays."""

from __future__ import annotations

import json
import logging
import time
from typing import Any, Literal

from fastapi import APIRouter, HTTPException, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import StreamingResponse
from pydantic import BaseModel, ConfigDict, Field

from web.hub import CommandError
from web.line_models import BayState, BayStatus, CommandType
from web.permissions import allowed
from web.security import Principal, require

log = logging.getLogger(__name__)
router = APIRouter(prefix="/api/v1", tags=["line"])
LINE_READ = require("line.read")  # module-level: one dependency object for every route
KEEPALIVE_S = 15.0  # a comment line this often keeps proxies and the browser from dropping an idle stream
# A stream ends after this long and the browser's EventSource reconnects (after RETRY_MS): it bounds how long a
# forgotten stream can hold a server's graceful shutdown when nobody called hub.close().
STREAM_MAX_S = 60.0
RETRY_MS = 1000
# the permission each command needs, checked in the route (the dependency only knows line.read)
COMMAND_PERMISSION: dict[str, str] = {"start": "run.start", "abort": "run.control", "stop": "run.control",
                                      "pause": "run.pause", "resume": "run.pause", "reset": "run.pause",
                                      "clear": "run.start"}


class CommandRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    type: CommandType
    serials: list[str | None] = Field(default_factory=list, max_length=64)  # start: one per slot, null = empty
    reason: str | None = Field(None, max_length=500)


class CommandInfo(BaseModel):
    id: str
    station: str
    bay: str
    type: CommandType
    serials: list[str | None]
    operator: str | None
    batch_id: str | None
    reason: str | None
    status: Literal["queued", "delivered", "ok", "failed"]
    message: str = ""  # the station's answer, or why the dashboard gave up on it
    created_at: float
    delivered_at: float | None
    done_at: float | None


class BayView(BayStatus):
    reported_state: BayState  # `state` reads "offline" while the station is silent; this is its last word
    commands: list[CommandInfo]  # the bay's latest commands, newest first


class StationView(BaseModel):
    station: str
    online: bool
    version: str
    reporter: str  # the user (or token's user) whose credentials the station reports with
    received_at: float
    age_s: float
    station_time: float
    heartbeat_s: float
    forward_pending: int
    forward_error: str | None
    bays: list[BayView]
    recordings: dict | None = None  # files, bytes, max_age_days, max_total_mb: the recordings' disk use and policy


class BayFigures(BaseModel):
    station: str
    bay: str
    units: int  # units whose first attempt started today on this bay
    first_pass: int
    first_pass_yield: float | None
    units_per_hour: int  # of those, the ones started in the last 60 minutes


class Summary(BaseModel):
    date: str
    units: int  # units whose first attempt started today (the dashboard's local day)
    runs: int  # every attempt started today
    first_pass: int
    first_pass_yield: float | None
    units_per_hour: int  # units whose first attempt started in the last 60 minutes (a retest is no new unit)
    bays: list[BayFigures] = []  # the same figures per bay (a unit counts on the bay of its first attempt)
    computed_at: float


class LineView(BaseModel):
    version: int
    time: float
    offline_after_s: float
    stations: list[StationView]
    summary: Summary | None  # None when the records store could not be read (see summary_error)
    summary_error: str | None = None
    serial_pattern: str  # the records store's pattern (a full match); screens check scans against it


def _line(request: Request) -> dict:
    st = request.app.state
    try:
        summary, error = st.hub.summary(st.store), None
    except Exception as exc:  # the line's status must show even when the records store does not answer
        log.warning("line summary unavailable: %s", exc)
        summary, error = None, f"{type(exc).__name__}: {exc}"[:300]
    return {**st.hub.snapshot(), "summary": summary, "summary_error": error,
            "serial_pattern": st.store.policy.serial_pattern}


@router.get("/line", response_model=LineView, summary="Every station and bay, and today's figures")
def line(request: Request, who: Principal = LINE_READ) -> dict:
    return _line(request)


@router.get("/line/stream", summary="Server-sent events: the line's picture on connect and on every change",
            response_class=StreamingResponse,
            responses={200: {"content": {"text/event-stream": {}},
                             "description": "`event: snapshot` with a LineView as data; `: keep-alive` comments"}})
async def stream(request: Request, who: Principal = LINE_READ) -> StreamingResponse:
    hub = request.app.state.hub

    async def events():
        seen = None
        started = last_sent = time.monotonic()
        yield f"retry: {RETRY_MS}\n\n"
        while not hub.closed and time.monotonic() - started < STREAM_MAX_S:
            if seen != hub.version:
                view = await run_in_threadpool(_line, request)
                seen = view["version"]
                yield f"id: {seen}\nevent: snapshot\ndata: {json.dumps(view, separators=(',', ':'))}\n\n"
                last_sent = time.monotonic()
            now = time.monotonic()
            wait = max(0.05, min(KEEPALIVE_S - (now - last_sent), STREAM_MAX_S - (now - started)))
            if await hub.wait_change(seen, wait) == seen and time.monotonic() - last_sent >= KEEPALIVE_S:
                yield ": keep-alive\n\n"
                last_sent = time.monotonic()

    return StreamingResponse(events(), media_type="text/event-stream",
                             headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"})


@router.post("/stations/{station}/bays/{bay}/commands", status_code=202, response_model=CommandInfo,
             summary="Give a bay a command (start with serial numbers, abort, stop, pause, resume, reset)",
             responses={403: {"description": "the role may not give this command"},
                        404: {"description": "no such station or bay"},
                        409: {"description": "the station is offline or the bay's state does not allow it"},
                        422: {"description": "bad serial numbers or arguments"}})
def give_command(station: str, bay: str, body: CommandRequest, request: Request,
                 who: Principal = LINE_READ) -> dict:
    need = COMMAND_PERMISSION[body.type]
    if not allowed(who.role, need):
        raise HTTPException(403, f"the {who.role} role may not {body.type} a run (needs {need})")
    st = request.app.state
    try:
        cmd = st.hub.command(station, bay, body.type, serials=body.serials, operator=who.username,
                             reason=body.reason, check_serial=st.store.policy.check_serial)
    except CommandError as exc:
        raise HTTPException(exc.status, exc.message) from exc
    if body.type == "reset":
        # clearing an e-stop or a gimbal alarm is a person's deliberate act: who, when, why, in the chain
        # (the station records its own event with the drive's registers before and after the clear)
        bay_view: dict[str, Any] = next((b for s in st.hub.snapshot()["stations"] if s["station"] == station
                         for b in s["bays"] if b["bay"] == bay), {})
        st.store.record_event(who.username, "bay.reset", "bays", f"{station}/{bay}",
                              before={"alarms": [{k: a.get(k) for k in ("code", "message")}
                                                 for a in bay_view.get("alarms", [])]},
                              after={"command_id": cmd.id, "reason": body.reason})
    return st.hub.get_command(cmd.id)


@router.get("/commands/{command_id}", response_model=CommandInfo, summary="What became of a command")
def get_command(command_id: str, request: Request, who: Principal = LINE_READ) -> dict:
    c = request.app.state.hub.get_command(command_id)
    if c is None:
        raise HTTPException(404, f"no command {command_id!r}")
    return c
