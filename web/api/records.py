"""Records: search runs, a unit's whole history, one run's complete record and its plots, the MCAP download,
dispositions (appended, never editing). The audit trail and chain are in web/api/audit.py, exports in
web/api/exports.py.

Nothing here changes a record: there is no PUT, PATCH or DELETE on any of these paths (the router answers
405), and a disposition is a new row that refers to the run."""

from __future__ import annotations

import hashlib
import uuid
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException, Query, Request
from fastapi import Path as PathParam
from fastapi.responses import FileResponse, Response
from pydantic import BaseModel, ConfigDict, Field

from db import queries as q
from db import web_queries as wq
from db.models import RunOutcome
from station.recipes.words import explain_dict
from station.recording.retention import removed_entry
from web.permissions import allowed
from web.plots import RecordingCache, unit_cut, unit_plots
from web.security import Principal, require

Reader = Annotated[Principal, require("records.read")]
Disposer = Annotated[Principal, require("disposition.add")]
router = APIRouter(prefix="/api/v1", tags=["records"])

SERIAL_RE = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$"
Serial = Annotated[str, PathParam(pattern=SERIAL_RE, description="the unit's serial number")]
SerialPrefix = Annotated[str | None, Query(pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$",
                                           description="serial numbers beginning with this")]
Name64 = Annotated[str | None, Query(min_length=1, max_length=64)]
Since = Annotated[datetime | None, Query(description="started at or after (ISO 8601; no zone means UTC)")]
Until = Annotated[datetime | None, Query(description="started before (ISO 8601; no zone means UTC)")]
_PLOTS = RecordingCache(unit_plots)
_CUTS = RecordingCache(unit_cut, size=4)  # a unit's cut is about an eighth of its plate's file
_404: dict[int | str, dict[str, Any]] = {404: {"description": "not found (the detail says what)"}}


def utc(t: datetime | None) -> datetime | None:
    if t is None:
        return None
    # far from datetime's ends, so a default window or a bucket step never overflows it
    if not 1900 <= t.year <= 9000:
        raise HTTPException(422, "times must lie between the years 1900 and 9000")
    return t.replace(tzinfo=UTC) if t.tzinfo is None else t.astimezone(UTC)


def run_filter(serial_prefix=None, outcome=None, station=None, recipe=None, since=None, until=None,
               serial=None) -> wq.WebFilter:
    since, until = utc(since), utc(until)
    if since and until and since >= until:
        raise HTTPException(422, "`since` must be before `until`")
    return wq.WebFilter(serial=serial, since=since, until=until, station=station, recipe=recipe, outcome=outcome,
                        serial_prefix=serial_prefix)


# -- search -----------------------------------------------------------------------------------------------

class RunSummary(BaseModel):
    run_id: uuid.UUID
    serial: str
    attempt: int
    station: str
    bay: str
    slot: int
    operator: str
    recipe_name: str
    recipe_version: str
    started_at: str
    ended_at: str
    outcome: str
    failure_code: str | None
    failure_message: str | None
    seq: int


class RunPage(BaseModel):
    items: list[RunSummary]
    limit: int
    offset: int
    more: bool = Field(description="another page follows")
    next_offset: int | None
    exact_unit: str | None = Field(None, description="the serial asked for, when a unit has exactly that serial")


@router.get("/runs", response_model=RunPage, summary="Search runs, newest first")
def search_runs(request: Request, p: Reader, serial: SerialPrefix = None,
                outcome: RunOutcome | None = None, station: Name64 = None, recipe: Name64 = None,
                since: Since = None, until: Until = None, limit: Annotated[int, Query(ge=1, le=200)] = 50,
                offset: Annotated[int, Query(ge=0, le=100_000)] = 0) -> RunPage:
    f = run_filter(serial, outcome, station, recipe, since, until)
    with request.app.state.store.engine.connect() as conn:
        items, more = wq.search_runs(conn, f, limit, offset)
        exact = None
        if serial and q.find_runs(conn, q.RunFilter(serial=serial), limit=1):
            exact = serial
    return RunPage(items=items, limit=limit, offset=offset, more=more, next_offset=offset + limit if more else None,
                   exact_unit=exact)


# -- records ----------------------------------------------------------------------------------------------

