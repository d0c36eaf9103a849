"""Case-frame accuracy on realistic simulated fixtures (`python -m benchmarks.bench_station accuracy
--fixture-seeds K`). Per fixture seed: the fixture is characterised as `station fixture characterise --sim 8`
does (station.fixture_run's routine, eight reference units, both seats), then every plate is calibrated in up
to three columns on that same fixture with the same units:

    characterised  frame "case" with the model the characterisation found (what the product uses)
    truth          frame "case" with the simulator's true model (separates characterisation from calibration)
    fixture        frame "fixture", no model (the behaviour before fixture models)

A rejected unit is a good one unless its true parameters are outside the recipe's limits. The error is the
case-frame truth: each passed unit's saved calibration applied to its true sensor model with
its case truly level, |roll| and |pitch| of what it then reports. Every characterisation and plate is a line of
the results file (JSON lines) as soon as it is done: a run that is stopped resumes where it was."""

from __future__ import annotations

import argparse
import json
import re
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from station.recipes.compiler import compile_recipe
from tests.station.plate import STANDARD

COLUMNS = ("characterised", "truth", "fixture")
UNITS = 8


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def case_level_error(unit, truth: dict) -> list[float]:
    """|roll|, |pitch| (deg) the unit reports with its saved calibration when its case is truly level: its true
    sensor model (bias, and K_case = `ideal_accel_matrix_case`, raw = inv(K_case)·g + bias) through the
    stored correction G·diag(1/scale)·(raw − bias)."""
    from station.calib.attitude import roll_pitch

    cal = unit.nvm.cal
    g_case = np.array([0.0, 0.0, -1.0])
    raw = np.linalg.solve(np.array(truth["ideal_accel_matrix_case"]), g_case) + np.array(truth["accel_bias"])
    out = cal.accel_matrix @ ((raw - cal.accel_bias) / cal.accel_scale)
    return [abs(float(x)) for x in roll_pitch(out)]


# ---- the characterisation ---------------------------------------------------------------------------------
def _sim_args(fixture_seed: int, speed: float, seed: int, units: int) -> argparse.Namespace:
    """What `station fixture characterise --sim N --fixture-seed K --no-records` parses to (Session's fields)."""
    return argparse.Namespace(sim=units, gimbal=None, unit=[], slot=[], speed=speed, seed=seed,
                              fixture_seed=fixture_seed, fixture_drift=0.0, fixture_drift_max=None)


async def characterise_sim(fixture_seed: int, speed: float, seed: int, units: int = UNITS,
                           progress=lambda _m: None) -> dict:
    """The fixture model `station fixture characterise` finds on the simulated fixture `fixture_seed` with
    `units` reference units (slots 1..units), and its errors against the simulator's truth."""
    from station.calib.fixture_fit import characterise
    from station.fixture_run import characterisation_captures, model_document
    from station.fixture_session import Session

    slots = list(range(units))
    async with Session(_sim_args(fixture_seed, speed, seed, units), slots) as s:
        serials = [r.serial for r in s.refs]
        truth = s.sim.fixture.truth()
        caps = await characterisation_captures(s, progress)
    fit = characterise(caps)
    doc = model_document(fit, f"sim-fixture-{fixture_seed}", "bench", slots)
    return {"model": doc, "errors": fit_errors(doc, truth, seed, serials)}


