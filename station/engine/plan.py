"""A plan: the small, typed steps a recipe compiles to. Steps are data; they never own sockets, threads or
files, so the same plan can be checked and timed without hardware."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Literal

from station.results import Limit

# the unit's attitude filter trails a move or a calibration step (τ ≈ 0.27 s): a verification window starts this
# long after the motion ended, however short the recipe's settle (a 0.5 s settle left up to 0.1° in the window)
FILTER_SETTLE_S = 1.5
# `[motion] settle = "model"` without a fixture model (none known when the plan runs): today's fixed settle
MODEL_SETTLE_FALLBACK_S = 0.5


@dataclass(frozen=True)
class Move:
    """Move the gimbal to an absolute pose (degrees, R = Rx(outer)·Ry(inner))."""

    outer: float
    inner: float
    velocity: float  # deg/s
    accel: float  # deg/s²
    label: str = ""


@dataclass(frozen=True)
class Turn:
    """Rotate one axis by `degrees` (±360 for a full turn): x turns the outer axis, y the inner."""

    axis: Literal["x", "y"]
    degrees: float
    velocity: float
    accel: float
    label: str = ""


@dataclass(frozen=True)
class Settle:
    """Wait `seconds`. With `decel` (deg/s² the motion before stopped each axis from, outer and inner; 0 for an
    axis that did not move) the fixture model's ring-down decides the seconds (resolve_settles); `seconds` is
    then what runs without a model."""

    seconds: float
    label: str = ""
    decel: tuple[float, float] | None = None


@dataclass(frozen=True)
class Calibrate:
    """Issue the one calibration command to every unit on the plate at once and wait for each result.

    `phase` names the manual's step (gyro-bias, gyro-scale-start, turn-x, turn-y, face-pass1, face-pass2);
    `face` the face that should be up, if any; the firmware decides by itself what it measured."""

    phase: str
    face: str | None = None
    label: str = ""


@dataclass(frozen=True)
class VerifyPose:
    """Capture calibrated output at the current pose and compare it with the pose's gravity and angles."""

    name: str
    outer: float
    inner: float
    seconds: float
    label: str = ""


@dataclass(frozen=True)
class VerifyTurn:
    """Integrate the calibrated rate over the preceding turn and compare it with the turn's angle."""

    name: str
    axis: Literal["x", "y"]
    degrees: float
    label: str = ""


@dataclass(frozen=True)
class Save:
    label: str = "save"


@dataclass(frozen=True)
class ReadBack:
    label: str = "read back"


@dataclass(frozen=True)
class Checkpoint:
    """A place where the run may pause; between checkpoints a pause request waits."""

    label: str = ""


Step = Move | Turn | Settle | Calibrate | VerifyPose | VerifyTurn | Save | ReadBack | Checkpoint


@dataclass(frozen=True)
class Plan:
    recipe_name: str
    recipe_version: str
    recipe_sha256: str
    steps: tuple[Step, ...]
    limits: dict[str, Limit] = field(default_factory=dict)
    stream_rate_hz: int = 500
    capture_seconds: float = 2.0  # the unit's own capture after each calibration command
    max_attempts: int = 3
    settings: dict = field(default_factory=dict)  # recipe settings the engine reads (e.g. agreement k)


def resolve_settles(plan: Plan, settle_for: Callable[[tuple[float, float]], float | None]) -> Plan:
    """The plan with each model settle's seconds from `settle_for(decel)` (a fixture model's settle_after);
    where it answers None (no ring-down known) the settle keeps its fixed seconds. The predictor and the engine
    both read the resolved seconds."""
    steps = []
    for st in plan.steps:
        if isinstance(st, Settle) and st.decel is not None:
            t = settle_for(st.decel)
            if t is not None:
                st = replace(st, seconds=float(t), label=f"settle {t:.2f} s (fixture ring-down)", decel=None)
        steps.append(st)
    return replace(plan, steps=tuple(steps))
