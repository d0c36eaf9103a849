"""The JSON a station reports and the commands it is sent: the contract between the station service and
the dashboard (station/service produces plain dicts of this shape; it does not import web)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

BayState = Literal["idle", "loading", "running", "paused", "stopping", "faulted", "offline"]
SlotOutcome = Literal["PASS", "FAIL", "ERROR", "ABORTED", "INTERRUPTED"]
CommandType = Literal["start", "abort", "stop", "pause", "resume", "reset", "clear"]
Name = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Alarm(_Strict):
    code: str = Field(max_length=64)
    message: str = Field(max_length=500)
    since: float  # UNIX seconds
    severity: Literal["warning", "fault"] = "fault"
    plain: str | None = Field(None, max_length=300)  # station.recipes.words: the reason in plain words
    action: str | None = Field(None, max_length=300)  # and what to do


class SlotStatus(_Strict):
    slot: int = Field(ge=1, le=64)  # 1-based, as printed on the plate
    serial: str | None = Field(None, max_length=64)
    outcome: SlotOutcome | None = None  # None while the unit is still being calibrated
    failure_code: str | None = Field(None, max_length=64)
    reason: str | None = Field(None, max_length=500)  # the station's own message, with its details
    plain: str | None = Field(None, max_length=300)  # station.recipes.words: the reason in plain words, numbers in
    action: str | None = Field(None, max_length=300)  # and what to do about it
    run_id: str | None = Field(None, max_length=64)  # the record's id once stored


class StepStatus(_Strict):
    index: int = Field(ge=0)  # 0-based index of the step in the plan
    count: int = Field(ge=1)
    label: str = Field(max_length=200)


class BayStatus(_Strict):
    bay: str = Name
    state: BayState
    run_uid: str | None = Field(None, max_length=64)
    recipe: str | None = Field(None, max_length=128)
    operator: str | None = Field(None, max_length=64)
    step: StepStatus | None = None
    progress: float = Field(0.0, ge=0.0, le=1.0)  # fraction of the plan's predicted duration done
    elapsed_s: float | None = Field(None, ge=0)  # on the fixture's clock
    expected_s: float | None = Field(None, ge=0)  # the recipe's predicted cycle time
    last_cycle_s: float | None = Field(None, ge=0)  # the last plate's cycle, on the fixture's clock
    last_expected_s: float | None = Field(None, ge=0)  # the last plate's own prediction
    slots: list[SlotStatus] = Field(default_factory=list, max_length=64)
    alarms: list[Alarm] = Field(default_factory=list, max_length=50)
    changed_at: float = 0.0  # UNIX seconds of the last state or step change (for the live-delay figure)
    plate_size: int = Field(8, ge=1, le=64)
    accepts_batch: bool = True  # takes work from the line's batch queue when idle
    holding: bool = False  # the last plate is the operator's (verdicts shown) until she clears it
    last_exit: str | None = Field(None, max_length=16)  # how the plate on the bay ended: success|fail|error|abort
    fixture_id: str | None = Field(None, max_length=64)  # the fixture the bay's plates calibrate with
    fixture_check: bool = False  # production needs a recent passing check (its alarms say when it is due/failed)


class CommandAck(_Strict):
    id: str = Field(max_length=64)
    ok: bool
    message: str = Field("", max_length=500)


class FinishedUnit(_Strict):
    """A unit whose plate ended, reported until a report carrying it has been answered (at least once)."""

    batch_id: str | None = Field(None, max_length=64)
    command_id: str | None = Field(None, max_length=64)
    bay: str = Name
    serial: str = Field(max_length=64)
    outcome: SlotOutcome
    run_id: str | None = Field(None, max_length=64)
    operator_abort: bool = False  # ABORTED by a person: never re-queued by itself (a fault's ABORTED is)


class RecordingsUse(_Strict):
    """The disk use of the station's recordings and its retention policy (station/recording/retention.py)."""
    files: int = Field(0, ge=0)
    bytes: int = Field(0, ge=0)
    max_age_days: float | None = None
    max_total_mb: float | None = None


class StationReport(_Strict):
    station: str = Name
    version: str = Field("", max_length=64)
    time: float  # the station's UNIX clock when it sent this
    heartbeat_s: float = Field(1.0, gt=0, le=60)
    bays: list[BayStatus] = Field(default_factory=list, max_length=32)
    acks: list[CommandAck] = Field(default_factory=list, max_length=100)
    forward_pending: int = Field(0, ge=0)  # records waiting for the central store
    forward_error: str | None = Field(None, max_length=500)
    finished: list[FinishedUnit] = Field(default_factory=list, max_length=512)
    recordings: RecordingsUse | None = None


class Command(_Strict):
    id: str = Field(max_length=64)
    type: CommandType
    bay: str = Name
    serials: list[str | None] = Field(default_factory=list, max_length=64)  # start: per slot, None = empty
    operator: str | None = Field(None, max_length=64)
    batch_id: str | None = Field(None, max_length=64)
    reason: str | None = Field(None, max_length=500)


class ReportAnswer(_Strict):
    commands: list[Command] = Field(default_factory=list)