def fit_errors(doc: dict, truth: dict, seed: int, serials: list[str]) -> dict:
    """Recovered minus true, deg, in the characterisation's gauge (station.calib.fixture_fit.in_gauge): every
    pose is approached from below, so each true offset is less half its axis' backlash (the load trails)."""
    from fixtures.kinematics import random_mount
    from fixtures.reference import RESIDUAL_MAX_DEG
    from fixtures.unit.model import unit_rng
    from station.calib.fixture import FixtureModel
    from station.calib.fixture_fit import in_gauge

    t = dict(truth)
    t["outer_offset_deg"] -= t["outer"]["backlash_deg"] / 2
    t["inner_offset_deg"] -= t["inner"]["backlash_deg"] / 2
    t["mounts_deg"] = {k: v for k, v in t["mounts_deg"].items() if int(k) in doc["slots"]}
    refs = {u: np.degrees(random_mount(unit_rng(seed, u, "reference"), RESIDUAL_MAX_DEG).as_rotvec())
            for u in serials}  # fixtures.reference.make_reference's residual tilts
    want, _ = in_gauge(FixtureModel.from_dict(t), refs)
    got = FixtureModel.from_dict(doc)
    params = doc["parameters"]

    def err(name: str, g: float, w: float) -> dict:
        sigma = params.get(name, {}).get("sigma")
        return {"error": g - w, "sigma": sigma, "z": (g - w) / sigma if sigma else None}

    out = {"level_y": err("level_y", got.level_y_deg, want.level_y_deg),
           "outer_offset": err("outer_offset", got.outer_offset_deg, want.outer_offset_deg),
           "inner_offset": err("inner_offset", got.inner_offset_deg, want.inner_offset_deg),
           "nonorth": err("nonorth", got.nonorth_deg, want.nonorth_deg)}
    for s in doc["slots"]:  # the mounting's tilt (x, y); its yaw is case-side and gravity does not see it
        for k, a in enumerate("xy"):
            out[f"mount.{s}.{a}"] = err(f"mount.{s}.{a}", got.mounts_deg[s][k], want.mounts_deg[s][k])
    return out


# ---- the plates -------------------------------------------------------------------------------------------
async def fixture_plate(tmp: Path, speed: float, seed: int, fixture_seed: int, frame: str, units: int = UNITS,
                        fixture=None):
    """One plate on the realistic fixture `fixture_seed`, on the bay's own clock. frame "case" calibrates with
    `fixture` (a station.fixture_use.FixtureUse; None: the bay's true model), "fixture" without any."""
    from fixtures.bay import BaySettings, SimBay
    from station.engine.runner import StationInfo
    from station.fixture_use import from_sim_truth
    from station.runs import BayEndpoints, run_plate

    path = tmp / f"standard-{frame}.toml"
    path.write_text(with_frame(STANDARD.read_text(encoding="utf-8"), frame), encoding="utf-8")
    plan, _ = compile_recipe(path)
    settings = BaySettings(units=units, speed=speed, seed=seed, modbus_port=0, fixture_seed=fixture_seed)
    async with SimBay(settings) as bay:
        ep = bay.endpoints()
        endpoints = BayEndpoints(f"tcp://127.0.0.1:{ep['modbus']['port']}", [u["port"] for u in ep["units"]],
                                 [u["serial"] for u in ep["units"]])
        if frame == "case" and fixture is None:
            fixture = from_sim_truth(bay.fixture.truth())
        result = await run_plate(plan, endpoints, StationInfo(operator="bench"), tmp, None, time_scale=speed,
                                 fixture=fixture if frame == "case" else None, clock=bay.clock)
        return result, bay


def with_frame(text: str, frame: str) -> str:
    """The recipe with `[calibration] frame = "<frame>"`, whether or not it has that table or key already."""
    line = f'frame = "{frame}"'
    m = re.search(r"^\[calibration\][^\n]*\n", text, re.M)
    if m is None:
        return text + f"\n[calibration]\n{line}\n"
    end = re.search(r"^\[", text[m.end():], re.M)
    body = text[m.end():m.end() + end.start()] if end else text[m.end():]
    body = re.sub(r"^frame\s*=.*$", line, body, count=1, flags=re.M) if re.search(r"^frame\s*=", body, re.M) \
        else line + "\n" + body
    return text[:m.end()] + body + (text[m.end() + end.start():] if end else "")


async def _plate_row(column: str, fseed: int, seed: int, speed: float, units: int, model: dict | None) -> dict:
    from station.fixture_use import FixtureUse

    fixture = FixtureUse(model, None, f"characterisation of fixture seed {fseed}") if column == "characterised" \
        else None
    frame = "fixture" if column == "fixture" else "case"
    cpu, wall = _cpu(), time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        result, bay = await fixture_plate(Path(tmp), speed, seed, fseed, frame, units, fixture)
    rows = []
    for slot, unit in zip(result.report.slots, bay.units, strict=True):
        ok = str(slot.outcome) == "PASS"
        rows.append({"slot": slot.name, "serial": unit.serial, "outcome": str(slot.outcome),
                     "failure": None if ok else f"{slot.failure_code}: {slot.failure_message}",
                     "case_level_deg": case_level_error(unit, bay.truth(unit.serial)) if ok else None})
    return {"kind": "plate", "column": column, "fixture_seed": fseed, "seed": seed, "units": rows,
            "cpu_s": _cpu() - cpu, "wall_s": time.monotonic() - wall}


