"""The line's batch queue: submit serial numbers (a list, or CSV text as an MES would send), follow a
batch, cancel what is still queued. Stations take plates from it automatically when their bays are idle."""

from __future__ import annotations

import csv
import io
import uuid

from fastapi import APIRouter, HTTPException, Request
from pydantic import BaseModel, Field, model_validator

from db.batches import BatchError
from web.security import Principal, require

router = APIRouter(prefix="/api/v1", tags=["batches"])
BATCH_SUBMIT = require("batch.submit")  # module-level: one dependency object per permission
BATCH_READ = require("batch.read")


class BatchIn(BaseModel):
    serials: list[str] = Field(default_factory=list, max_length=10_000)
    csv: str | None = Field(None, max_length=1_000_000, description="CSV text; the first column holds serials")
    note: str = Field("", max_length=500)

    @model_validator(mode="after")
    def _one_source(self):
        if bool(self.serials) == bool(self.csv):
            raise ValueError("give either `serials` or `csv`")
        return self

    def all_serials(self) -> list[str]:
        if self.serials:
            return self.serials
        rows = [r[0].strip() for r in csv.reader(io.StringIO(self.csv)) if r and r[0].strip()]
        if rows and rows[0].lower() in ("serial", "serial_number", "sn"):
            rows = rows[1:]
        return rows


class Counts(BaseModel):
    queued: int
    assigned: int
    done: int
    refused: int
    cancelled: int


class BatchItem(BaseModel):
    position: int
    serial: str
    state: str
    station: str | None = None
    bay: str | None = None
    command_id: str | None = None
    acked: bool
    assigned_at: str | None = None
    finished_at: str | None = None
    outcome: str | None = None
    run_id: str | None = None
    tries: int
    message: str | None = None


class BatchOut(BaseModel):
    batch_id: str
    created_at: str
    created_by: str
    note: str
    total: int
    counts: Counts
    items: list[BatchItem] | None = None


def _queue(request: Request):
    return request.app.state.batches


def _uuid(batch_id: str) -> uuid.UUID:
    try:
        return uuid.UUID(batch_id)
    except ValueError:
        raise HTTPException(404, f"no batch {batch_id!r}") from None


@router.post("/batches", status_code=201, response_model=BatchOut, summary="Queue a batch of serial numbers")
def submit(body: BatchIn, request: Request, p: Principal = BATCH_SUBMIT) -> BatchOut:
    try:
        return BatchOut.model_validate(_queue(request).submit(body.all_serials(), p.username, body.note))
    except BatchError as exc:
        raise HTTPException(422, str(exc)) from None


@router.get("/batches", response_model=list[BatchOut], summary="The latest batches with their counts")
def list_batches(request: Request, _: Principal = BATCH_READ) -> list[BatchOut]:
    return [BatchOut.model_validate(b) for b in _queue(request).list()]


@router.get("/batches/{batch_id}", response_model=BatchOut, summary="A batch and every unit in it")
def get_batch(batch_id: str, request: Request, _: Principal = BATCH_READ) -> BatchOut:
    b = _queue(request).get(_uuid(batch_id))
    if b is None:
        raise HTTPException(404, f"no batch {batch_id!r}")
    return BatchOut.model_validate(b)


@router.post("/batches/{batch_id}/cancel", response_model=BatchOut, summary="Cancel the units still queued")
def cancel(batch_id: str, request: Request, p: Principal = BATCH_SUBMIT) -> BatchOut:
    q, bid = _existing(request, batch_id)
    q.cancel(bid, p.username)
    return BatchOut.model_validate(q.get(bid))


@router.post("/batches/{batch_id}/requeue", response_model=BatchOut,
             summary="Queue again the units an operator aborted")
def requeue(batch_id: str, request: Request, p: Principal = BATCH_SUBMIT) -> BatchOut:
    q, bid = _existing(request, batch_id)
    q.requeue_aborted(bid, p.username)
    return BatchOut.model_validate(q.get(bid))


def _existing(request: Request, batch_id: str):
    """The queue and the batch's id, or 404 when there is no such batch."""
    q = _queue(request)
    bid = _uuid(batch_id)
    if q.get(bid, items=False) is None:
        raise HTTPException(404, f"no batch {batch_id!r}")
    return q, bid
