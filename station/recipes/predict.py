"""How long a plan takes, before anything moves: per step (for a progress bar) and in total, with a
breakdown and a lower bound no station could beat."""

from __future__ import annotations

from dataclasses import dataclass

from station.engine.plan import (
    FILTER_SETTLE_S,
    Calibrate,
    Checkpoint,
    Move,
    Plan,
    ReadBack,
    Save,
    Settle,
    Step,
    Turn,
    VerifyPose,
    VerifyTurn,
)
from station.motion_limits import DEFAULT_GIMBAL_LIMITS, GimbalLimits

from .motion import NoRoute, RouteCost, axis_time, solve
from .schema import MAX_TURN_VELOCITY_DPS

# Fixed cost of each command beyond its capture or motion, in seconds. Estimates, to be replaced by measured
# values from the records store once the station has run: a gimbal command is one Modbus write per axis plus a
# poll loop (~20 Hz) that sees IN_POSITION on average half a period late; a calibration command is a serial
# request, its ack, and the result frame after the unit's own computation; save is unlock + save (two round
# trips, the unit writes its NVM); read back is one request whose answer is a whole calibration set; a verify
# is host-side arithmetic on samples already streamed.
OVERHEAD_S: dict[type, float] = {
    Move: 0.10,
    Turn: 0.10,
    Calibrate: 0.05,
    VerifyPose: 0.05,
    VerifyTurn: 0.05,
    Save: 0.2,
    ReadBack: 0.1,
    Settle: 0.0,
    Checkpoint: 0.0,
}
START_POSE = (0.0, 0.0)  # the engine starts a run from the park pose (level)


def optimiser_cost(gimbal: GimbalLimits = DEFAULT_GIMBAL_LIMITS) -> RouteCost:
    """What the motion optimiser minimises: the motion, settling and command overhead this module predicts."""
    return RouteCost(gimbal, move_extra=OVERHEAD_S[Move], turn_extra=OVERHEAD_S[Turn])


@dataclass(frozen=True)
class Prediction:
    total: float
    captures: float  # the units' 2 s captures and the verify windows
    motion: float  # trapezoids at each step's velocity/accel (a move takes its slower axis)
    settling: float
    overhead: float  # fixed per-command costs (OVERHEAD_S)
    lower_bound: float  # captures + least_motion
    least_motion: float  # the least motion the poses need: best order/poses/directions at the maxima, no settle
    step_seconds: tuple[float, ...]  # one per plan step, in order

    def as_dict(self) -> dict:
        return {
            "total_s": self.total,
            "captures_s": self.captures,
            "motion_s": self.motion,
            "settling_s": self.settling,
            "overhead_s": self.overhead,
            "lower_bound_s": self.lower_bound,
            "least_motion_s": self.least_motion,
            "step_s": list(self.step_seconds),
        }


def predict(plan: Plan, gimbal: GimbalLimits = DEFAULT_GIMBAL_LIMITS) -> Prediction:
    pos = list(START_POSE)
    captures = motion = settling = overhead = 0.0
    per_step: list[float] = []
    still = 0.0  # seconds since the last motion ended
    for step in plan.steps:
        cap, mot = _capture(step, plan), 0.0
        if isinstance(step, Move | Turn):
            mot, _, pos = _motion(step, pos, gimbal)
            still = 0.0
        settle = step.seconds if isinstance(step, Settle) else 0.0
        if isinstance(step, VerifyPose):  # the engine waits for the unit's filter before the window
            settle = max(0.0, FILTER_SETTLE_S - still)
        still += settle + cap
        extra = OVERHEAD_S[type(step)]
        captures, motion = captures + cap, motion + mot
        settling, overhead = settling + settle, overhead + extra
        per_step.append(cap + mot + settle + extra)
    least = least_motion(plan, gimbal)
    return Prediction(
        total=captures + motion + settling + overhead,
        captures=captures,
        motion=motion,
        settling=settling,
        overhead=overhead,
        lower_bound=captures + least,
        least_motion=least,
        step_seconds=tuple(per_step),
    )


def least_motion(plan: Plan, gimbal: GimbalLimits = DEFAULT_GIMBAL_LIMITS) -> float:
    """Seconds of motion no route through this plan's captures can beat on this gimbal: the optimum over every
    order of the free groups, every equivalent pose and every turn direction (each on its own: no alternation),
    with every move and turn at the axes' maxima (a turn also within the gyro's range) and no settle or command
    cost; the first verification may share the last capture's pose, which the optimiser does not allow. Every
    relaxation keeps it a bound for any plan of these captures. Falls back to the plan's own path at the maxima
    if the route problem has no solution."""
    from .optimise import plan_segments  # optimise imports the plan's step types too; keep the import local

    cost = RouteCost(gimbal, at_max=True, turn_velocity_cap=MAX_TURN_VELOCITY_DPS)
    try:
        return solve(plan_segments(plan, bool(plan.settings.get("mirror_poses", False)), gimbal.travel), cost,
                     start=START_POSE, alternate=False).seconds
    except NoRoute:
        return _fastest(plan, gimbal)


def _fastest(plan: Plan, gimbal: GimbalLimits) -> float:
    pos, total = list(START_POSE), 0.0
    for step in plan.steps:
        if isinstance(step, Move | Turn):
            _, fast, pos = _motion(step, pos, gimbal)
            total += fast
    return total


def _capture(step: Step, plan: Plan) -> float:
    if isinstance(step, Calibrate):
        return plan.capture_seconds
    if isinstance(step, VerifyPose):
        return step.seconds
    return 0.0


def _motion(step: Move | Turn, pos: list[float], gimbal: GimbalLimits) -> tuple[float, float, list[float]]:
    """(seconds as commanded, seconds at the gimbal's maxima, the pose after)."""
    if isinstance(step, Move):
        target = [step.outer, step.inner]
    else:
        k = 0 if step.axis == "x" else 1
        target = list(pos)
        target[k] += step.degrees
    slow = fast = 0.0
    for k, axis in enumerate((gimbal.outer, gimbal.inner)):
        d = target[k] - pos[k]
        # both axes run at once: the move lasts as long as its slower axis
        slow = max(slow, axis_time(d, step.velocity, step.accel, axis))
        fast = max(fast, axis.move_time(d))
    return slow, fast, target