def _load(path: Path) -> list[dict]:
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except ValueError:
            break  # a line cut short by a stop: it is done again
    return rows


async def case_accuracy(plates: int, fixture_seeds: int, speed: float, results: Path | None = None,
                        columns=COLUMNS, units: int = UNITS, first_fixture_seed: int = 9001,
                        progress=print) -> dict:
    """`plates` plates of `units` on each of `fixture_seeds` fixtures (seeds from `first_fixture_seed`, which
    the tests do not use); the plates' unit seeds are 500 + 10·k + p. `results`: the JSON-lines file to resume
    from and append to (None: a temporary one)."""
    bad = set(columns) - set(COLUMNS)
    if bad or not columns:
        raise ValueError(f"columns: choose from {', '.join(COLUMNS)}, got {', '.join(columns) or 'none'}")
    if not 1 <= plates <= 10:
        raise ValueError(f"plates per fixture seed: 1 to 10 (their unit seeds must not overlap), got {plates}")
    with tempfile.TemporaryDirectory() as tmp:
        path = results or Path(tmp) / "results.jsonl"
        done = _load(path)
        with path.open("a") as out:
            def keep(row: dict) -> None:
                done.append(row)
                out.write(json.dumps(row, default=float) + "\n")
                out.flush()

            for k in range(fixture_seeds):
                fseed = first_fixture_seed + k
                char = next((r for r in done if r["kind"] == "characterisation" and r["fixture_seed"] == fseed
                             and r["units"] == units), None)
                if char is None and "characterised" in columns:
                    progress(f"fixture {fseed}: characterising with {units} reference units")
                    cpu, wall = _cpu(), time.monotonic()
                    c = await characterise_sim(fseed, speed, 900 + k, units)
                    char = {"kind": "characterisation", "fixture_seed": fseed, "units": units, **c,
                            "cpu_s": _cpu() - cpu, "wall_s": time.monotonic() - wall}
                    keep(char)
                for p in range(plates):
                    seed = 500 + 10 * k + p
                    for col in columns:
                        if any(r["kind"] == "plate" and (r["column"], r["fixture_seed"], r["seed"]) ==
                               (col, fseed, seed) and len(r["units"]) == units for r in done):
                            continue
                        row = await _plate_row(col, fseed, seed, speed, units, char and char["model"])
                        keep(row)
                        passed = sum(u["outcome"] == "PASS" for u in row["units"])
                        progress(f"fixture {fseed} plate seed {seed} {col}: {passed}/{units} PASS, "
                                 f"{row['cpu_s']:.0f} s CPU, {row['wall_s']:.0f} s wall")
        seeds = {first_fixture_seed + k: 500 + 10 * k for k in range(fixture_seeds)}
        asked = [r for r in done if r["fixture_seed"] in seeds
                 and (r["kind"] != "plate" or r["seed"] - seeds[r["fixture_seed"]] < plates)]
        return summarise(asked, columns, units)


def true_out_of_spec(fixture_seed: int, seed: int, index: int, serial: str, limits) -> list[str]:
    """The unit's TRUE parameters that are outside the recipe's limits (the simulator draws gyro scales from
    N(1, 0.02): about 2 % of units are truly beyond ±5 %): rejecting such a unit is right. The unit's truth is
    the bay's (fixtures.bay: its error model from the plate's seed and serial, its slot's mounting)."""
    from fixtures.fixture import FixtureModel as SimFixture
    from fixtures.unit.model import ErrorModel

    t = ErrorModel.draw(seed, serial).truth(SimFixture.draw(fixture_seed).mount(index))
    true = {"gyro.scale": t["gyro_effective_scale"], "gyro.bias": t["gyro_bias"], "accel.bias": t["accel_bias"],
            "accel.scale": t["accel_scale"]}
    out = []
    for name, values in true.items():
        for axis, v in zip("xyz", values, strict=False):
            lim = limits.get(f"{name}.{axis}")
            if lim is not None and not ((lim.low is None or v >= lim.low) and (lim.high is None or v <= lim.high)):
                out.append(f"{name}.{axis} = {v:.4f}")
    return out


