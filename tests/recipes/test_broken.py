"""Broken recipes: each fails with one RecipeError that names the file, the field and the problem."""

from __future__ import annotations

import pytest

from station.recipes import RecipeError, compile_recipe

from .helpers import small, standard_text, write


def edit(old: str, new: str, count: int = 1) -> str:
    text = standard_text()
    assert old in text, old
    return text.replace(old, new, count)


SAVE = '[[steps]]\nkind = "save"\n'
FIRST_VERIFY = '[[steps]]\nkind = "verify_pose"\nname = "roll_p30"'
MOVE0 = 'kind = "move"\nouter = 0.0\ninner = 0.0'

CASES = {
    # name: (recipe text, field, words in the problem)
    "unknown key": (edit("settle = \"model\" ", "setle = \"model\" "), "motion.setle", "unknown key"),
    "unknown step key": (
        edit('phase = "gyro-bias"', 'phase = "gyro-bias"\nfcae = "+z"'),
        "steps[0].fcae",
        "allowed here: label, velocity",
    ),
    "missing field": (edit('product = "NT-ARS"\n', ""), "recipe.product", "required field missing"),
    "missing section": (edit("[stream]\nrate_hz = 500", ""), "stream", "required section missing"),
    "wrong type": (edit("rate_hz = 500", 'rate_hz = "100"'), "stream.rate_hz", "valid integer"),
    "string for a number": (edit("accel = 360.0", 'accel = "fast"'), "motion.accel", "valid number"),
    "bool for a number": (edit("degrees = 360.0", "degrees = true"), "steps[3].degrees", "valid number"),
    "face not a face": (edit('face = "-z"', 'face = "-w"'), "steps[9].face", "'-w'"),
    "kind not a kind": (edit('kind = "checkpoint"', 'kind = "chekpoint"'), "steps[1].kind", "chekpoint"),
    "pose out of wrap": (edit("pose = [30.0, 0.0]", "pose = [450.0, 0.0]"), "steps[22].pose[0]", "±400°"),
    "pose not a pair": (edit("pose = [30.0, 0.0]", "pose = [30.0]"), "steps[22].pose", "at least 2"),
    "cable wrap via cumulative turns": (
        small(
            MOVE0, 'kind = "turn"\naxis = "x"\ndegrees = 360.0', 'kind = "turn"\naxis = "x"\ndegrees = 90.0'
        ),
        "steps[2].degrees",
        "from 360° to 450°",
    ),
    "turn too fast for the gyro": (
        edit("turn_velocity = 120.0", "turn_velocity = 300.0"),
        "motion.turn_velocity",
        "gyro",
    ),
    "step turn too fast": (
        edit("degrees = 360.0\n", "degrees = 360.0\nvelocity = 260.0\n"),
        "steps[3].velocity",
        "±300 °/s",
    ),
    "rate not dividing 500": (edit("rate_hz = 500", "rate_hz = 30"), "stream.rate_hz", "divide 500"),
    "rate too low": (edit("rate_hz = 500", "rate_hz = 5"), "stream.rate_hz", "≥ 10"),
    "calibrate out of order": (
        edit('phase = "gyro-bias"', 'phase = "gyro-scale-start"'),
        "steps[0].phase",
        "expected gyro-bias",
    ),
    "checkpoint inside the turns": (
        edit(
            'axis = "x"             # roll: outer 0 -> 360\ndegrees = 360.0',
            'axis = "x"\ndegrees = 360.0\n\n[[steps]]\nkind = "settle"\nseconds = 1.0'
            '\n\n[[steps]]\nkind = "checkpoint"',
        ),
        "steps[5].kind",
        "no checkpoint",
    ),
    "turn-x without its turn": (
        edit(
            '[[steps]]\nkind = "turn"\naxis = "x"             # roll: outer 0 -> 360\ndegrees = 360.0\n', ""
        ),
        "steps[3].phase",
        "directly follow",
    ),
    "turn of 180 for the scale": (edit("degrees = 360.0", "degrees = 180.0"), "steps[3].degrees", "360°"),
    "turn about the wrong axis": (
        edit('axis = "x"             # roll', 'axis = "y"  # '),
        "steps[3].axis",
        "about x",
    ),
    "a face twice in a pass": (edit('face = "-z"', 'face = "+z"'), "steps[9].face", "already done"),
    "pose that is no face": (
        edit('phase = "face-pass1"\nface = "+y"', 'phase = "face-pass1"\npose = [45.0, 0.0]'),
        "steps[10].pose",
        "no face",
    ),
    "pose contradicting its face": (
        edit('face = "+y"', 'face = "+y"\npose = [-90.0, 0.0]'),
        "steps[10].pose",
        "-y up, not +y",
    ),
    "gyro bias not level": (
        edit('phase = "gyro-bias"\nface = "+z"', 'phase = "gyro-bias"\nface = "-z"'),
        "steps[0].pose",
        "level",
    ),
    "a missing limit": (
        edit('"accel.tilt" = { low = 0.0, high = 3.0, unit = "deg" }\n', ""),
        "limits.accel.tilt",
        "missing",
    ),
    "a limit in the wrong unit": (
        edit('high = 600.0, unit = "ug/sqrtHz"', 'high = 0.0006, unit = "g/sqrtHz"'),
        "limits.noise.accel.unit",
        "ug/sqrtHz",
    ),
    "a limit with no bound": (
        edit(
            '"temperature" = { low = 0.0, high = 60.0, unit = "degC" }', '"temperature" = { unit = "degC" }'
        ),
        "limits.temperature",
        "at least one",
    ),
    "a limit upside down": (
        edit("low = 0.0, high = 60.0", "low = 60.0, high = 0.0"),
        "limits.temperature",
        "above high",
    ),
    "a pattern matching nothing": (edit('"agree.*"', '"agre.*"'), "limits.agre.*", "matches no"),
    "save before verification": (
        edit(FIRST_VERIFY, SAVE + "\n" + FIRST_VERIFY),
        "steps[23].kind",
        "after save (steps[22])",
    ),
    "save before calibration is done": (
        edit('[[steps]]\nkind = "calibrate"\nphase = "face-pass2"\nface = "+z"', SAVE),
        "steps[15].kind",
        "half-done",
    ),
    "calibration incomplete": (
        small(MOVE0, 'kind = "calibrate"\nphase = "gyro-bias"'),
        "steps",
        "stops after 1 of 16",
    ),
    "move during the turns": (
        edit('phase = "turn-x"', 'phase = "turn-x"\n\n[[steps]]\nkind = "move"\nouter = 0.0\ninner = 0.0'),
        "steps[5].kind",
        "integrated",
    ),
    "x turn off the roll axis": (
        small('kind = "move"\nouter = 0.0\ninner = 30.0', 'kind = "turn"\naxis = "x"\ndegrees = 360.0'),
        "steps[1].axis",
        "inner",
    ),
    "turn from an unknown pose": (
        small('kind = "turn"\naxis = "y"\ndegrees = 360.0'),
        "steps[0].kind",
        "not known",
    ),
    "verify_turn after no turn": (
        small(MOVE0, 'kind = "verify_turn"\nname = "t"'),
        "steps[1].kind",
        "follow a turn",
    ),
    "duplicate verify name": (
        edit('name = "roll_m30"', 'name = "roll_p30"'),
        "steps[23].name",
        "already used",
    ),
    "read_back before save": (edit(SAVE, ""), "steps[31].kind", "after save"),
    "malformed TOML": (
        edit('name = "nt-ars-standard"', 'name = "nt-ars-standard'),
        "line 5, column",
        "invalid",
    ),
    "duplicate key": (edit("accel = 360.0 ", "accel = 360.0\naccel = 1.0 "), "line 14, column", "invalid"),
    "not UTF-8": (standard_text().encode() + b"\xff\xfe", "byte", "UTF-8"),
    "empty file": ("", "recipe", "required section missing"),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_broken_recipe(tmp_path, name):
    text, field, words = CASES[name]
    path = write(tmp_path, text)
    with pytest.raises(RecipeError) as info:
        compile_recipe(path)
    err = info.value
    msg = str(err)
    assert msg.startswith(f"{path}: "), msg
    assert err.field.startswith(field), msg
    assert words in err.problem, msg
    assert "\n" not in msg


def test_the_examples_message_shape(tmp_path):
    path = write(tmp_path, small('kind = "move"\nouter = 450\ninner = 0'))
    with pytest.raises(RecipeError) as info:
        compile_recipe(path)
    assert str(info.value) == f"{path}: steps[0].outer: must be within ±400° (cable wrap), got 450"


def test_several_problems_are_all_kept(tmp_path):
    path = write(tmp_path, edit("rate_hz = 500", "rate_hz = 30").replace("settle = \"model\" ", "setle = \"model\" "))
    with pytest.raises(RecipeError) as info:
        compile_recipe(path)
    fields = [info.value.field] + [f for f, _ in info.value.more]
    assert {"motion.setle", "motion.settle", "stream.rate_hz"} <= set(fields)
    assert "more" in str(info.value)


def test_missing_file(tmp_path):
    with pytest.raises(RecipeError, match="cannot read"):
        compile_recipe(tmp_path / "nope.toml")


def test_small_recipe_compiles_with_warnings(tmp_path):
    path = write(
        tmp_path,
        small(
            MOVE0,
            'kind = "turn"\naxis = "x"\ndegrees = -360.0',
            'kind = "verify_turn"\nname = "spin"',
            'kind = "move"\nouter = 0.0\ninner = 0.0\nvelocity = 300.0',
        ),
    )
    plan, warnings = compile_recipe(path)
    assert "verify.spin.err" in plan.limits and "gyro.bias.x" not in plan.limits
    assert any("clamps" in w for w in warnings)
