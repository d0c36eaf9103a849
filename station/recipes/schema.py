"""The recipe file's schema (pydantic, strict): types, ranges and unknown keys. Order and cross-step rules
(manual order, cable wrap through turns, limits for every measurement) live in the compiler."""

from __future__ import annotations

from typing import Annotated, Literal, get_args

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, PlainValidator, model_validator

from station.motion_limits import DEFAULT_GIMBAL_LIMITS
from station.protocol.messages import FACES

# The gyro reads ±300 °/s full scale. A turn at ≤ 250 °/s leaves room for a bias of up to 15 °/s, a scale
# error of 5 % and cross-axis coupling before the reading clips, which would corrupt the turn's integral.
GYRO_FULL_SCALE_DPS = 300.0
MAX_TURN_VELOCITY_DPS = 250.0
STREAM_BASE_HZ = 500  # the unit samples at 500 Hz and can only stream an integer decimation of it
PHASES = ("gyro-bias", "gyro-scale-start", "turn-x", "turn-y", "face-pass1", "face-pass2")

# A Literal must be spelled out for the type checker and pydantic; it is the unit's list of faces
Face = Literal["+z", "-z", "+y", "-y", "+x", "-x"]
assert get_args(Face) == FACES


def _within_wrap(v: float) -> float:
    travel = DEFAULT_GIMBAL_LIMITS.travel  # a recipe is written for the NT gimbal
    if abs(v) > travel:
        raise ValueError(f"must be within ±{travel:g}° (cable wrap), got {v:g}")
    return v


def _turn_velocity(v: float) -> float:
    if v > MAX_TURN_VELOCITY_DPS:
        raise ValueError(
            f"must be ≤ {MAX_TURN_VELOCITY_DPS:g} °/s to keep the gyro (±{GYRO_FULL_SCALE_DPS:g} °/s full "
            f"scale) out of saturation with margin for bias and scale error, got {v:g}"
        )
    return v


def _rate(v: int) -> int:
    if v < 10 or STREAM_BASE_HZ % v:
        raise ValueError(f"must be ≥ 10 and divide {STREAM_BASE_HZ} (the unit's sample rate), got {v}")
    return v


def _motion_settle(v: object) -> float | str:
    if v == "model":
        return "model"
    if isinstance(v, bool) or not isinstance(v, int | float) or not 0 <= v <= 30:
        raise ValueError(f'must be seconds (0 to 30) or "model" (from the fixture model\'s ring-down), got {v!r}')
    return float(v)


Angle = Annotated[float, AfterValidator(_within_wrap)]
Pose = Annotated[list[Angle], Field(min_length=2, max_length=2)]  # [outer, inner]
Velocity = Annotated[float, Field(gt=0, le=360)]  # deg/s
Accel = Annotated[float, Field(gt=0, le=3600)]  # deg/s²
TurnVelocity = Annotated[Velocity, AfterValidator(_turn_velocity)]
SettleSeconds = Annotated[float, Field(ge=0, le=30)]
Name = Annotated[str, Field(pattern=r"^[a-z0-9_]+$", max_length=40)]


class Strict(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False, frozen=True)


class RecipeSection(Strict):
    name: Annotated[str, Field(min_length=1, max_length=80)]
    version: Annotated[str, Field(min_length=1, max_length=40)]
    product: Annotated[str, Field(min_length=1, max_length=40)]
    description: str = ""
    max_attempts: Annotated[int, Field(ge=1, le=10)] = 3


class MotionSection(Strict):
    velocity: Velocity
    accel: Accel
    turn_velocity: TurnVelocity
    turn_accel: Accel | None = None  # default: accel
    # seconds after every move and turn, or "model": the fixture model's ring-down for each motion's
    # deceleration (the fixed fallback when no model is known: station.engine.plan.MODEL_SETTLE_FALLBACK_S)
    settle: Annotated[float | Literal["model"], PlainValidator(_motion_settle)]
    # the motion optimiser (optimise.py): reorder the free captures, pick equivalent poses and turn directions
    optimise: bool = True
    # also let it use poses that differ by a rotation about the vertical: the same gravity on an ideal fixture,
    # not on one with a level error (docs/recipes.md, "Motion optimisation"), so off unless asked for
    mirror_poses: bool = False


class StreamSection(Strict):
    rate_hz: Annotated[int, AfterValidator(_rate)]