def summarise(rows: list[dict], columns=COLUMNS, units: int = UNITS) -> dict:
    """Per column: units, passed, good units rejected (true parameters in spec), truly out-of-spec units
    rejected and passed, the case-frame level error of the passed ones; the characterisations' errors."""
    limits = compile_recipe(STANDARD)[0].limits
    chars = [r for r in rows if r["kind"] == "characterisation" and r["units"] == units]
    out: dict = {"fixture_seeds": sorted({r["fixture_seed"] for r in rows}),
                 "cpu_s": sum(r["cpu_s"] for r in rows), "columns": {}, "characterisation": {}}
    for col in columns:
        plates = [r for r in rows if r["kind"] == "plate" and r["column"] == col and len(r["units"]) == units]
        us = [u for r in plates for u in r["units"]]
        errs = [e for u in us if u["case_level_deg"] for e in u["case_level_deg"]]
        bad = {(r["seed"], u["serial"]): true_out_of_spec(r["fixture_seed"], r["seed"], k, u["serial"], limits)
               for r in plates for k, u in enumerate(r["units"])}
        passed = [u["outcome"] == "PASS" for r in plates for u in r["units"]]
        spec = [not bad[(r["seed"], u["serial"])] for r in plates for u in r["units"]]
        out["columns"][col] = {
            "plates": len(plates), "units": len(us), "passed": sum(passed),
            "good_units_rejected": sum(g and not p for g, p in zip(spec, passed, strict=True)),
            "out_of_spec_rejected": sum(not g and not p for g, p in zip(spec, passed, strict=True)),
            "out_of_spec_passed": sum(not g and p for g, p in zip(spec, passed, strict=True)),
            "failures": [f"fixture {r['fixture_seed']} seed {r['seed']} {u['slot']}: {u['failure']}"
                         + (f" (truly out of spec: {', '.join(bad[(r['seed'], u['serial'])])})"
                            if bad[(r["seed"], u["serial"])] else "")
                         for r in plates for u in r["units"] if u["failure"]],
            "case_level_roll_pitch_deg": _stats(errs)}
    if chars:
        names = chars[0]["errors"]
        groups = {"level_y": ["level_y"], "encoder_offsets": ["outer_offset", "inner_offset"],
                  "nonorth": ["nonorth"], "slot_tilts": [n for n in names if n.startswith("mount.")]}
        for g, members in groups.items():
            e = [abs(c["errors"][n]["error"]) for c in chars for n in members]
            z = [abs(c["errors"][n]["z"]) for c in chars for n in members if c["errors"][n]["z"] is not None]
            out["characterisation"][g] = {"n": len(e), "max_abs_error_deg": max(e), "rms_error_deg":
                                          float(np.sqrt(np.mean(np.square(e)))), "max_abs_z": max(z, default=None)}
        out["characterisation"]["cpu_s"] = [round(c["cpu_s"], 1) for c in chars]
        out["characterisation"]["residual_rms_deg"] = [c["model"]["residual_rms_deg"] for c in chars]
    return out


def _stats(v: list[float]) -> dict | None:
    if not v:
        return None
    return {"n": len(v), "median": float(np.median(v)), "p95": float(np.percentile(v, 95)), "max": float(np.max(v))}


def table(summary: dict) -> str:
    """The docs' markdown table."""
    lines = ["| column | units | passed | good units rejected | out-of-spec units rejected | "
             "case-frame level roll/pitch median | p95 | max |", "|---|---|---|---|---|---|---|---|"]
    for col, c in summary["columns"].items():
        s = c["case_level_roll_pitch_deg"]
        errs = " | ".join(f"{s[k]:.4f}°" for k in ("median", "p95", "max")) if s else "— | — | —"  # none passed
        lines.append(f"| {col} | {c['units']} | {c['passed']} | {c['good_units_rejected']} | "
                     f"{c['out_of_spec_rejected']} | {errs} |")
    return "\n".join(lines)


def progress_to_stderr(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)
