"""The records the station hands to the store, and what the store answers.

Everything here is JSON-friendly (pydantic v2): the station builds a `RunRecord` once a run has ended, and the
same model is what store-and-forward re-reads from the local database and sends to the central one.
"""

from __future__ import annotations

import math
from datetime import UTC, datetime
from typing import Literal, Protocol
from uuid import UUID

from pydantic import BaseModel, ConfigDict, Field, field_validator

RunOutcome = Literal["PASS", "FAIL", "ERROR", "ABORTED", "INTERRUPTED"]
MeasurementOutcome = Literal["PASS", "FAIL", "SKIP"]
ParameterSource = Literal["unit", "host"]
DispositionKind = Literal["override", "retest", "scrap", "correction"]
Role = Literal["operator", "technician", "quality", "admin", "station"]

RUN_OUTCOMES: tuple[str, ...] = ("PASS", "FAIL", "ERROR", "ABORTED", "INTERRUPTED")
DISPOSITION_KINDS: tuple[str, ...] = ("override", "retest", "scrap", "correction")
# "station" is a station service's account, bound to one station name (users.station); no person has it
ROLES: tuple[str, ...] = ("operator", "technician", "quality", "admin", "station")
PERSON_ROLES: tuple[str, ...] = ("operator", "technician", "quality", "admin")


def _finite(value: float | None, field: str) -> float | None:
    # NaN/inf are not JSON and are unequal to themselves, which would break the hash chain's canonical form.
    if value is not None and not math.isfinite(value):
        raise ValueError(f"{field} must be a finite number or null, got {value!r}")
    return value


def _utc(value: datetime) -> datetime:
    # Naive datetimes are refused: a record years later must say unambiguously when it happened.
    if value.tzinfo is None or value.utcoffset() is None:
        raise ValueError("datetimes must be timezone-aware (UTC)")
    return value.astimezone(UTC)


class _Record(BaseModel):
    model_config = ConfigDict(frozen=True)

    @field_validator("*")
    @classmethod
    def _no_nul(cls, v, info):
        # PostgreSQL text cannot hold NUL: refuse it here rather than have the central store refuse the record
        # later and stall the forwarding queue behind it.
        if isinstance(v, str) and "\x00" in v:
            raise ValueError(f"{info.field_name} contains a NUL character")
        return v


class Measurement(_Record):
    name: str = Field(min_length=1, max_length=200)
    value: float | None
    unit: str = Field(default="", max_length=32)
    low: float | None = None
    high: float | None = None
    outcome: MeasurementOutcome

    @field_validator("value", "low", "high")
    @classmethod
    def _check_finite(cls, v: float | None, info) -> float | None:
        return _finite(v, info.field_name)


class Parameter(_Record):
    name: str = Field(min_length=1, max_length=200)
    source: ParameterSource
    value: float
    sigma: float | None = None
    unit: str = Field(default="", max_length=32)

    @field_validator("value", "sigma")
    @classmethod
    def _check_finite(cls, v: float | None, info) -> float | None:
        return _finite(v, info.field_name)


class RunRecord(_Record):
    """One attempt at calibrating one unit, as the station saw it (times from the station's clock, UTC)."""

    run_id: UUID
    serial: str = Field(min_length=1, max_length=64)
    product: str = Field(default="NT-ARS", min_length=1, max_length=64)
    attempt: int | None = Field(default=None, ge=1)  # None: the store assigns previous attempts + 1
    # Lengths match the schema: PostgreSQL enforces them, and a record refused by the central store would
    # block the forwarding queue, so they are refused here, when the station builds the record.
    station: str = Field(min_length=1, max_length=64)
    bay: str = Field(max_length=64)
    slot: int
    operator: str = Field(min_length=1, max_length=64)
    recipe_name: str = Field(min_length=1, max_length=128)
    recipe_version: str = Field(max_length=64)
    recipe_sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    software_version: str = Field(max_length=64)
    fixture_id: str = Field(max_length=64)
    # The version of the fixture model (db fixture_models, per fixture_id) the run calibrated with; None when
    # the run used no stored model (an ideal one, a file, or a record from before fixture models existed).
    fixture_model_version: int | None = Field(default=None, ge=1)
    started_at: datetime
    ended_at: datetime
    outcome: RunOutcome
    failure_code: str | None = Field(default=None, max_length=64)
    failure_message: str | None = None
    mcap_path: str | None = None
    mcap_sha256: str | None = Field(default=None, pattern=r"^[0-9a-f]{64}$")
    mcap_size: int | None = Field(default=None, ge=0)
    measurements: list[Measurement] = Field(default_factory=list)
    parameters: list[Parameter] = Field(default_factory=list)

    @field_validator("started_at", "ended_at")
    @classmethod
    def _check_utc(cls, v: datetime) -> datetime:
        return _utc(v)


class StoredRun(BaseModel):
    """The store's acknowledgement: returned only after the transaction holding the run has committed."""

    run_id: UUID
    serial: str
    attempt: int
    seq: int
    row_hash: str
    duplicate: bool = False  # True when the run_id was already stored (idempotent re-send)


class Disposition(BaseModel):
    disposition_id: UUID
    run_id: UUID
    serial: str
    kind: DispositionKind
    actor: str
    justification: str
    new_outcome: RunOutcome | None = None
    details: dict | None = None
    at: datetime


class UnitStatus(BaseModel):
    serial: str
    status: str  # UNTESTED, SCRAPPED, or the effective outcome of the latest attempt
    attempts: int  # every attempt stored, whatever its outcome
    counted_attempts: int  # the attempts that count against the recipe's limit
    allowed_attempts: int | None  # max_attempts + authorised retests; None when no limit applies
    can_test: bool
    latest_run_id: UUID | None = None
    latest_outcome: str | None = None
    reason: str = ""


class ChainHead(BaseModel):
    seq: int
    row_hash: str
    table: str | None = None
    row_id: str | None = None


class RecordsWriter(Protocol):
    """What the station's run engine needs: store a finished run durably, then let go."""

    def write_run(self, record: RunRecord) -> StoredRun: ...

    def close(self) -> None: ...


def utcnow() -> datetime:
    return datetime.now(UTC)
