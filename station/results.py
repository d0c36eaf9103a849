"""Measurements and outcomes, decided in one place: a step reports values; limits decide."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from enum import StrEnum


class Outcome(StrEnum):
    PASS = "PASS"
    FAIL = "FAIL"
    ERROR = "ERROR"  # the unit or the link misbehaved, so nothing could be judged
    ABORTED = "ABORTED"
    INTERRUPTED = "INTERRUPTED"  # the station died mid-run (recorded on restart)


@dataclass(frozen=True)
class Limit:
    """A measurement's bounds (either may be open). Here, beside `judge`, so that the analysis needs nothing
    of the engine's to judge (the engine's plan carries them: station.engine.plan re-exports it)."""

    low: float | None
    high: float | None
    unit: str = ""


@dataclass(frozen=True)
class MeasuredValue:
    """One value a run measured, judged against its limits (stored as a db.models.Measurement row)."""

    name: str
    value: float | None
    unit: str
    low: float | None
    high: float | None
    outcome: str  # PASS | FAIL

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Parameter:
    name: str  # e.g. accel.bias.x, accel.G.0.1
    source: str  # "unit" (what the firmware reports) or "host" (the station's own estimate)
    value: float
    sigma: float | None
    unit: str

    def to_dict(self) -> dict:
        return asdict(self)


def judge(name: str, value: float | None, unit: str, low: float | None, high: float | None) -> MeasuredValue:
    """PASS when the value is a finite number inside [low, high] (either bound may be open)."""
    ok = value is not None and math.isfinite(value) and (low is None or value >= low) and \
        (high is None or value <= high)
    return MeasuredValue(name, None if value is None else float(value), unit, low, high,
                       Outcome.PASS if ok else Outcome.FAIL)


# When several measurements fail, the reason reported is the most fundamental: a broken sensor or link
# explains bad parameters, and bad parameters explain failed verification, not the other way round.
FAILURE_PRIORITY = ("temperature", "link.", "noise.", "tilt.stability", "gyro.", "accel.", "agree.", "verify.",
                    "readback.")


def first_failure(measurements: list[MeasuredValue]) -> MeasuredValue | None:
    failed = [m for m in measurements if m.outcome != Outcome.PASS]

    def rank(m: MeasuredValue) -> int:
        return next((i for i, p in enumerate(FAILURE_PRIORITY) if m.name.startswith(p)), len(FAILURE_PRIORITY))

    return min(failed, key=rank) if failed else None
