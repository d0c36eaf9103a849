"""`station analyze RUN.mcap [--json]`: re-run the host's analysis on a recorded run and check that it
reproduces the parameters the station recorded when it decided.

Exit status: 0 analysed, and every recorded host parameter reproduced (or none were recorded to compare
with); 1 a recorded parameter does not reproduce; 2 the file is missing, is not a recording, or holds no
unit; 3 the recording is incomplete: truncated (its writer never finished) or the run ended early (aborted,
stopped, e-stopped, faulted, refused at preflight), so its units' data do not cover the procedure."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from station.results import Outcome

if TYPE_CHECKING:
    from station.analysis import UnitAnalysis
    from station.engine.plan import Limit

# Recomputation is the same code on the same (losslessly recorded) numbers: anything above float noise
# means the recording or the code changed.
REPRODUCE_REL = 1e-9


def add_parser(sub) -> None:
    an = sub.add_parser("analyze", help="re-compute a run's parameters and measurements from its MCAP file")
    an.add_argument("file")
    an.add_argument("--json", action="store_true")
    an.set_defaults(func=lambda a: analyze_command(a.file, a.json))


def limits_from(recipe: dict | None) -> dict[str, Limit]:
    """The plan's limits as the start document's recipe carries them: {name: {low, high, unit}} or
    {name: [low, high(, unit)]}."""
    from station.engine.plan import Limit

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
    name: str | None = None
    largest, ok, compared, missing = 0.0, True, 0, []
    for r in recorded_params:
        if r.get("source") != "host":
            continue
        p = mine.get(r["name"])
        if p is None:
            missing.append(r["name"])
            ok = False
            continue
        compared += 1
        value = float("nan") if r.get("value") is None else float(r["value"])
        diff = abs(p.value - value) if math.isfinite(value) else math.inf
        if diff > REPRODUCE_REL * max(1.0, abs(value)):
            ok = False
        if name is None or diff > largest:
            name, largest = r["name"], diff
    return {"name": name, "diff": largest, "ok": ok, "compared": compared, "missing": missing}


def _outcome(a: UnitAnalysis) -> str:
    return Outcome.PASS if all(m.outcome == Outcome.PASS for m in a.measurements) else Outcome.FAIL


def _ended_early(run) -> str | None:
    """How the run ended, when it did not run to its end: "truncated: ...", "abort: ...", "fault: ..."."""
    if run.truncated or run.stop is None:
        return f"truncated ({run.error or 'no stop document'})"
    stop = run.stop
    reason = str(stop.get("reason") or "")
    if stop.get("exit_status") == "abort" or reason.split(":")[0] in ("stop", "abort", "estop", "fault"):
        return f"{'aborted' if stop.get('exit_status') == 'abort' else 'ended early'} ({reason})"
    return None


def _stop_result(run, serial: str) -> dict:
    return dict(((run.stop or {}).get("results") or {}).get(serial) or {})


def analyze_command(path: str | Path, json_out: bool = False, limits: dict[str, Limit] | None = None,
                    checks: dict | None = None) -> int:
    # the analysis and the MCAP reader are imported once the command runs, not to build the parser
    from station.analysis import analyze_unit
    from station.recording.layout import CUT_METADATA
    from station.recording.reader import RESULT, read_run, recorded, unit_recordings

    path = Path(path)
    if not path.is_file():
        print(f"station: analyze: {path}: {'not a file' if path.exists() else 'no such file'}", file=sys.stderr)
        return 2
    try:
        run = read_run(path)
    except OSError as exc:
        print(f"station: analyze: cannot read {path}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    if run.start is None:
        print(f"station: analyze: {path} is not a run recording ({run.error or 'no start document'})",
              file=sys.stderr)
        return 2
    recipe = (run.start or {}).get("recipe") or {}
    limits = limits if limits is not None else limits_from(recipe)
    checks = checks if checks is not None else dict(recipe.get("settings") or {})
    early = _ended_early(run)
    units: list[dict[str, Any]] = []
    for rec in unit_recordings(run):
        a = analyze_unit(rec, limits, checks)
        res = recorded(run, rec.serial, RESULT)
        rec_outcome = res[-1].get("outcome") if res else _stop_result(run, rec.serial).get("outcome")
        units.append({"serial": rec.serial, "outcome": "INCOMPLETE" if early else str(_outcome(a)),
                      "recorded_outcome": rec_outcome,
                      "reproduce": compare_parameters(a, recorded(run, rec.serial)),
                      "samples": len(rec.samples), "analysis": a})
    seen = {u["serial"] for u in units}
    only = run.metadata.get(CUT_METADATA, {}).get("serial")  # a unit's cut holds no other unit's data
    for serial in _unanalysed(run, seen):  # e.g. failed preflight: a result, no samples
        if only is not None and serial != only:
            continue
        res = recorded(run, serial, RESULT)
        r = res[-1] if res else _stop_result(run, serial)
        units.append({"serial": serial, "outcome": "NOT ANALYSED", "recorded_outcome": r.get("outcome"),
                      "failure_code": r.get("failure_code"), "failure_message": r.get("failure_message"),
                      "reproduce": {"ok": True, "compared": 0, "missing": [], "name": None, "diff": 0.0},
                      "samples": 0, "analysis": None})
    status = (2 if not units else 1 if not all(u["reproduce"]["ok"] for u in units) else 3 if early else 0)
    if json_out:
        doc = {"file": str(path), "truncated": run.truncated, "error": run.error, "messages": run.messages,
               "ended_early": early, "exit_status": (run.stop or {}).get("exit_status"),
               "recipe": {k: recipe.get(k) for k in ("name", "version", "sha256")}, "status": status,
               "units": [{**{k: v for k, v in u.items() if k != "analysis"}, **_analysis_dict(u["analysis"])}
                         for u in units]}
        print(json.dumps(doc, indent=2, default=str).replace("NaN", "null"))
        return status
    _print_tables(path, run, units, status, early)
    return status


def _unanalysed(run, seen: set[str]) -> list[str]:
    """Units the run knew (a result topic or the stop document) that left no samples to analyse."""
    from station.recording.reader import RESULT

    names = set((run.stop or {}).get("results") or {})
    names |= {t.split("/")[1] for t in run.topics if t.startswith("unit/") and t.endswith("/" + RESULT)}
    return sorted(names - seen)


def _analysis_dict(a: UnitAnalysis | None) -> dict:
    if a is None:
        return {"measurements": [], "parameters": [], "notes": []}
    return {"measurements": [m.to_dict() for m in a.measurements], "parameters": [p.to_dict() for p in a.parameters],
            "notes": a.notes}


def _print_tables(path, run, units: list[dict], status: int, early: str | None) -> None:
    from rich.console import Console
    from rich.table import Table

    con = Console()
    con.print(f"[bold]{path}[/]: {run.messages} messages" + (f" [yellow](truncated: {run.error})[/]"
                                                             if run.truncated else ""))
    if early and not run.truncated:
        con.print(f"[yellow]the run {early}: its units' data are incomplete[/]")
    if not units:
        con.print("[red]no unit recorded[/]")
    for u in units:
        a: UnitAnalysis | None = u["analysis"]
        if a is None:
            con.print(f"{u['serial']}: {u['recorded_outcome']} {u.get('failure_code') or ''}: "
                      f"{u.get('failure_message') or ''} (no samples recorded: not analysed)")
            continue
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
    con.print(f"exit status {status}" + (f": the recording is {'truncated' if run.truncated else 'incomplete'}"
                                         if status == 3 else ""))
