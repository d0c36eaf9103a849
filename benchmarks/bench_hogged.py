"""`station run --sim 8` under a hogged host: wall time, CPU and effective speed of a plate at each --speed
with N busy-loop processes on the cores, and its cycle against a low-speed reference run of the same seed
(`--speed` must never change a result: outcomes the same, cycle within 3 %).

    .venv/bin/python -m benchmarks.bench_hogged                            # speeds 10, 20; 2 hogs; ref speed 3
    .venv/bin/python -m benchmarks.bench_hogged --hogs 0 --speeds 20 --no-ref   # the quiet figure only
    .venv/bin/python -m benchmarks.bench_hogged --tree /tmp/before ...          # another tree's station

The fixture is characterised once (`station fixture characterise --sim 8`, its own data dir) and each run gets
a copy of that data dir, so no run characterises and no serial runs out of attempts. The reference run is
made without hogs. Each run is the real command in its own process: wall time, CPU (user + system of it and
its reaped children: the analysis worker), and the main thread's time on a core and waiting for one
(/proc/PID/schedstat, sampled), which on a shared machine tells the host's load from the run's own waits
(wall - on-core - runqueue: the main thread asleep). The hogs are killed in a finally; every station process
is killed when the whole bench passes --time-limit. Prints JSON (and writes it with --out).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "nt-ars-standard.toml"
TREE = ROOT  # the source tree whose station runs (--tree: another checkout, e.g. the tree before a change)


def schedstat(pid: int) -> tuple[float, float] | None:
    """The main thread's seconds on a core and waiting on a run queue, or None once it is gone."""
    try:
        with open(f"/proc/{pid}/schedstat") as f:
            on, wait, _ = f.read().split()
    except (FileNotFoundError, ProcessLookupError, ValueError):
        return None
    return int(on) / 1e9, int(wait) / 1e9


def run_station(args: list[str], deadline: float) -> dict:
    """Run `station ARGS`; its figures. Killed (with its process group) at `deadline` (time.monotonic())."""
    load0 = os.getloadavg()[0]
    t0 = time.monotonic()
    env = {**os.environ, "PYTHONPATH": str(TREE)}
    proc = subprocess.Popen([sys.executable, "-m", "station.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, start_new_session=True, cwd=TREE, env=env)
    sched = (0.0, 0.0)
    out = err = b""
    try:
        while True:
            try:
                out, err = proc.communicate(timeout=0.2)
                break
            except subprocess.TimeoutExpired:
                sched = schedstat(proc.pid) or sched
                if time.monotonic() > deadline:
                    raise
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        return {"error": "time limit", "wall_s": round(time.monotonic() - t0, 2)}
    wall = time.monotonic() - t0
    fig = {"wall_s": round(wall, 2), "load_1min_start": load0, "load_1min_end": os.getloadavg()[0],
           "main_on_core_s": round(sched[0], 2), "main_runqueue_s": round(sched[1], 2),
           "main_asleep_s": round(max(0.0, wall - sched[0] - sched[1]), 2), "exit": proc.returncode}
    lines = err.decode(errors="replace").strip().splitlines()
    fig["characterised"] = any("characterising" in line for line in lines)
    try:
        res = json.loads(out)
    except ValueError:
        fig["error"] = lines[-1] if lines else f"exit {proc.returncode}"
        return fig
    if "cycle_time_s" not in res:  # not a plate (the characterisation)
        return fig
    fig.update(cycle_time_s=res["cycle_time_s"], engine_wall_s=res["wall_time_s"],
               effective_speed=round(res["cycle_time_s"] / max(res["wall_time_s"], 1e-9), 2),
               outcomes=[u["outcome"] for u in res["units"]],
               failures=[u["failure_code"] for u in res["units"] if u["failure_code"]])
    return fig


def with_cpu(fn, *a) -> dict:
    """fn(*a) with the CPU seconds of the children it reaped meanwhile (the station and its worker)."""
    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    fig = fn(*a)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    fig["cpu_user_s"] = round(after.ru_utime - before.ru_utime, 2)
    fig["cpu_sys_s"] = round(after.ru_stime - before.ru_stime, 2)
    return fig


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--units", type=int, default=8)
    ap.add_argument("--speeds", default="10,20")
    ap.add_argument("--hogs", type=int, default=2, help="busy-loop processes beside each measured run")
    ap.add_argument("--seed", type=int, default=9127)
    ap.add_argument("--ref-speed", type=float, default=3.0, help="the reference run's speed (1: ~90 s of wall)")
    ap.add_argument("--no-ref", action="store_true", help="no reference run")
    ap.add_argument("--time-limit", type=float, default=1200.0, help="wall seconds for the whole bench")
    ap.add_argument("--tree", type=Path, default=ROOT, help="run the station of this source tree (default: this one)")
    ap.add_argument("--out", type=Path)
    a = ap.parse_args(argv)
    global TREE
    TREE = a.tree.resolve()
    if not 0 <= a.hogs <= 8:
        ap.error("--hogs takes 0 to 8")
    deadline = time.monotonic() + a.time_limit
    work = Path(tempfile.mkdtemp(prefix="bench-hogged-"))
    report: dict = {"tree": str(TREE), "units": a.units, "seed": a.seed, "hogs": a.hogs, "cores": os.cpu_count(),
                    "runs": []}
    hogs: list[subprocess.Popen] = []
    try:
        prep = work / "prep"
        report["characterise"] = with_cpu(run_station, ["fixture", "characterise", "--sim", str(a.units),
                                                        "--seed", str(a.seed), "--speed", "20", "--json",
                                                        "--data-dir", str(prep)], deadline)

        def plate(speed: float, name: str) -> dict:
            d = work / name
            shutil.copytree(prep, d)
            fig = with_cpu(run_station, ["run", "--recipe", str(RECIPE), "--sim", str(a.units), "--speed",
                                         f"{speed:g}", "--seed", str(a.seed), "--json", "--data-dir", str(d)],
                           deadline)
            shutil.rmtree(d, ignore_errors=True)
            return {"speed": speed, **fig}

        if not a.no_ref:
            report["reference"] = plate(a.ref_speed, "ref")
        hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(a.hogs)]
        for speed in (float(s) for s in a.speeds.split(",")):
            run = plate(speed, f"s{speed:g}")
            run["hogs"] = a.hogs
            ref = report.get("reference", {}).get("cycle_time_s")
            if ref and "cycle_time_s" in run:
                run["cycle_vs_reference"] = round(run["cycle_time_s"] / ref - 1.0, 4)
                run["same_outcomes"] = run["outcomes"] == report["reference"].get("outcomes")
            report["runs"].append(run)
    finally:
        for h in hogs:
            h.kill()
        for h in hogs:
            h.wait(timeout=10)
        shutil.rmtree(work, ignore_errors=True)
    text = json.dumps(report, indent=1)
    print(text)
    if a.out:
        a.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
