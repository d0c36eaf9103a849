"""The motion optimiser and the route-optimal lower bound: pure and fast (no gimbal, no units)."""

from __future__ import annotations

import itertools
import math
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from fixtures.kinematics import gravity_in, plate_rates, plate_rotation
from fixtures.unit.calset import CalSet
from fixtures.unit.procedure import CAPTURE_SAMPLES, QUARTER, Capture, Procedure
from station.engine.plan import Calibrate, Move, Turn, VerifyPose, VerifyTurn
from station.motion_limits import DEFAULT_GIMBAL_LIMITS, AxisLimits, GimbalLimits
from station.protocol.messages import CalResult, CalState
from station.recipes import MANUAL_ORDER, MAX_TURN_VELOCITY_DPS, compile_recipe, predict
from station.recipes.motion import Goto, Leg, RouteCost, Spin, Visit, equivalent_poses, solve
from station.recipes.poses import FACE_POSES, face_at
from station.recipes.schema import GYRO_FULL_SCALE_DPS

from .helpers import STANDARD, standard_text, write


def _variant(tmp_path, name: str, extra: str):
    """The standard recipe with `extra` (a [motion] key) in place of the file's own setting of that key."""
    key = extra.split("=")[0].strip()
    text = re.sub(rf"^{key} = .*$\n", "", standard_text(), flags=re.M).replace("[motion]\n", f"[motion]\n{extra}\n", 1)
    return compile_recipe(write(tmp_path, text, name))