class ChecksSection(Strict):
    agreement_k: Annotated[float, Field(gt=0, le=10)] = 4.0  # host vs unit: |Δ| ≤ k·σ_combined
    command_timeout_s: Annotated[float, Field(gt=0, le=120)] = 10.0  # a unit's answer to one command


class PlateSection(Strict):
    # a slot that fails preflight (port in use or unopenable, no answer, serial mismatch): "continue" runs the
    # others and records it ERROR; "refuse" ends the whole plate before anything moves
    on_preflight_failure: Literal["continue", "refuse"] = "continue"


class CalibrationSection(Strict):
    # "case": the host computes the gravity matrix in the unit's own case frame from the fixture model's true
    # orientations and writes it before SAVE (docs/calibration-math.md); "fixture": the firmware's own matrix,
    # referred to the nominal face vectors, i.e. to the fixture's frame (the behaviour before fixture models)
    # the default: a run without a fixture model that covers its plate is refused (a simulated bay characterises)
    frame: Literal["case", "fixture"] = "case"


class LimitModel(Strict):
    low: float | None = None
    high: float | None = None
    unit: Annotated[str, Field(min_length=1)]

    @model_validator(mode="after")
    def _bounds(self) -> LimitModel:
        if self.low is None and self.high is None:
            raise ValueError("needs at least one of low, high")
        if self.low is not None and self.high is not None and self.low > self.high:
            raise ValueError(f"low {self.low:g} is above high {self.high:g}")
        return self


class StepBase(Strict):
    label: str = ""


class Motion(StepBase):
    """Per-step overrides of [motion]; `settle` 0 means no settle after this step's motion."""

    velocity: Velocity | None = None
    accel: Accel | None = None
    settle: SettleSeconds | None = None


class MoveStep(Motion):
    kind: Literal["move"]
    outer: Angle
    inner: Angle


class TurnStep(StepBase):
    kind: Literal["turn"]
    axis: Literal["x", "y"]
    degrees: Annotated[float, Field(ge=-800, le=800)]  # relative; beyond ±800 the wrap fails anyway
    velocity: TurnVelocity | None = None
    accel: Accel | None = None
    settle: SettleSeconds | None = None

    @model_validator(mode="after")
    def _nonzero(self) -> TurnStep:
        if self.degrees == 0:
            raise ValueError("degrees must not be 0")
        return self


class SettleStep(StepBase):
    kind: Literal["settle"]
    seconds: Annotated[float, Field(gt=0, le=60)]


class CalibrateStep(Motion):
    """With `face` or `pose` the step first moves there (and settles); with neither it calibrates in place."""

    kind: Literal["calibrate"]
    phase: Literal["gyro-bias", "gyro-scale-start", "turn-x", "turn-y", "face-pass1", "face-pass2"]
    face: Face | None = None
    pose: Pose | None = None


class VerifyPoseStep(Motion):
    kind: Literal["verify_pose"]
    name: Name
    pose: Pose
    seconds: Annotated[float, Field(gt=0, le=30)] = 2.0


class VerifyTurnStep(StepBase):
    kind: Literal["verify_turn"]
    name: Name


class SaveStep(StepBase):
    kind: Literal["save"]


class ReadBackStep(StepBase):
    kind: Literal["read_back"]


class CheckpointStep(StepBase):
    kind: Literal["checkpoint"]


# One of a recipe's steps (each has its `kind`); StepModel is how pydantic tells them apart
AnyStep = (MoveStep | TurnStep | SettleStep | CalibrateStep | VerifyPoseStep | VerifyTurnStep | SaveStep | ReadBackStep
           | CheckpointStep)
StepModel = Annotated[AnyStep, Field(discriminator="kind")]
STEP_MODELS: dict[str, type[Strict]] = {
    get_args(m.model_fields["kind"].annotation)[0]: m
    for m in (
        MoveStep,
        TurnStep,
        SettleStep,
        CalibrateStep,
        VerifyPoseStep,
        VerifyTurnStep,
        SaveStep,
        ReadBackStep,
        CheckpointStep,
    )
}


class RecipeFile(Strict):
    recipe: RecipeSection
    motion: MotionSection
    stream: StreamSection
    checks: ChecksSection = ChecksSection()
    plate: PlateSection = PlateSection()
    calibration: CalibrationSection = CalibrationSection()
    limits: dict[str, LimitModel]
    steps: Annotated[list[StepModel], Field(min_length=1)]
