"""`station fixture show|history`: the stored model and its history, from a real records store."""

from __future__ import annotations

import json
import subprocess
import sys

from db.store import RecordStore

MODEL = {"level_x_deg": 0.12, "level_y_deg": -0.05, "outer_offset_deg": 0.03, "inner_offset_deg": -0.07,
         "nonorth_deg": 0.02, "mounts_deg": {"0": [0.1, -0.2, 0.3]}, "sigma": {"level_x_deg": 0.0012}}


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "station.cli", "fixture", *args], capture_output=True, text=True,
                          timeout=60)


def test_show_and_history(tmp_path):
    url = f"sqlite:///{tmp_path / 'records.sqlite'}"
    none = _cli("show", "--fixture-id", "FX-1", "--db", url)
    assert none.returncode == 1
    assert none.stderr.strip() == "station: fixture FX-1 has no model in the records store"
    with RecordStore(url) as store:
        store.add_fixture_model("FX-1", MODEL, "tech.tom", "var/fx/char.mcap")
        store.add_fixture_model("FX-1", {**MODEL, "level_x_deg": 0.13}, "tech.ann")
        store.add_fixture_check("FX-1", 2, False, {"level_x_deg": 0.055}, "tech.ann")
    show = _cli("show", "--fixture-id", "FX-1", "--db", url)
    assert show.returncode == 0, show.stderr
    assert "model v2, made by tech.ann" in show.stdout and "+0.1300°" in show.stdout
    old = _cli("show", "--fixture-id", "FX-1", "--db", url, "--version", "1", "--json")
    doc = json.loads(old.stdout)
    assert doc["model"] == MODEL and doc["recording_path"] == "var/fx/char.mcap"
    hist = _cli("history", "--fixture-id", "FX-1", "--db", url)
    assert hist.returncode == 0, hist.stderr
    assert "2 model version(s)" in hist.stdout and "FAIL" in hist.stdout and "worst residual 0.0550" in hist.stdout
    missing = _cli("show", "--fixture-id", "FX-1", "--db", url, "--version", "7")
    assert missing.returncode == 1 and "model version 7" in missing.stderr
