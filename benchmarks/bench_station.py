"""Station benchmark: calibration accuracy against the simulator's truth over many units and seeds, and the
standard recipe's cycle time with its breakdown.

    .venv/bin/python -m benchmarks.bench_station accuracy --plates 13 --speed 10     # 104 units
    nice -n 10 .venv/bin/python -m benchmarks.bench_station accuracy --plates 5 --fixture-seeds 3 --speed 4 \
        --results /tmp/case.jsonl
        # each of 3 realistic fixtures characterised, then 5 plates on each (120 units) in the case frame with
        # the characterised model, with the true one, and in the fixture frame (no model), side by side;
        # errors in the case frame (benchmarks/bench_case.py); resumes from --results
    .venv/bin/python -m benchmarks.bench_station cycle --speed 2                      # one plate of 8
    .venv/bin/python -m benchmarks.bench_station cycle --speed 2 --optimise off       # the steps as written

Noise floors: the error a perfect estimator would still make from the sensor noise alone, for N = 1000
samples at 500 Hz (bandwidth 250 Hz) per capture."""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from benchmarks import bench_case
from station.recipes.compiler import compile_recipe
from station.recipes.predict import predict
from tests.station.plate import STANDARD, run_sim_plate

ACCEL_SIGMA = 300e-6 * math.sqrt(250)  # g per sample
GYRO_SIGMA = 0.01 * math.sqrt(250)  # deg/s per sample
N = 1000
FLOORS = {
    "accel_bias_mg": 1e3 * ACCEL_SIGMA / math.sqrt(N) / math.sqrt(2),  # mean of two faces' means
    "accel_scale_ppm": 1e6 * ACCEL_SIGMA / math.sqrt(N) / math.sqrt(2),
    "residual_tilt_deg": math.degrees(ACCEL_SIGMA / math.sqrt(N)),  # one face mean's direction
    "gyro_bias_dps": GYRO_SIGMA / math.sqrt(N),
    "gyro_scale_ppm": 1e6 * (0.01 * math.sqrt(6) + GYRO_SIGMA / math.sqrt(N) * 6) / 360,  # ~6 s turn
    "level_roll_pitch_deg": math.degrees(ACCEL_SIGMA / math.sqrt(N)),
}


def unit_errors(unit, truth: dict, slot) -> dict:
    cal = unit.nvm.cal
    k_est = cal.accel_matrix @ np.diag(1 / cal.accel_scale)
    k_true = np.array(truth["ideal_accel_matrix"])
    col_scale = np.linalg.norm(k_est, axis=0) / np.linalg.norm(k_true, axis=0)  # per raw axis
    rot = Rotation.from_matrix(_polar(k_est @ np.linalg.inv(k_true)))
    level = [m.value for m in slot.measurements if m.name in ("verify.level.roll_err", "verify.level.pitch_err")]
    norms = [m.value for m in slot.measurements if m.name.endswith(".norm_err")]
    return {
        "accel_bias_mg": np.abs(1e3 * (cal.accel_bias - truth["accel_bias"])).tolist(),
        "accel_scale_ppm": np.abs(1e6 * (col_scale - 1)).tolist(),
        "residual_tilt_deg": [float(np.degrees(rot.magnitude()))],
        "gyro_bias_dps": np.abs(cal.gyro_bias - truth["gyro_bias"]).tolist(),
        "gyro_scale_ppm": np.abs(1e6 * (cal.gyro_scale / truth["gyro_effective_scale"] - 1)).tolist(),
        "level_roll_pitch_deg": [abs(v) for v in level],
        "max_norm_err_mg": [max(abs(v) for v in norms)] if norms else [],
        "agree_max_z": [max(abs(m.value) for m in slot.measurements if m.name.startswith("agree."))],
    }


def _polar(m: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(m)
    return u @ vt


async def accuracy(plates: int, speed: float, optimise: bool = True) -> dict:
    errs: dict[str, list[float]] = {}
    outcomes: list[str] = []
    failures: list[str] = []
    for seed in range(1, plates + 1):
        with tempfile.TemporaryDirectory() as tmp:
            # against the ideal fixture's truth, as before fixture models (the case frame: case_accuracy)
            result, bay = await run_sim_plate(Path(tmp), units=8, speed=speed, seed=100 + seed,
                                              recipe=recipe_with(optimise, Path(tmp)), ideal_fixture=True)
        for slot, unit in zip(result.report.slots, bay.units, strict=True):
            outcomes.append(str(slot.outcome))
            if slot.outcome != "PASS":
                failures.append(f"seed {100 + seed} {slot.name}: {slot.failure_code}: {slot.failure_message}")
                continue
            for k, v in unit_errors(unit, bay.truth(unit.serial), slot).items():
                errs.setdefault(k, []).extend(v)
    table = {k: {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)), "max": float(np.max(v)),
                 "noise_floor": FLOORS.get(k)} for k, v in errs.items()}
    return {"optimise": optimise, "units": len(outcomes), "passed": outcomes.count("PASS"), "failures": failures,
            "errors": table}


