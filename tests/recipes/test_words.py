"""Every code the station can emit has plain words (station/recipes/words.py): the codes are collected from the
source itself, so a new code without words fails here."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from station.devices.gimbal_profile import DEFAULT_DRIVE_PROFILE
from station.protocol.messages import CalResult
from station.recipes.measurements import REQUIRED_MEASUREMENTS
from station.recipes.words import CODE_WORDS, MEASUREMENT_WORDS, explain, words_for

ROOT = Path(__file__).resolve().parents[2]
CODE = re.compile(r"^[A-Z][A-Z0-9]*(_[A-Z0-9]+)*$")
MEASUREMENT = re.compile(r"^[a-z]+(\.[a-z0-9_]+)+$")  # a measurement's name used as the code: "readback.match"
# calls whose positional arguments carry a failure or alarm code: slot.fail(outcome, code, message),
# _refuse(slot, code, message), engine.fault(code, message), bay._fault(code, message),
# RunInterrupted(kind, code, message), _gimbal_interrupt(kind, code, message)
EMITTERS = {"fail", "_refuse", "fault", "_fault", "RunInterrupted", "_gimbal_interrupt"}
# codes made from a device's own names: f"GIMBAL_{alarm}" and f"CAL_{result}"
FAMILIES = {
    "GIMBAL_": [*DEFAULT_DRIVE_PROFILE.alarm_codes, "ESTOP"],
    "CAL_": [r.name for r in CalResult if r not in (CalResult.OK, CalResult.PENDING, CalResult.NONE)],
}


def _name(func: ast.expr) -> str:
    return func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")


def _strings(node: ast.AST) -> tuple[set[str], set[str]]:
    """Upper-case string constants in an expression, and the constant heads of f-strings (`GIMBAL_`)."""
    codes, prefixes = set(), set()
    for n in ast.walk(node):
        if isinstance(n, ast.Constant) and isinstance(n.value, str) and (CODE.match(n.value)
                                                                         or MEASUREMENT.match(n.value)):
            codes.add(n.value)
        elif isinstance(n, ast.JoinedStr) and n.values and isinstance(n.values[0], ast.Constant):
            prefixes.add(n.values[0].value)
    return codes, prefixes


def emitted_codes(source: str) -> tuple[set[str], set[str]]:
    """Codes in one module: the emitters' arguments, what is assigned to a variable `code` (`code = "X" if ...
    else "Y"`), `failure_code="X"` keywords, and a returned `("CODE", message)` pair (the fixture gate)."""
    codes, prefixes = set(), set()

    def add(node):
        c, p = _strings(node)
        codes.update(c)
        prefixes.update(p)

    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Call):
            if _name(node.func) in EMITTERS:
                for a in node.args:
                    if not isinstance(a, ast.Attribute):  # Outcome.FAIL is the outcome, not the code
                        add(a)
            for kw in node.keywords:
                if kw.arg == "failure_code":
                    add(kw.value)
        elif isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "code" for t in node.targets):
            add(node.value)
        elif isinstance(node, ast.Return) and isinstance(node.value, ast.Tuple) and node.value.elts:
            head = node.value.elts[0]
            if isinstance(head, ast.Constant) and isinstance(head.value, str) and CODE.match(head.value):
                codes.add(head.value)
    return codes, {p for p in prefixes if CODE.match(p.rstrip("_")) and p.endswith("_")}


def station_codes() -> tuple[set[str], set[str]]:
    codes, prefixes = set(), set()
    files = [*(ROOT / "station").rglob("*.py")]
    for path in files:
        if path.parts[-2] == "recipes" and path.name in ("sequence.py", "words.py"):
            continue  # the recipe checker's fail() raises RecipeErrors (field names), not codes
        c, p = emitted_codes(path.read_text())
        codes |= c
        prefixes |= p
    return codes, prefixes


CODES, PREFIXES = station_codes()


def test_the_scan_sees_the_codes_it_must():
    """The scanner is not vacuous: codes from every layer that emits them are found."""
    assert {"NO_RESPONSE", "SERIAL_MISMATCH", "PORT_IN_USE", "GIMBAL_LATCHED", "NO_UNITS", "LINK_LOST",
            "LINK_ERRORS", "STREAM_STALLED", "FACE_MISMATCH", "CASE_FRAME", "ESTOP", "ABORTED", "STOPPED",
            "STEP_CRASH", "UNIT_REBOOTED", "STATION_STOPPED", "BAY_FAILED", "RUN_ERROR", "FIXTURE_CHECK_DUE",
            "FIXTURE_CHECK_FAILED", "PREFLIGHT_REFUSED", "GIMBAL_MOVE_TIMEOUT", "readback.match"} <= CODES, CODES
    assert {"GIMBAL_", "CAL_"} <= PREFIXES, PREFIXES
    assert "FAIL" not in CODES and "ERROR" not in CODES  # outcomes are not codes


def test_a_new_code_without_words_is_caught():
    src = ('def f(slot, engine):\n'
           '    slot.fail(Outcome.FAIL, "BRAND_NEW_CODE", "x")\n'
           '    engine.fault(f"WIDGET_{name}", "y")\n')
    codes, prefixes = emitted_codes(src)
    assert codes == {"BRAND_NEW_CODE"} and prefixes == {"WIDGET_"}
    assert words_for("BRAND_NEW_CODE") is None and words_for("WIDGET_X") is None


@pytest.mark.parametrize("code", sorted(CODES))
def test_every_emitted_code_has_words(code):
    w = words_for(code)
    assert w is not None, f"{code} is emitted by the station but has no entry in station/recipes/words.py"
    assert w.reason and w.action


@pytest.mark.parametrize("prefix", sorted(PREFIXES))
def test_every_code_family_has_words_for_each_member(prefix):
    assert prefix in FAMILIES, f"codes {prefix}… are built from names this test does not know: list them here"
    for member in FAMILIES[prefix]:
        assert words_for(prefix + member) is not None, prefix + member


@pytest.mark.parametrize("name", sorted(REQUIRED_MEASUREMENTS))
def test_every_measurement_has_words_and_a_concrete_name_resolves_to_its_family(name):
    assert words_for(name) is not None, f"measurement {name} has no entry in station/recipes/words.py"
    concrete = name.replace("*", "face_up")
    assert words_for(concrete) is words_for(name)


def test_a_measurement_judged_against_anothers_limit_has_that_ones_words():
    from station.recipes.catalog import ALSO_REPORTED

    for reported, judged_as in ALSO_REPORTED.items():
        assert words_for(reported.replace("*", "x360")) is words_for(judged_as) is not None


def test_no_stale_entries():
    """Every catalog entry is for something the station can emit (a renamed code leaves no dead words)."""
    families = {p + m for p, ms in FAMILIES.items() for m in ms}
    for key in CODE_WORDS:
        if "*" in key:
            assert key.rstrip("*") in PREFIXES, key
        else:
            assert key in CODES or key in families, key
    assert not {c for c in CODES if MEASUREMENT.match(c)} - set(REQUIRED_MEASUREMENTS)  # a code, not a typo
    for key in MEASUREMENT_WORDS:
        assert any(re.fullmatch(re.escape(key).replace(r"\*", ".+"), n.replace("*", "x"))
                   for n in REQUIRED_MEASUREMENTS), key


def test_the_numbers_are_filled_in():
    m = {"name": "noise.accel", "value": 3025.18, "unit": "ug/sqrtHz", "low": None, "high": 600.0}
    assert explain("noise.accel", [m]).line() == ("Accelerometer too noisy: 3025 µg/√Hz, limit 600 µg/√Hz — "
                                                  "check the unit's mounting; retest once, then scrap")
    v = {"name": "verify.tilt_a.roll_err", "value": -0.2345, "unit": "deg", "low": -0.1, "high": 0.1}
    assert explain(v["name"], [v]).reason == "Roll wrong after calibration (pose tilt_a): -0.234°, limit ±0.1°"
    loss = {"name": "link.sample_loss", "value": 0.0123, "unit": "1", "low": None, "high": 0.001}
    assert explain("link.sample_loss", [loss]).reason.endswith(": 1.23 %, limit 0.1 %")
    t = {"name": "temperature", "value": 61.04, "unit": "degC", "low": 10.0, "high": 45.0}
    assert explain("temperature", [t]).reason.endswith(": 61°C, allowed 10°C to 45°C")
    nan = {"name": "gyro.bias.x", "value": None, "unit": "deg/s", "low": -0.5, "high": 0.5}
    assert explain("gyro.bias.x", [nan]).reason.endswith(": no value, limit ±0.5 °/s")
    # a yes/no check has no numbers to show; a code without its measurement at hand gives the words alone
    rb = {"name": "readback.match", "value": 0.0, "unit": "", "low": 1.0, "high": 1.0}
    assert explain("readback.match", [rb]).reason == words_for("readback.match").reason
    assert explain("noise.accel").reason == "Accelerometer too noisy"
    assert explain(None) is None
    assert explain("NOT_A_CODE").reason == "Unexpected failure NOT_A_CODE"
