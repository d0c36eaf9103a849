"""`station analyze RUN.mcap [--json]`: re-run the host's analysis on a recorded run and check that it
reproduces the parameters the station recorded when it decided.

Exit status: 0 analysed, and every recorded host parameter reproduced (or none were recorded to compare
with); 1 a recorded parameter does not reproduce; 2 the file holds no unit to analyse."""

from __future__ import annotations

import json
import math
from pathlib import Path

from station.analysis import UnitAnalysis, analyze_unit
from station.engine.plan import Limit
from station.mcap_reader import RESULT, read_run, recorded, unit_recordings
from station.results import Outcome

# Recomputation is the same code on the same (losslessly recorded) numbers: anything above float noise
# means the recording or the code changed.
REPRODUCE_REL = 1e-9


def limits_from(recipe: dict | None) -> dict[str, Limit]:
    """The plan's limits as the start document's recipe carries them: {name: {low, high, unit}} or
    {name: [low, high(, unit)]}."""
    out: dict[str, Limit] = {}
    for name, v in ((recipe or {}).get("limits") or {}).items():
        if isinstance(v, dict):
            out[name] = Limit(v.get("low"), v.get("high"), v.get("unit", ""))
        else:
            out[name] = Limit(*v)
    return out


def compare_parameters(analysis: UnitAnalysis, recorded_params: list[dict]) -> dict:
    """Largest difference between the recomputed host parameters and the recorded ones."""
    mine = {p.name: p for p in analysis.parameters if p.source == "host"}
    worst = {"name": None, "diff": 0.0, "ok": True, "compared": 0, "missing": []}
    for r in recorded_params:
        if r.get("source") != "host":
            continue
        p = mine.get(r["name"])
        if p is None:
            worst["missing"].append(r["name"])
            worst["ok"] = False
            continue
        worst["compared"] += 1
        value = float("nan") if r.get("value") is None else float(r["value"])
        diff = abs(p.value - value) if math.isfinite(value) else math.inf
        if diff > REPRODUCE_REL * max(1.0, abs(value)):
            worst["ok"] = False
        if worst["name"] is None or diff > worst["diff"]:
            worst.update(name=r["name"], diff=diff)
    return worst


def _outcome(a: UnitAnalysis) -> str:
    return Outcome.PASS if all(m.outcome == Outcome.PASS for m in a.measurements) else Outcome.FAIL


def analyze_command(path: str | Path, json_out: bool = False, limits: dict[str, Limit] | None = None,
                    checks: dict | None = None) -> int:
    run = read_run(path)
    recipe = (run.start or {}).get("recipe") or {}
    limits = limits if limits is not None else limits_from(recipe)
    checks = checks if checks is not None else dict(recipe.get("settings") or {})
    units = []
    for rec in unit_recordings(run):
        a = analyze_unit(rec, limits, checks)
        res = recorded(run, rec.serial, RESULT)
        units.append({"serial": rec.serial, "outcome": str(_outcome(a)),
                      "recorded_outcome": res[-1].get("outcome") if res else None,
                      "reproduce": compare_parameters(a, recorded(run, rec.serial)),
                      "samples": len(rec.samples), "analysis": a})
    status = 2 if not units else 0 if all(u["reproduce"]["ok"] for u in units) else 1
    if json_out:
        doc = {"file": str(path), "truncated": run.truncated, "error": run.error, "messages": run.messages,
               "recipe": {k: recipe.get(k) for k in ("name", "version", "sha256")}, "status": status,
               "units": [{**{k: v for k, v in u.items() if k != "analysis"},
                          "measurements": [m.to_dict() for m in u["analysis"].measurements],
                          "parameters": [p.to_dict() for p in u["analysis"].parameters],
                          "notes": u["analysis"].notes} for u in units]}
        print(json.dumps(doc, indent=2, default=str).replace("NaN", "null"))
        return status
    _print_tables(path, run, units, status)
    return status


def _print_tables(path, run, units: list[dict], status: int) -> None:
    from rich.console import Console
    from rich.table import Table

    con = Console()
    con.print(f"[bold]{path}[/]: {run.messages} messages" + (f" [yellow](truncated: {run.error})[/]"
                                                             if run.truncated else ""))
    if not units:
        con.print("[red]no unit recorded[/]")
    for u in units:
        a: UnitAnalysis = u["analysis"]
        t = Table(title=f"{u['serial']}: {u['outcome']} (recorded: {u['recorded_outcome']}), "
                  f"{u['samples']} samples")
        for col in ("measurement", "value", "unit", "low", "high", "outcome"):
            t.add_column(col, justify="right" if col in ("value", "low", "high") else "left")
        for m in a.measurements:
            style = "" if m.outcome == Outcome.PASS else "red"
            t.add_row(m.name, "-" if m.value is None else f"{m.value:.6g}", m.unit,
                      "" if m.low is None else f"{m.low:g}", "" if m.high is None else f"{m.high:g}",
                      m.outcome, style=style)
        con.print(t)
        r = u["reproduce"]
        verdict = "[green]reproduced[/]" if r["ok"] else "[red]NOT reproduced[/]"
        con.print(f"host parameters {verdict}: {r['compared']} compared, largest difference "
                  f"{r['diff']:.3g} ({r['name']})" + (f", missing {r['missing']}" if r["missing"] else ""))
        for note in a.notes:
            con.print(f"  note: {note}")
    con.print(f"exit status {status}")
