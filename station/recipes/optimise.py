"""The motion optimiser: rewrite a (valid) recipe's steps so the gimbal moves least, changing only what the
unit and the manual leave free. The rewritten steps go through the same Sequencer as the recipe itself, so the
optimised plan obeys every rule the compiler enforces (manual order, cable wrap, turn axes, no motion while the
unit integrates).

What is free, and why:
- gyro-bias, gyro-scale-start: fixed, first, level (+z up): the firmware's first two states accept only +z,
  and the scale start is where the turn integral begins. Only their pose among the +z poses is free.
- the roll turn then the pitch turn: the simulated firmware would accept them either way round (it files a
  turn under the axis it detects), but the manual orders roll (x) then pitch (y) and the station drives the
  unit as the manual describes: fixed. Their directions are free ("the direction does not matter", and the
  firmware takes |θ|/360); the optimiser picks them, alternating on each axis (see below).
- the six faces of a pass: the firmware accepts any face not yet seen in the pass (one per command), so the
  order within a pass is free; the manual's "+z, then -z, repeat for ±y and ±x" describes the faces, not an
  order the unit checks. Pass 2 stays after pass 1: it needs pass 1's bias and scale.
- the verification: the station's own captures after the calibration is complete, each independent of the
  others, so their order is free; a turn stays directly before its verify_turn.
- everything else (move, settle and checkpoint steps, save, read back) and every step that captures in place
  (a calibrate with no face or pose) is a barrier: kept where it is, with its explicit pose.

Equivalent poses (motion.equivalent_poses): whole turns of either axis always; with `[motion] mirror_poses`
also the poses that differ by a rotation about the vertical, which put the same gravity vector on the sensor
(only an ideal fixture cannot tell them apart: see docs/recipes.md "Motion optimisation").

Turn directions alternate on each axis (+360 then −360 or the reverse): the cable wrap unwinds, and the
verification roll runs the other way round from the calibration roll, so a residual gyro bias enters the pair
with opposite signs (it cancels in their mean and shows in their difference) instead of hiding in the check.

Sharing a pose: a capture at the pose the gimbal is already at needs no move and no settle. The solver finds
these by itself (the pitch turn ends level, where pass 1 can start; pass 2 can start at pass 1's last face;
the level verification can follow the last +z face). The independent check stays independent: a verification
always takes its own fresh window of the unit's calibrated output after the calibration is complete, never a
calibration capture's samples; what sharing the level pose gives up is a repositioning of the gimbal between
the two, i.e. the fixture's repeatability, which the other verification poses (all reached by moves) and
tilt.stability still exercise."""

from __future__ import annotations

from collections.abc import Sequence

from station.engine.plan import MODEL_SETTLE_FALLBACK_S, Calibrate, Move, Plan, Settle, Turn, VerifyPose, VerifyTurn

from . import schema as s
from .motion import Goto, Group, Item, Leg, Pose, Spin, Visit, equivalent_poses, solve
from .motion import RouteCost as RouteCost
from .poses import FACE_POSES

FREE_CALIBRATE_PHASES = ("face-pass1", "face-pass2")


def _group(st: s.StepBase, nxt: s.StepBase | None) -> str | None:
    """The free group a step belongs to, or None for a barrier."""
    if isinstance(st, s.CalibrateStep) and st.phase in FREE_CALIBRATE_PHASES and (st.face or st.pose):
        return st.phase
    if isinstance(st, s.VerifyPoseStep):
        return "verify"
    if isinstance(st, s.TurnStep) and isinstance(nxt, s.VerifyTurnStep):
        return "verify"
    return None


def segments_of(steps: Sequence[s.StepBase]) -> list[tuple[str | None, list[list[int]]]]:
    """Runs of step indices: (group, units) where a unit is the steps that move together (a turn and its
    verify_turn are one unit); a barrier is its own run of one unit."""
    runs: list[tuple[str | None, list[list[int]]]] = []
    i = 0
    while i < len(steps):
        nxt = steps[i + 1] if i + 1 < len(steps) else None
        g = _group(steps[i], nxt)
        unit = [i, i + 1] if isinstance(steps[i], s.TurnStep) and isinstance(nxt, s.VerifyTurnStep) else [i]
        if g is not None and runs and runs[-1][0] == g:
            runs[-1][1].append(unit)
        else:
            runs.append((g, [unit]))
        i += len(unit)
    return runs


def _item(st: s.StepBase, m: s.MotionSection, verified: bool, travel: float) -> Item | None:
    # a model settle is costed at its fallback: the optimiser runs before the fixture is known
    settle = lambda o: (MODEL_SETTLE_FALLBACK_S if m.settle == "model" else m.settle) if o is None else o  # noqa: E731
    if isinstance(st, s.MoveStep):
        return Goto((st.outer, st.inner), Leg(st.velocity or m.velocity, st.accel or m.accel, settle(st.settle)))
    if isinstance(st, s.TurnStep):
        leg = Leg(st.velocity or m.turn_velocity, st.accel or m.turn_accel or m.accel, settle(st.settle))
        # a verified roll is compared with its commanded angle, so it must be about +x (inner at 0 mod 360)
        return Spin(st.axis, st.degrees, leg, free=abs(st.degrees) == 360.0, inner_step=360.0 if verified else 180.0)
    if isinstance(st, s.CalibrateStep | s.VerifyPoseStep) and st.pose:
        pose: Pose = (st.pose[0], st.pose[1])
    elif isinstance(st, s.CalibrateStep) and st.face:
        pose = FACE_POSES[st.face]
    else:
        return None  # no motion of its own (a calibrate in place, a save...)
    leg = Leg(st.velocity or m.velocity, st.accel or m.accel, settle(st.settle))
    return Visit(equivalent_poses(pose, travel, m.mirror_poses), leg)