def _roots(request: Request) -> list[Path]:
    return [Path(r).resolve() for r in request.app.state.cfg.recordings_roots]


def resolve_recording(request: Request, mcap_path: str | None) -> Path:
    """The recording's file, if it lies under one of the configured roots (after resolving `..` and symbolic
    links) and still exists; HTTPException otherwise."""
    if not mcap_path:
        raise HTTPException(404, "this run has no recording")
    roots = _roots(request)
    p = Path(mcap_path)
    candidates = [p] if p.is_absolute() else [r / p for r in roots]
    for c in candidates:
        real = c.resolve()
        if any(real.is_relative_to(r) for r in roots):
            if not real.is_file():
                if (gone := removed_entry(real)) is not None:
                    raise HTTPException(410, f"recording removed under the retention policy on "
                                             f"{gone.get('removed_at', '?')[:10]} ({gone.get('reason')}; "
                                             f"SHA-256 {gone.get('sha256')}, audited)")
                raise HTTPException(404, f"the recording {p.name} is no longer on disk where the run stored it "
                                         f"({mcap_path})")
            return real
    raise HTTPException(403, "the recording's path lies outside the dashboard's recordings roots; it is not served")


def _recording_info(request: Request, rec: dict) -> dict:
    art = rec["artifacts"]["mcap"]
    base = f"/api/v1/runs/{rec['run_id']}"
    try:
        resolve_recording(request, art["path"])
        ok, why = True, None
    except HTTPException as exc:
        ok, why = False, exc.detail
    removed = not ok and str(why).startswith("recording removed under")  # by the station's retention policy
    return {"available": ok, "reason": why, "removed": removed, "download": f"{base}/recording" if ok else None,
            "plate_download": f"{base}/recording?plate=true" if ok else None,
            "plots": f"{base}/plots" if ok else None, "sha256": art["sha256"], "size": art["size"]}


def _pairs(params: list[dict]) -> list[dict]:
    """The unit's and the host's value of each parameter side by side."""
    rows: dict[str, dict] = {}
    for prm in params:
        r = rows.setdefault(prm["name"], {"name": prm["name"], "unit": prm["unit"], "unit_value": None,
                                          "host_value": None, "host_sigma": None})
        if prm["source"] == "unit":
            r["unit_value"] = prm["value"]
        else:
            r["host_value"], r["host_sigma"] = prm["value"], prm["sigma"]
        r["unit"] = r["unit"] or prm["unit"]
    for r in rows.values():
        u, h = r["unit_value"], r["host_value"]
        r["difference"] = None if u is None or h is None else h - u
    return list(rows.values())


def _present(request: Request, p: Principal, rec: dict) -> dict:
    rec = dict(rec)
    rec["parameter_pairs"] = _pairs(rec["parameters"])
    rec["recording"] = _recording_info(request, rec)
    rec["failing"] = [m["name"] for m in rec["measurements"] if m["outcome"] == "FAIL"]
    # plain words (station/recipes/words.py), numbers filled in: the run page leads with them
    rec["failure_words"] = explain_dict(rec["failure_code"], rec["measurements"])
    rec["failing_words"] = [{"name": n, **explain_dict(n, rec["measurements"])} for n in rec["failing"]]
    if not allowed(p.role, "audit.read"):
        rec.pop("audit", None)  # the audit trail is for roles with audit.read
    return rec


@router.get("/units/{serial}", summary="A unit's whole history: every attempt, dispositions, its status",
            responses=_404)
def unit_history(serial: Serial, request: Request, p: Reader) -> dict[str, Any]:
    store = request.app.state.store
    with store.engine.connect() as conn:
        attempts = q.runs_by_serial(conn, serial)
    if not attempts:
        raise HTTPException(404, f"no records for serial {serial}")
    status = store.unit_status(serial)
    disps = sorted((d for a in attempts for d in a["dispositions"]), key=lambda d: d["at"])
    return {"serial": serial, "product": attempts[-1]["product"], "status": status.model_dump(mode="json"),
            "attempts": [_present(request, p, a) for a in attempts], "dispositions": disps,
            "can_dispose": allowed(p.role, "disposition.add")}