@pytest.fixture(scope="module")
def plans(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("motion")
    return {"on": compile_recipe(STANDARD)[0], "off": _variant(tmp, "off.toml", "optimise = false")[0],
            "mirror": _variant(tmp, "mirror.toml", "mirror_poses = true")[0]}


def _walk(plan):
    """(step, commanded pose after it, pose before it) for every step, from the park pose."""
    pos = (0.0, 0.0)
    for s in plan.steps:
        before = pos
        if isinstance(s, Move):
            pos = (s.outer, s.inner)
        elif isinstance(s, Turn):
            pos = (pos[0] + s.degrees, pos[1]) if s.axis == "x" else (pos[0], pos[1] + s.degrees)
        elif isinstance(s, VerifyPose):
            pos = (s.outer, s.inner)
        yield s, pos, before


def _same_rotation(a, b) -> bool:
    ra = Rotation.from_euler("XY", a, degrees=True).as_matrix()
    rb = Rotation.from_euler("XY", b, degrees=True).as_matrix()
    return np.allclose(ra, rb, atol=1e-9)


def test_standard_is_faster_and_the_bound_is_the_same(plans):
    on, off = predict(plans["on"]), predict(plans["off"])
    assert on.motion < off.motion - 5.0  # seconds, not noise
    assert on.total < off.total
    assert on.settling < off.settling  # shared poses need no move and no settle
    # the bound is a property of the captures, not of the order they were written in
    assert on.least_motion == pytest.approx(off.least_motion)
    assert on.captures < on.lower_bound <= on.total
    assert on.least_motion <= on.motion


def test_unoptimised_plan_is_the_recipe_as_written(plans):
    moves = [(s.outer, s.inner) for s in plans["off"].steps if isinstance(s, Move)]
    assert moves[:3] == [(0.0, 0.0), (0.0, 0.0), (180.0, 0.0)]  # gyro-bias, pass-1 +z (unwinding), -z
    turns = [(s.axis, s.degrees) for s in plans["off"].steps if isinstance(s, Turn)]
    assert turns == [("x", 360.0), ("y", -360.0), ("x", -360.0)]
    assert plans["off"].settings["motion_optimise"] is False and plans["on"].settings["motion_optimise"] is True


@pytest.mark.parametrize("which", ["on", "mirror"])
def test_every_required_capture_is_there_in_the_firmware_order(plans, which):
    plan = plans[which]
    cals = [s for s in plan.steps if isinstance(s, Calibrate)]
    assert tuple(c.phase for c in cals) == MANUAL_ORDER
    for phase in ("face-pass1", "face-pass2"):
        assert sorted(c.face for c in cals if c.phase == phase) == sorted(FACE_POSES)
    for s, pos, _ in _walk(plan):
        if isinstance(s, Calibrate) and s.face:
            assert face_at(*pos) == s.face  # the face it claims is the one the pose puts up
    written = {"roll_p30": (30, 0), "roll_m30": (-30, 0), "pitch_p30": (0, 30), "pitch_m30": (0, -30),
               "combined": (30, 30), "level": (0, 0)}
    got = {s.name: (s.outer, s.inner) for s in plan.steps if isinstance(s, VerifyPose)}
    assert set(got) == set(written)
    for name, pose in got.items():
        if which == "on":  # only whole turns: the very same orientation
            assert _same_rotation(pose, written[name]), name
        else:  # the same gravity on the sensor
            assert np.allclose(gravity_in(plate_rotation(*pose)), gravity_in(plate_rotation(*written[name])))
    assert [s.name for s in plan.steps if isinstance(s, VerifyTurn)] == ["turn"]


@pytest.mark.parametrize("which", ["on", "off", "mirror"])
def test_the_simulated_firmware_accepts_every_command(plans, which):
    """Replay the plan through the fixture's own firmware procedure with its own kinematics: every capture
    sees the face (or the turn) the firmware wants next, and the procedure ends complete."""
    proc, ram = Procedure(), CalSet()
    for s, pos, before in _walk(plans[which]):
        if isinstance(s, Turn) and proc.integrating:
            rate = plate_rates(before[1], s.degrees if s.axis == "x" else 0.0, s.degrees if s.axis == "y" else 0.0)
            proc.turn_angle += rate[0, :2]  # degrees: a unit-time turn at `degrees`/s
        elif isinstance(s, Calibrate):
            cap = Capture(proc.state, 0)
            cap.accel_sum[:] = gravity_in(plate_rotation(*pos))[0] * QUARTER
            cap.n = CAPTURE_SAMPLES
            result, _, _ = proc.finish(cap, ram)
            assert result == CalResult.OK, (s, pos)
    assert proc.state == CalState.COMPLETE


@pytest.mark.parametrize("which", ["on", "off", "mirror"])
def test_within_travel_and_gyro_range(plans, which):
    for s, pos, before in _walk(plans[which]):
        assert max(abs(pos[0]), abs(pos[1])) <= DEFAULT_GIMBAL_LIMITS.travel
        if isinstance(s, Turn):
            # the whole rate on one gyro axis, within its range with margin for bias and scale error
            assert s.velocity <= MAX_TURN_VELOCITY_DPS < GYRO_FULL_SCALE_DPS
            if s.axis == "x":
                assert abs(math.remainder(before[1], 180.0)) < 1e-9


def test_turns_alternate_per_axis_and_the_verified_roll_is_about_plus_x(plans):
    steps = list(_walk(plans["on"]))
    x = [s.degrees for s, _, _ in steps if isinstance(s, Turn) and s.axis == "x"]
    assert len(x) == 2 and x[0] == -x[1] and abs(x[0]) == 360
    for k, (s, _, before) in enumerate(steps):
        if isinstance(s, Turn) and any(isinstance(t, VerifyTurn) for t, _, _ in steps[k + 1 : k + 3]):
            assert abs(math.remainder(before[1], 360.0)) < 1e-9  # the gyro reads +degrees, as compared
    # the run ends parked level, cable unwound
    assert steps[-1][1] == (0.0, 0.0)


def test_poses_are_shared(plans):
    steps = [s for s in plans["on"].steps if isinstance(s, Move | Calibrate | VerifyPose | Turn)]
    # pass 1 starts where the pitch turn ends, pass 2 where pass 1 ends, the level check after the last +z
    k = next(i for i, s in enumerate(steps) if isinstance(s, Calibrate) and s.phase == "face-pass1")
    assert isinstance(steps[k - 1], Calibrate) and steps[k - 1].phase == "turn-y"
    k = next(i for i, s in enumerate(steps) if isinstance(s, Calibrate) and s.phase == "face-pass2")
    assert isinstance(steps[k - 1], Calibrate) and steps[k - 1].face == steps[k].face
    n_moves = {w: sum(isinstance(s, Move) for s in plans[w].steps) for w in ("on", "off")}
    assert n_moves["on"] < n_moves["off"]


@pytest.mark.parametrize("which", ["on", "off", "mirror"])
def test_the_first_check_waits_for_the_unit_to_settle_on_its_new_calibration(plans, which):
    """Between the command that completes the calibration and the first verification window the gimbal moves
    or turns (and settles): the unit's filtered output is still converging right after that command."""
    steps = list(plans[which].steps)
    last = max(i for i, s in enumerate(steps) if isinstance(s, Calibrate))
    first = min(i for i, s in enumerate(steps) if isinstance(s, VerifyPose | VerifyTurn))
    assert any(isinstance(s, Move | Turn) for s in steps[last:first])


def test_mirror_poses_do_no_worse(plans):
    assert predict(plans["mirror"]).total <= predict(plans["on"]).total + 1e-9
    assert predict(plans["mirror"]).least_motion <= predict(plans["on"]).least_motion + 1e-9


def test_a_slower_gimbal_gets_its_own_route():
    slow_inner = GimbalLimits(inner=AxisLimits(30.0, 60.0, 60.0))
    plan, _ = compile_recipe(STANDARD, gimbal=slow_inner)
    assert predict(plan, slow_inner).total <= predict(compile_recipe(STANDARD)[0], slow_inner).total


# --- the solver on its own -----------------------------------------------------------------------------------

LEG = Leg(180.0, 360.0, 0.5)
COST = RouteCost(move_extra=0.15, turn_extra=0.15)


def _brute(segments, cost, start=(0.0, 0.0), travel=400.0):
    """Every order, candidate pose and (alternating) direction: the exact optimum, slowly."""
    best = math.inf
    for first in itertools.product((1.0, -1.0), repeat=2):
        for orders in itertools.product(*(itertools.permutations(range(len(s))) for s in segments)):
            seq = [seg[j] for seg, order in zip(segments, orders, strict=True) for j in order]
            best = min(best, _cheapest(seq, cost, start, travel, dict(zip("xy", first, strict=True))))
    return best


def _cheapest(seq, cost, start, travel, first):
    """One fixed order: a forward pass over {pose: cheapest cost to be there} (no subsets, unlike the solver)."""
    reach, done = {start: 0.0}, {}
    for it in seq:
        nxt: dict = {}
        if isinstance(it, Spin):
            k = 0 if it.axis == "x" else 1
            d = it.degrees
            if it.free:
                d = first[it.axis] * (-1.0) ** done.get(it.axis, 0) * abs(d)
                done[it.axis] = done.get(it.axis, 0) + 1
            for pos, c in reach.items():
                if it.axis == "x" and abs(math.remainder(pos[1], it.inner_step)) > 1e-9:
                    continue
                q = list(pos)
                q[k] += d
                if abs(q[k]) <= travel + 1e-9:
                    nxt[tuple(q)] = min(nxt.get(tuple(q), math.inf), c + cost.spin(it))
        else:
            targets = it.poses if isinstance(it, Visit) else (it.pose,)
            for pos, c in reach.items():
                m = cost.moves(np.array([pos]), np.array(targets), it.leg, isinstance(it, Goto))[0]
                for j, q in enumerate(targets):
                    nxt[q] = min(nxt.get(q, math.inf), c + m[j])
        reach = nxt
    return min(reach.values(), default=math.inf)


angles = st.sampled_from([0.0, 30.0, -30.0, 90.0, -90.0, 180.0, 45.0, 135.0])


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    poses=st.lists(st.tuples(angles, angles), min_size=1, max_size=4),
    travel=st.sampled_from([200.0, 300.0, 400.0, 450.0]),
    vel=st.floats(20.0, 360.0),
    acc=st.floats(40.0, 3600.0),
    spin=st.sampled_from([None, "x", "y"]),
    mirror=st.booleans(),
)
def test_solver_is_exact_and_legal(poses, travel, vel, acc, spin, mirror):
    leg = Leg(vel, acc, 0.5)
    group = [Visit(equivalent_poses(p, travel, mirror), leg) for p in poses]
    segs = [[Spin("x", 360.0, Leg(120.0, 360.0), free=True)], group]
    if spin:
        segs[1] = [*group, Spin(spin, 360.0, Leg(120.0, 360.0), free=True, inner_step=360.0)]
    segs.append([Goto((0.0, 0.0), leg)])
    prof = GimbalLimits(outer=AxisLimits(vel, acc, acc), inner=AxisLimits(vel / 2, acc, acc))
    cost = RouteCost(prof, move_extra=0.15, turn_extra=0.15)
    try:
        route = solve(segs, cost, travel=travel)
    except ValueError:
        assert _brute(segs, cost, travel=travel) == math.inf
        return
    assert route.seconds == pytest.approx(_brute(segs, cost, travel=travel))
    for seg, order, ends in zip(segs, route.order, route.poses, strict=True):
        assert sorted(order) == list(range(len(seg)))  # every item once
        for j in order:
            assert max(abs(ends[j][0]), abs(ends[j][1])) <= travel + 1e-9
            if isinstance(seg[j], Visit):
                assert ends[j] in seg[j].poses
    x = [d for degs in route.degrees for d in degs if d is not None]
    assert all(abs(d) == 360.0 for d in x)


