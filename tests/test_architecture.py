"""The layering rules (pyproject's import-linter contracts) hold, checked by the test suite itself."""

import re
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_import_contracts_are_kept():
    exe = Path(sys.executable).with_name("lint-imports")
    out = subprocess.run([str(exe)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    assert " broken" in out.stdout and "0 broken" in out.stdout


def _layered() -> set[str]:
    """Every module the layers contract names (import-linter's `|` and `:` separate a layer's peers)."""
    doc = tomllib.loads((ROOT / "pyproject.toml").read_text())
    (layers,) = [c for c in doc["tool"]["importlinter"]["contracts"] if c["type"] == "layers"]
    return {name.strip() for layer in layers["layers"] for name in re.split(r"[|:]", layer)}


def test_every_module_has_a_layer():
    """The layers contract is exhaustive: import-linter checks that only within `containers`, and one container
    cannot order station's modules among db, web and fixtures, so it is checked here. A new module of
    station/ (or a new package beside these) is placed in the contract, not left unchecked."""
    children = {f"station.{p.stem}" for p in (ROOT / "station").iterdir()
                if (p.suffix == ".py" and p.stem != "__init__") or (p / "__init__.py").exists()}
    assert _layered() >= {"db", "web", "fixtures"}
    assert sorted(children - _layered()) == []
    assert sorted(_layered() - children - {"db", "web", "fixtures"}) == []  # no stale names either
