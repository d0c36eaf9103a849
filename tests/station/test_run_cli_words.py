"""`station run` prints each failed unit's reason in plain words (station/recipes/words.py) and what to do, with
the station's own code and message below for a technician."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from station.cli import EXIT_NOT_PASSED
from station.recipes.words import explain

BIN = Path(sys.executable).parent
RECIPE = Path(__file__).resolve().parents[2] / "recipes" / "nt-ars-standard.toml"


def _run(tmp_path: Path, *extra: str) -> subprocess.CompletedProcess:
    # a unit that never answers fails preflight: the plate ends at once (NO_UNITS), nothing moves
    cmd = [str(BIN / "station"), "run", "--data-dir", str(tmp_path), "--recipe", str(RECIPE), "--sim", "1",
           "--speed", "20", "--defect", "1=silent", "--no-records", *extra]
    env = {**os.environ, "COLUMNS": "300", "NO_COLOR": "1"}  # one table row per line
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)


def test_station_run_says_why_in_plain_words(tmp_path):
    words = explain("NO_RESPONSE")
    out = _run(tmp_path)
    assert out.returncode == EXIT_NOT_PASSED, out.stderr
    row = next(line for line in out.stdout.splitlines() if "ERROR" in line)
    assert f"{words.reason} — {words.action}" in row, out.stdout
    assert "NO_RESPONSE: slot 1: the unit on" in out.stdout  # the detail, on the line below

    res = json.loads(_run(tmp_path / "j", "--json").stdout)
    (unit,) = res["units"]
    assert (unit["failure_code"], unit["plain"], unit["action"]) == ("NO_RESPONSE", words.reason, words.action)