def optimise_steps(rf: s.RecipeFile, cost: RouteCost) -> list[s.AnyStep]:
    """The recipe's steps reordered within their free groups, each capture at its chosen equivalent pose and
    each full turn in its chosen direction. Raises motion.NoRoute if no route stays within the travel of the
    cost's gimbal."""
    travel = cost.gimbal.travel
    steps = list(rf.steps)
    runs = segments_of(steps)
    segments: list[Group] = []
    owners: list[list[list[int] | None]] = []  # per segment item: the unit of steps it came from
    # The unit's filtered output needs about a second to converge after the command that completes its
    # calibration (a first-order filter, τ ≈ 0.3 s, and the new matrix moves its input by the chip's tilt): a
    # verification window started at once measures that transient (0.13° at level on the bench). So the first
    # verification after the last calibrate may not share its pose; the move and its settle are the wait.
    calibrated = False
    for group_name, units in runs:
        items: list[Item] = []
        own: list[list[int] | None] = []
        for unit in units:
            it = _item(steps[unit[0]], rf.motion, len(unit) == 2, travel)
            if it is not None:
                items.append(it)
                own.append(unit)
        first_check = group_name == "verify" and calibrated
        segments.append(Group(tuple(items), move_first=first_check))
        kinds = {type(steps[k]) for u in units for k in u}
        if kinds & {s.MoveStep, s.TurnStep, s.SettleStep, s.VerifyPoseStep}:
            calibrated = False  # time has passed at a pose, or the check has begun
        elif s.CalibrateStep in kinds:
            calibrated = True
        owners.append(own)
    route = solve(segments, cost, travel=travel)
    out: list[s.AnyStep] = []
    for (_g, units), group, own, order, ends, degs in zip(runs, segments, owners, route.order, route.poses,
                                                          route.degrees, strict=True):
        items = group.items
        placed = {tuple(u) for u in own if u is not None}
        # steps with no motion keep their place at the front of their run (a barrier run has only one unit)
        for unit in units:
            if tuple(unit) not in placed:
                out += [steps[k] for k in unit]
        for j in order:
            unit = own[j]
            assert unit is not None
            first = steps[unit[0]]
            it = items[j]
            if isinstance(it, Visit):
                first = first.model_copy(update={"pose": [ends[j][0], ends[j][1]]})
            elif isinstance(it, Spin) and it.free:
                first = first.model_copy(update={"degrees": degs[j]})
            out += [first, *(steps[k] for k in unit[1:])]
    return out


def plan_segments(plan: Plan, mirror: bool, travel: float) -> list[list[Item]]:
    """The route problem of a compiled plan, with the same free groups as optimise_steps (for the lower bound).

    From the plan alone a recipe's explicit settle steps and in-place captures cannot be told apart from the
    compiler's, so here they do not split a group: the problem is at most as constrained as the optimiser's,
    and its optimum is a bound for the optimiser's plan and the plan as written alike."""
    steps = [st for st in plan.steps if not isinstance(st, Settle)]
    segments: list[list[Item]] = []
    last: str | None = None
    pos = (0.0, 0.0)
    leg = Leg(0.0, 0.0)  # the bound runs every motion at the axes' maxima: legs do not matter
    for k, st in enumerate(steps):
        nxt = steps[k + 1] if k + 1 < len(steps) else None
        group: str | None = None
        item: Item | None = None
        if isinstance(st, Move):
            pos = (st.outer, st.inner)
            if isinstance(nxt, VerifyPose) or (isinstance(nxt, Calibrate) and nxt.face):
                continue  # the move to the next capture: that capture's Visit stands for it
            item = Goto(pos, leg)  # a move of its own (a park)
        elif isinstance(st, Turn):
            verified = isinstance(nxt, VerifyTurn)
            item = Spin(st.axis, st.degrees, leg, free=abs(st.degrees) == 360.0,
                        inner_step=360.0 if verified else 180.0)
            group = "verify" if verified else None
            pos = (pos[0] + st.degrees, pos[1]) if st.axis == "x" else (pos[0], pos[1] + st.degrees)
        elif isinstance(st, VerifyPose):
            pos = (st.outer, st.inner)
            group, item = "verify", Visit(equivalent_poses(pos, travel, mirror), leg)
        elif isinstance(st, Calibrate) and st.face:
            group = st.phase if st.phase in FREE_CALIBRATE_PHASES else None
            item = Visit(equivalent_poses(pos, travel, mirror), leg)
        elif isinstance(st, VerifyTurn):
            continue  # part of its turn
        if group is not None and group == last and item is not None:  # an item is all a group is made of
            segments[-1].append(item)
        elif item is not None or group is None:
            segments.append([item] if item is not None else [])
        last = group
    return [seg for seg in segments if seg]


__all__ = ["RouteCost", "optimise_steps", "plan_segments", "segments_of"]
