"""`[motion] settle = "model"`: each settle carries its motion's deceleration per axis, a fixture model's
ring-down decides its seconds (or its measured settle), the predictor counts the same seconds the engine
waits, and without a model the fixed fallback runs."""

from __future__ import annotations

import json
import math

import pytest

from station.calib.fixture import FixtureModel
from station.calib.ringdown import SETTLE_RATE_DPS, RingDown
from station.engine.plan import MODEL_SETTLE_FALLBACK_S, Move, Settle, Turn, resolve_settles
from station.recipes import compile_recipe, predict
from station.recipes.errors import RecipeError
from station.runs import with_model_settles
from tests.recipes.helpers import STANDARD, standard_text, write

OUTER = RingDown.from_compliance(5.5, 0.22, 0.9)
INNER = RingDown.from_compliance(6.5, 0.28, 0.85)
MODEL = FixtureModel(ring={"outer": OUTER, "inner": INNER})


def standard(tmp_path, **edits):
    text = standard_text()
    for old, new in edits.items():
        assert text.count(old) >= 1, old
        text = text.replace(old, new)
    return compile_recipe(write(tmp_path, text))[0]


def settles_after_motion(plan):
    steps = list(plan.steps)
    return [(steps[k - 1], st) for k, st in enumerate(steps) if isinstance(st, Settle)]


def test_each_settle_carries_its_motions_deceleration_per_axis(tmp_path):
    plan = standard(tmp_path)
    pairs = settles_after_motion(plan)
    assert pairs and all(st.decel is not None and st.seconds == MODEL_SETTLE_FALLBACK_S for _, st in pairs)
    pos = None
    for step in plan.steps:
        if isinstance(step, Move):
            new = (step.outer, step.inner)
            moved = (True, True) if pos is None else (new[0] != pos[0], new[1] != pos[1])
            pos = new
        elif isinstance(step, Turn):
            moved = (step.axis == "x", step.axis == "y")
            pos = (pos[0] + step.degrees, pos[1]) if step.axis == "x" else (pos[0], pos[1] + step.degrees)
        elif isinstance(step, Settle):
            assert step.decel == tuple(360.0 if m else 0.0 for m in moved), step
    # pure roll turns excite the outer axis only
    turns = [st for prev, st in pairs if isinstance(prev, Turn) and prev.axis == "x"]
    assert turns and all(st.decel == (360.0, 0.0) for st in turns)


def test_the_model_decides_the_seconds_and_the_predictor_counts_them(tmp_path):
    plan = standard(tmp_path)
    resolved = resolve_settles(plan, MODEL.settle_after)
    pred0, pred = predict(plan), predict(resolved)
    for k, (st0, st) in enumerate(zip(plan.steps, resolved.steps, strict=True)):
        if isinstance(st0, Settle):
            want = max(r.settle_s(d) for r, d in zip((OUTER, INNER), st0.decel, strict=True) if d > 0)
            assert st.seconds == pytest.approx(want) and st.decel is None
            assert pred.step_seconds[k] == pytest.approx(want)  # the predictor waits what the engine will
            assert pred0.step_seconds[k] == MODEL_SETTLE_FALLBACK_S
    # this fixture rings for less than the fallback: the cycle is shorter by the difference, less what the
    # verification windows still wait for the unit's filter
    assert pred.total < pred0.total
    # after a settle the ring's rate is down to SETTLE_RATE_DPS: A·ω·exp(-ζωt)/√(1-ζ²)
    t = OUTER.settle_s(360.0)
    assert t > 0
    assert OUTER.rate_dps(360.0) * math.exp(-OUTER.damping * OUTER.omega * t) == pytest.approx(SETTLE_RATE_DPS)


def test_a_measured_settle_overrides_the_ring_and_no_model_keeps_the_fallback(tmp_path):
    plan = standard(tmp_path)
    measured = FixtureModel(ring={"outer": OUTER}, settle_s=0.8)
    assert {st.seconds for st in resolve_settles(plan, measured.settle_after).steps if isinstance(st, Settle)} == {0.8}
    assert resolve_settles(plan, FixtureModel().settle_after) == plan  # a geometry-only model knows no ring
    from station.fixture_use import FixtureUse
    assert with_model_settles(plan, None) is plan and with_model_settles(plan, FixtureUse()) is plan
    use = FixtureUse(MODEL.as_dict(), None, "test")
    assert with_model_settles(plan, use) == resolve_settles(plan, MODEL.settle_after)


def test_a_fixed_settle_is_not_the_models(tmp_path):
    fixed = standard(tmp_path, **{'settle = "model"': "settle = 0.3"})
    assert {(st.seconds, st.decel) for _, st in settles_after_motion(fixed)} == {(0.3, None)}
    assert resolve_settles(fixed, MODEL.settle_after) == fixed
    # a step's own settle overrides the model's
    minus_z = 'phase = "face-pass1"\nface = "-z"\n'
    one = standard(tmp_path, **{minus_z: minus_z + "settle = 0.2\n"})
    own = [st for _, st in settles_after_motion(one) if st.decel is None]
    assert [st.seconds for st in own] == [0.2]


def test_model_dict_round_trips_and_bad_ring_is_refused():
    again = FixtureModel.from_dict(MODEL.as_dict())
    assert again.ring["outer"] == OUTER and again.ring["inner"] == INNER and again.settle_s is None
    assert "ring" not in FixtureModel().as_dict()  # a geometry-only model's dict (and hash) is unchanged
    with pytest.raises(ValueError, match="unknown axis"):
        FixtureModel(ring={"middle": OUTER})
    with pytest.raises(ValueError, match="damping"):
        FixtureModel.from_dict({"ring": {"outer": {"hz": 5.0, "damping": 1.5, "deg_per_dps2": 1e-3}}})
    with pytest.raises(ValueError, match="unknown key"):
        FixtureModel.from_dict({"ring": {"outer": {"hz": 5.0, "zeta": 0.2, "deg_per_dps2": 1e-3}}})


@pytest.mark.parametrize("value", ['"fast"', "31.0", "-1.0", "true"])
def test_a_bad_motion_settle_is_a_clear_error(tmp_path, value):
    with pytest.raises(RecipeError, match=r'motion\.settle.*seconds \(0 to 30\) or "model"'):
        standard(tmp_path, **{'settle = "model"': f"settle = {value}"})


def test_recipe_check_predicts_with_a_fixture_models_settles(tmp_path, capsys):
    from station.cli import main

    model = tmp_path / "model.json"
    model.write_text(json.dumps(MODEL.as_dict()), encoding="utf-8")
    assert main(["recipe", "check", str(STANDARD), "--json"]) == 0
    fixed = json.loads(capsys.readouterr().out)
    assert main(["recipe", "check", str(STANDARD), "--json", "--fixture-model", str(model)]) == 0
    with_model = json.loads(capsys.readouterr().out)
    want = predict(resolve_settles(compile_recipe(STANDARD)[0], MODEL.settle_after))
    assert with_model["prediction"]["total_s"] == pytest.approx(want.total)
    assert want.total < fixed["prediction"]["total_s"]
    assert main(["recipe", "check", str(STANDARD), "--fixture-model", str(tmp_path / "none.json")]) == 2
    assert "fixture model" in capsys.readouterr().err
