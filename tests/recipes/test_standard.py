"""The standard recipe: compiles to the manual's whole procedure, and its predicted duration adds up."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from station.engine.plan import FILTER_SETTLE_S, Calibrate, Move, Settle, Turn, VerifyPose, VerifyTurn
from station.motion_limits import AxisLimits, GimbalLimits, trapezoid_time
from station.protocol.messages import FACES
from station.recipes import (
    FACE_POSES,
    MANUAL_ORDER,
    OVERHEAD_S,
    compile_recipe,
    face_at,
    plan_measurements,
    predict,
)

from .helpers import STANDARD


@pytest.fixture(scope="module")
def compiled():
    return compile_recipe(STANDARD)


def test_compiles_without_warnings(compiled):
    plan, warnings = compiled
    assert warnings == []
    assert plan.recipe_name == "nt-ars-standard"
    assert plan.recipe_sha256 == hashlib.sha256(STANDARD.read_bytes()).hexdigest()
    assert plan.stream_rate_hz == 500 and plan.settings["agreement_k"] == 4.0


def test_calibrate_steps_are_the_manual(compiled):
    plan, _ = compiled
    cals = [s for s in plan.steps if isinstance(s, Calibrate)]
    assert tuple(c.phase for c in cals) == MANUAL_ORDER
    assert [c.face for c in cals[:2]] == ["+z", "+z"]
    for p in ("face-pass1", "face-pass2"):
        assert sorted(c.face for c in cals if c.phase == p) == sorted(FACE_POSES)


def test_each_turn_capture_directly_follows_its_turn(compiled):
    plan, _ = compiled
    steps = list(plan.steps)
    for phase, axis in (("turn-x", "x"), ("turn-y", "y")):
        i = next(k for k, s in enumerate(steps) if isinstance(s, Calibrate) and s.phase == phase)
        before = [s for s in steps[:i] if not isinstance(s, Settle)][-1]
        assert isinstance(before, Turn) and before.axis == axis and abs(before.degrees) == 360


def test_every_produced_measurement_has_a_limit(compiled):
    plan, _ = compiled
    names = set(plan_measurements(plan))
    assert names <= set(plan.limits)
    assert {
        "verify.level.roll_err",
        "verify.combined.norm_err",
        "verify.turn.err",
        "agree.accel.tilt",
    } <= names
    assert plan.limits["verify.turn.err"].high == 0.5 and plan.limits["agree.gyro.scale.y"].low == -4


def test_face_table_agrees_with_an_independent_rotation():
    """R = Rx(outer)·Ry(inner) maps sensor to world; the face up is the sensor axis along world +z."""
    assert tuple(FACE_POSES) == FACES  # a pose for each of the unit's faces, in the unit's order
    for face, (outer, inner) in FACE_POSES.items():
        r = Rotation.from_euler("x", outer, degrees=True) * Rotation.from_euler("y", inner, degrees=True)
        up = r.inv().apply([0.0, 0.0, 1.0])
        k = int(np.argmax(np.abs(up)))
        assert f"{'+' if up[k] > 0 else '-'}{'xyz'[k]}" == face
        assert face_at(outer, inner) == face
    assert face_at(30.0, 0.0) is None and face_at(360.0, 180.0) == "-z"


def test_trapezoid_by_hand():
    # 180° at 180 °/s, 360 °/s²: 0.5 s up to speed (45°), 0.5 s braking (45°), 90° cruising (0.5 s)
    assert trapezoid_time(180.0, 180.0, 360.0) == pytest.approx(1.5)
    # 60° never reaches 180 °/s: a triangle of two halves of 30° each, t = 2·sqrt(30·2/360)
    assert trapezoid_time(-60.0, 180.0, 360.0) == pytest.approx(2 * math.sqrt(60 / 360))
    assert trapezoid_time(0.0, 180.0, 360.0) == 0.0
    # braking at another rate than the acceleration: 0.5 s up to 180 °/s (45°), 0.25 s down (22.5°), 112.5° cruising
    assert trapezoid_time(180.0, 180.0, 360.0, 720.0) == pytest.approx(0.5 + 0.25 + 112.5 / 180)
    # equal ramps are the textbook formulas exactly (the predictions must not move by a rounding), arrays too
    d = np.array([0.0, 7.3, 60.0, 89.9, 90.0, 133.7, 720.0])
    by_hand = np.where(d >= 180.0 * 180.0 / 360.0, d / 180.0 + 180.0 / 360.0, 2.0 * np.sqrt(d / 360.0))
    assert [trapezoid_time(float(x), 180.0, 360.0) for x in d] == list(by_hand)
    assert list(trapezoid_time(-d, 180.0, 360.0)) == list(by_hand)


def test_predicted_duration_is_plausible(compiled):
    plan, _ = compiled
    p = predict(plan)
    steps = list(plan.steps)
    # every move: its longer axis' trapezoid (the plan's velocities are the gimbal's maxima) plus the command cost
    pos, moves = (0.0, 0.0), 0
    for k, s in enumerate(steps):
        if isinstance(s, Move):
            d = max(abs(s.outer - pos[0]), abs(s.inner - pos[1]))
            assert p.step_seconds[k] == pytest.approx(trapezoid_time(d, 180.0, 360.0) + OVERHEAD_S[Move])
            pos, moves = (s.outer, s.inner), moves + 1
        elif isinstance(s, Turn):
            pos = (pos[0] + s.degrees, pos[1]) if s.axis == "x" else (pos[0], pos[1] + s.degrees)
    assert moves >= 10
    # a calibration turn: 360° at 120 °/s, 360 °/s² = 3 s cruise-equivalent + 1/3 s
    j = next(k for k, s in enumerate(steps) if isinstance(s, Turn))
    assert p.step_seconds[j] == pytest.approx(360 / 120 + 120 / 360 + OVERHEAD_S[Turn])
    n_verify = sum(isinstance(s, VerifyPose) for s in steps)
    assert p.captures == pytest.approx(16 * 2.0 + n_verify * 2.0)
    # the Settle steps, and before each verification window the rest of the filter's settle after the motion
    # (the standard recipe settles 0.5 s after each verification move)
    assert p.settling == pytest.approx(sum(s.seconds for s in steps if isinstance(s, Settle))
                                       + n_verify * (FILTER_SETTLE_S - 0.5))
    assert p.total == pytest.approx(p.captures + p.motion + p.settling + p.overhead)
    assert p.total == pytest.approx(sum(p.step_seconds))
    assert len(p.step_seconds) == len(steps)
    assert p.captures < p.lower_bound < p.total
    assert 60.0 < p.total < 180.0  # a minute and a half for the manual plus verification, not ten
    assert any(isinstance(s, VerifyTurn) for s in steps)


def test_slower_gimbal_takes_longer_and_clamps(compiled):
    plan, _ = compiled
    slow = GimbalLimits(outer=AxisLimits(90.0, 180.0, 180.0), inner=AxisLimits(90.0, 180.0, 180.0))
    base, s = predict(plan), predict(plan, slow)
    assert s.motion > base.motion and s.lower_bound > base.lower_bound
    assert s.captures == base.captures and s.settling == base.settling