def test_equivalent_poses_put_the_same_gravity_on_the_sensor():
    for pose in [(0.0, 0.0), (90.0, 0.0), (30.0, 30.0), (0.0, -90.0), (180.0, 0.0)]:
        g = gravity_in(plate_rotation(*pose))
        for eq in equivalent_poses(pose, 400.0, mirror=True):
            assert max(abs(eq[0]), abs(eq[1])) <= 400.0
            assert np.allclose(gravity_in(plate_rotation(*eq)), g, atol=1e-12), (pose, eq)
        for eq in equivalent_poses(pose, 400.0, mirror=False):
            assert _same_rotation(eq, pose)
    assert len(equivalent_poses((0.0, 0.0), 400.0, mirror=False)) == 9  # -360, 0, 360 on each axis
    assert len(equivalent_poses((0.0, 0.0), 300.0, mirror=False)) == 1


def test_bound_is_below_any_written_order(tmp_path):
    """A recipe with the passes in a deliberately bad order: the bound does not move, the optimiser recovers."""
    text = standard_text()
    bad = text.replace('face = "-z"', 'face = "TMP"').replace('face = "+x"', 'face = "-z"')
    bad = bad.replace('face = "TMP"', 'face = "+x"')
    off = _variant(tmp_path, "off.toml", "optimise = false")[0]
    bad_off = compile_recipe(write(tmp_path, bad.replace("optimise = true", "optimise = false", 1)))[0]
    bad_on = compile_recipe(write(tmp_path, bad, "bad_on.toml"))[0]
    p_off, p_bad_off, p_bad_on = predict(off), predict(bad_off), predict(bad_on)
    assert p_bad_off.least_motion == pytest.approx(p_off.least_motion)
    assert p_bad_on.total == pytest.approx(predict(compile_recipe(STANDARD)[0]).total)
    assert p_bad_on.least_motion <= p_bad_on.motion