def recipe_with(optimise: bool, tmp: Path) -> Path:
    """The standard recipe, or a copy of it with the motion optimiser switched off (the same code path)."""
    if optimise:
        return STANDARD
    text = STANDARD.read_text(encoding="utf-8")
    if re.search(r"^optimise = true", text, re.M):
        text = re.sub(r"^optimise = true", "optimise = false", text, count=1, flags=re.M)
    else:
        text = text.replace("[motion]\n", "[motion]\noptimise = false\n", 1)
    path = tmp / "standard-unoptimised.toml"
    path.write_text(text, encoding="utf-8")
    return path


async def cycle(speed: float, optimise: bool = True) -> dict:
    times: list[tuple[int, str, str, float]] = []

    def recorder(bus):
        sub = bus.subscribe("bench", maxsize=0)

        async def go():
            async for d in sub:
                if d.kind == "event_page" and d.descriptor == "steps":
                    times.append((d.data["index"][0], d.data["kind"][0], d.data["phase"][0], d.time[0]))
        return asyncio.create_task(go())

    wall = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        recipe = recipe_with(optimise, Path(tmp))
        plan = compile_recipe(recipe)[0]
        # the cycle alone: no characterisation of a fresh fixture before it
        result, _ = await run_sim_plate(Path(tmp), units=8, speed=speed, seed=7, observers=[recorder], recipe=recipe,
                                        ideal_fixture=True)
    wall = time.monotonic() - wall
    begins = {i: t for i, _, p, t in times if p == "begin"}
    kinds = {i: k for i, k, _, _ in times}
    buckets = {"captures": 0.0, "motion": 0.0, "settling": 0.0, "other": 0.0}
    other: dict[str, float] = {}
    for i, _, p, t in times:
        if p != "end":
            continue
        d = t - begins[i]
        k = kinds[i]
        if k in ("Calibrate", "VerifyPose"):
            capture = 2.0
            buckets["captures"] += min(d, capture)
            buckets["other"] += max(0.0, d - capture)  # command and result round trips beyond the capture
            other[k] = other.get(k, 0.0) + max(0.0, d - capture)
        elif k in ("Move", "Turn"):
            buckets["motion"] += d
        elif k == "Settle":
            buckets["settling"] += d
        else:
            buckets["other"] += d
            other[k] = other.get(k, 0.0) + d
    total = result.report.sim_seconds
    other["before first step"] = min(begins.values())
    other["after last step"] = total - max(t for *_, t in times)
    buckets["other"] += total - sum(buckets.values())  # prepare, cleanup, gaps between steps
    pred = predict(plan)
    return {"speed": speed, "units": 8, "optimise": optimise, "plan_steps": len(plan.steps),
            "outcomes": [str(s.outcome) for s in result.report.slots],
            "cycle_s": round(total, 2), "wall_s": round(wall, 2),
            "breakdown_s": {k: round(v, 2) for k, v in buckets.items()},
            "other_share": round(buckets["other"] / total, 4), "other_s": {k: round(v, 2) for k, v in other.items()},
            "failures": [s.failure_message for s in result.report.slots if s.failure_message],
            "predicted_s": round(pred.total, 2), "predicted_breakdown_s": {
                "captures": round(pred.captures, 2), "motion": round(pred.motion, 2),
                "settling": round(pred.settling, 2), "overhead": round(pred.overhead, 2)},
            "lower_bound_s": round(pred.lower_bound, 2), "least_motion_s": round(pred.least_motion, 2)}


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("what", choices=("accuracy", "cycle"))
    p.add_argument("--fixture-seeds", type=int, default=0,
                   help="accuracy: on this many realistic fixtures, in the case frame, with and without the model")
    p.add_argument("--plates", type=int, default=13)
    p.add_argument("--speed", type=float, default=10)
    p.add_argument("--optimise", choices=("on", "off"), default="on", help="the recipe's [motion] optimise")
    p.add_argument("--results", type=Path, default=None, metavar="FILE",
                   help="--fixture-seeds: JSON lines of every finished plate, resumed from if it exists")
    p.add_argument("--columns", default=",".join(bench_case.COLUMNS),
                   help="--fixture-seeds: which of characterised,truth,fixture to run")
    a = p.parse_args()
    opt = a.optimise == "on"
    if a.what == "accuracy" and a.fixture_seeds:
        cpu, wall = time.process_time(), time.monotonic()
        try:
            out = asyncio.run(bench_case.case_accuracy(a.plates, a.fixture_seeds, a.speed, a.results,
                                                       tuple(c for c in a.columns.split(",") if c),
                                                       progress=bench_case.progress_to_stderr))
        except ValueError as exc:
            p.error(str(exc))
        out["this_command"] = {"cpu_s": time.process_time() - cpu, "wall_s": time.monotonic() - wall}
        print(bench_case.table(out), file=sys.stderr)
    else:
        out = asyncio.run(accuracy(a.plates, a.speed, opt) if a.what == "accuracy" else cycle(a.speed, opt))
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
