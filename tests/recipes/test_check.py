"""`station recipe check`: a table and totals for a good recipe, one error line and exit 2 for a bad one."""

from __future__ import annotations

import json
import re

from station.recipes import REQUIRED_MEASUREMENTS, compile_recipe, predict
from station.recipes.check import check_command

from .helpers import ROOT, STANDARD, standard_text, write


def test_good_recipe_prints_plan_and_totals(capsys):
    assert check_command(STANDARD) == 0
    out = capsys.readouterr().out
    total = predict(compile_recipe(STANDARD)[0]).total
    assert f"predicted {int(total // 60)}:" in out and "lower bound" in out
    assert "calibrate face-pass2 -x" in out and "ok " in out


def test_bad_recipe_is_one_line_and_exit_2(tmp_path, capsys):
    path = write(tmp_path, standard_text().replace("rate_hz = 500", "rate_hz = 7"))
    assert check_command(path) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "stream.rate_hz" in lines[0] and str(path) in lines[0]


def test_json_output(tmp_path, capsys):
    assert check_command(STANDARD, json_out=True) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["ok"] and len(doc["steps"]) == len(doc["prediction"]["step_s"])
    assert doc["recipe"]["sha256"] == compile_recipe(STANDARD)[0].recipe_sha256
    bad = write(tmp_path, "[recipe\n")
    assert check_command(bad, json_out=True) == 2
    doc = json.loads(capsys.readouterr().out)
    assert not doc["ok"] and doc["error"]["field"].startswith("line 1")


def test_every_required_measurement_is_documented():
    doc = (ROOT / "docs" / "recipes.md").read_text(encoding="utf-8")
    rows = dict(re.findall(r"^\| `([^`]+)` \| `([^`]+)` \|", doc, flags=re.M))
    for name, m in REQUIRED_MEASUREMENTS.items():
        if not name.startswith("agree."):
            assert rows.get(name) == m.unit, name
    assert rows.get("agree.<parameter>") == "z"


def test_the_documented_example_compiles(tmp_path):
    doc = (ROOT / "docs" / "recipes.md").read_text(encoding="utf-8")
    block = re.search(r"```toml\n(.*?)```", doc, flags=re.S).group(1)
    plan, warnings = compile_recipe(write(tmp_path, block))
    assert warnings == [] and "verify.turn.err" in plan.limits and "gyro.bias.x" not in plan.limits