def _record(request: Request, run_id: uuid.UUID) -> dict:
    with request.app.state.store.engine.connect() as conn:
        row = wq.run_row(conn, run_id)
        if row is None:
            raise HTTPException(404, f"no run {run_id}")
        return q.complete_record(conn, row)


@router.get("/runs/{run_id}", summary="One run's complete record", responses=_404)
def run_record(run_id: uuid.UUID, request: Request, p: Reader) -> dict[str, Any]:
    rec = _present(request, p, _record(request, run_id))
    rec["can_dispose"] = allowed(p.role, "disposition.add")
    return rec


@router.get("/runs/{run_id}/plots", summary="Plot data from the run's recording, for this run's unit",
            responses={**_404, 410: {"description": "the station's retention policy removed the recording"}})
def run_plots(run_id: uuid.UUID, request: Request, p: Reader) -> dict[str, Any]:
    rec = _record(request, run_id)
    path = resolve_recording(request, rec["artifacts"]["mcap"]["path"])
    data = _PLOTS.get(path, rec["serial"])
    return {"run_id": str(run_id), **data}


@router.get("/runs/{run_id}/recording", summary="Download the unit's MCAP recording (or its plate's whole file)",
            response_class=FileResponse,
            responses={**_404, 403: {"description": "the stored path is outside the recordings roots"},
                       409: {"description": "the file on disk is not the size the record says"},
                       410: {"description": "the station's retention policy removed the recording (audited)"}})
def run_recording(run_id: uuid.UUID, request: Request, p: Reader,
                  plate: Annotated[bool, Query(description="the plate's whole file, every unit's channels")] = False
                  ) -> Response:
    """By default this run's unit only: its channels and the plate's shared ones (start, stop, engine, steps,
    gimbal, its own /io frames), cut from the plate's file, still a valid MCAP. `X-Recording-SHA256` is the
    served file's hash; `X-Plate-Recording-SHA256` the recorded plate file's, as the record holds it."""
    rec = _record(request, run_id)
    art = rec["artifacts"]["mcap"]
    path = resolve_recording(request, art["path"])
    if art["size"] is not None and path.stat().st_size != art["size"]:
        raise HTTPException(409, f"{path.name} is {path.stat().st_size} bytes but the record says {art['size']}: "
                                 "it is not the file the run wrote")
    if plate:
        headers = {"X-Recording-SHA256": art["sha256"]} if art["sha256"] else {}
        return FileResponse(path, media_type="application/octet-stream", filename=path.name, headers=headers)
    data = _CUTS.get(path, rec["serial"])
    name = f"{path.stem}_{rec['serial']}.mcap"
    headers = {"Content-Disposition": f'attachment; filename="{name}"',
               "X-Recording-SHA256": hashlib.sha256(data).hexdigest(),
               **({"X-Plate-Recording-SHA256": art["sha256"]} if art["sha256"] else {})}
    return Response(data, media_type="application/octet-stream", headers=headers)


# -- dispositions -----------------------------------------------------------------------------------------

class DispositionIn(BaseModel):
    # extra="forbid": an `actor` (or anything else) in the body is refused, not silently dropped
    model_config = ConfigDict(extra="forbid")
    kind: Literal["override", "retest", "scrap", "correction"]
    justification: str = Field(min_length=3, max_length=4000)
    new_outcome: RunOutcome | None = Field(None, description="overrides only: the run's outcome from now on")
    details: dict[str, Any] | None = Field(None, description="corrections only: field -> corrected value")


@router.post("/runs/{run_id}/dispositions", status_code=201, summary="Append a disposition to a run",
             responses={**_404, 403: {"description": "the role may not dispose"}})
def add_disposition(run_id: uuid.UUID, body: DispositionIn, request: Request,
                    p: Disposer) -> dict[str, Any]:
    store = request.app.state.store
    try:
        d = store.add_disposition(run_id, body.kind, p.username, body.justification, body.new_outcome,
                                  body.details)
    except KeyError as exc:
        raise HTTPException(404, f"no run {run_id}") from exc
    except PermissionError as exc:
        raise HTTPException(403, str(exc)) from exc
    except ValueError as exc:
        raise HTTPException(422, str(exc)) from exc
    return {"disposition": d.model_dump(mode="json"), "status": store.unit_status(d.serial).model_dump(mode="json")}
