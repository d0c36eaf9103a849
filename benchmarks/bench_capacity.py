"""Capacity of one station machine: CPU per unit streaming at 500 Hz, how many units it drives in real time
without a dropped sample, and units per hour for one bay.

Each bay's simulator is its own process (`station-sim --units 8 --speed S --modbus-port 0 --ideal-fixture`,
each bay given that fixture's exact model) and one `station serve` process drives all of them as hardware-style
bays (`gimbal = "tcp://..."`, `units = [ptys]`), so the station process's CPU is what a station with real
hardware would spend; the simulators' CPU is reported apart. The standard recipe runs on every plate at once,
fed from the service's CSV queue; the records (local SQLite) and the MCAP link channels give dropped samples,
link errors and outcomes.

    .venv/bin/python -m benchmarks.bench_capacity --bays 1 --speed 5 --no-wait     # smoke test
    .venv/bin/python -m benchmarks.bench_capacity --bays 1,2,4,6 --speed 1          # the figures

A run waits before each measurement until the 1-minute load average is below --load-below (checking every
minute, --max-wait-min in all), records the load at its start and end, and merges its results into
benchmarks/results/bench_capacity.json (keyed by bays and speed).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "nt-ars-standard.toml"
RESULTS = ROOT / "benchmarks" / "results" / "bench_capacity.json"
TICK = os.sysconf("SC_CLK_TCK")
UNITS_PER_BAY = 8
STEADY_MARGIN_S = 10.0  # simulated seconds left out at each end of a cycle: connect/identify and the analysis


# ---- measuring -----------------------------------------------------------------------------------------
def proc_cpu(pid: int) -> float | None:
    """CPU seconds (user + system, all threads, reaped children) of a live process."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except (FileNotFoundError, ProcessLookupError):
        return None
    # fields[0] is the state (field 3): utime, stime, cutime, cstime are fields 14..17
    return sum(int(x) for x in fields[11:15]) / TICK


def machine_busy() -> tuple[float, float]:
    """(busy, total) CPU seconds of the whole machine since boot, all cores."""
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:]]
    idle = v[3] + v[4]
    return (sum(v[:8]) - idle) / TICK, sum(v[:8]) / TICK


def load1() -> float:
    return round(os.getloadavg()[0], 2)


class Sampler:
    """CPU of the station and simulator processes and of the whole machine, once per `period`."""

    def __init__(self, station: int, sims: list[int], period: float = 1.0) -> None:
        self.station, self.sims, self.period = station, sims, period
        self.rows: list[dict] = []
        self._next = 0.0

    def poll(self, force: bool = False) -> None:
        now = time.time()
        if not force and now < self._next:
            return
        self._next = now + self.period
        busy, total = machine_busy()
        sims = [proc_cpu(p) for p in self.sims]
        self.rows.append({"t": now, "station": proc_cpu(self.station), "sims": sum(s or 0.0 for s in sims),
                          "machine_busy": busy, "machine_total": total, "load1": load1()})

    def window(self, t0: float, t1: float) -> dict | None:
        rows = [r for r in self.rows if t0 <= r["t"] <= t1 and r["station"] is not None]
        if len(rows) < 2:
            return None
        a, b = rows[0], rows[-1]
        wall = b["t"] - a["t"]
        cores = (b["machine_total"] - a["machine_total"]) / wall  # machine CPU seconds per wall second
        st, sim = b["station"] - a["station"], b["sims"] - a["sims"]
        busy = b["machine_busy"] - a["machine_busy"]
        return {"wall_s": round(wall, 2), "station_cpu_s": round(st, 2), "sim_cpu_s": round(sim, 2),
                "station_cpu_pct": round(100 * st / wall, 1), "sim_cpu_pct": round(100 * sim / wall, 1),
                # % of one core; the machine has `cores` of them
                "machine_busy_pct": round(100 * busy / wall, 1), "machine_cores": round(cores, 2),
                "others_cpu_pct": round(100 * (busy - st - sim) / wall, 1),
                "load1_max": max(r["load1"] for r in rows)}


def wait_quiet(below: float, budget: dict, log) -> dict:
    """Wait (checking once a minute) until the 1-minute load is below `below`, out of a shared budget."""
    waited = 0.0
    while load1() >= below and budget["left_s"] > 0:
        log(f"load {os.getloadavg()[:3]} >= {below}: waiting a minute ({budget['left_s'] / 60:.0f} min left)")
        t = time.monotonic()
        time.sleep(min(60.0, budget["left_s"]))
        dt = time.monotonic() - t
        waited += dt
        budget["left_s"] -= dt
    la = os.getloadavg()
    return {"quiet": la[0] < below, "waited_s": round(waited), "load_at_start": [round(x, 2) for x in la]}


# ---- processes -----------------------------------------------------------------------------------------
class Procs:
    """Every process the benchmark starts, each in its own session so its whole group can be killed."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.procs: dict[str, subprocess.Popen] = {}

    def spawn(self, name: str, args: list[str], stdout=None) -> subprocess.Popen:
        log = open(self.tmp / f"{name}.log", "ab")  # noqa: SIM115 - kept open for the child's life
        p = subprocess.Popen([sys.executable, "-m", *args], cwd=ROOT, stdout=stdout or log, stderr=log,
                             start_new_session=True)
        self.procs[name] = p
        return p

    def log(self, name: str) -> str:
        path = self.tmp / f"{name}.log"
        return path.read_text(errors="replace")[-3000:] if path.exists() else ""

    def stop(self, name: str, timeout: float = 30.0) -> None:
        p = self.procs[name]
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGTERM)
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout)
        self._kill(p)

    def _kill(self, p: subprocess.Popen) -> None:
        # the group too: nothing the child started may outlive the benchmark
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(p.pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(10)
        if p.stdout is not None:
            p.stdout.close()

    def close(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGTERM)
        deadline = time.monotonic() + 20
        for p in self.procs.values():
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(max(0.1, deadline - time.monotonic()))
            self._kill(p)


def start_sim(procs: Procs, i: int, speed: float) -> dict:
    p = procs.spawn(f"sim-{i + 1}", ["fixtures.cli", "--units", str(UNITS_PER_BAY), "--speed", str(speed),
                                     "--modbus-port", "0", "--seed", str(i + 1), "--ideal-fixture"],
                    stdout=subprocess.PIPE)
    line = p.stdout.readline()  # the endpoints, one JSON line, once the bay is up
    if not line:
        raise RuntimeError(f"sim-{i + 1} did not start:\n{procs.log(f'sim-{i + 1}')}")
    return json.loads(line)


def give_fixture_models(data_dir: Path, bays: list[dict]) -> None:
    """A hardware bay calibrates only with a stored fixture model (docs/operations.md). The simulators run the
    ideal fixture (capacity is about streaming, not the fixture), so each bay gets that fixture's exact model,
    as a characterisation would have stored it; the bays' fixture check is off (no reference unit here)."""
    from db.store import RecordStore

    data_dir.mkdir(parents=True, exist_ok=True)
    model = {"level_x_deg": 0.0, "level_y_deg": 0.0, "outer_offset_deg": 0.0, "inner_offset_deg": 0.0,
             "nonorth_deg": 0.0, "mounts_deg": {str(s): [0.0, 0.0, 0.0] for s in range(UNITS_PER_BAY)}}
    with RecordStore(f"sqlite:///{data_dir / 'records.sqlite'}") as store:
        for ep in bays:
            store.add_fixture_model(ep["fixture_id"], model, "bench_capacity")


def station_toml(tmp: Path, bays: list[dict], speed: float, queue: Path) -> Path:
    lines = ["[station]", 'name = "capacity"', f'data_dir = "{tmp / "data"}"', f'recipe = "{RECIPE}"',
             f"speed = {speed}", "shutdown_grace_s = 30", "[queue]", f'file = "{queue}"']
    for i, ep in enumerate(bays):
        m = ep["modbus"]
        ports = ", ".join(f'"{u["port"]}"' for u in ep["units"])
        lines += ["[[bay]]", f'name = "bay-{i + 1}"', f'gimbal = "tcp://{m["host"]}:{m["port"]}"',
                  f"units = [{ports}]", f"plate_size = {UNITS_PER_BAY}", f'fixture_id = "{ep["fixture_id"]}"',
                  "fixture_check = false"]
    path = tmp / "station.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


# ---- one measurement -----------------------------------------------------------------------------------
def spy(pid: int, out: Path, seconds: float) -> subprocess.Popen | None:
    """py-spy (if installed in the venv) recording `pid` for `seconds` into `out`, raw format."""
    exe = Path(sys.executable).with_name("py-spy")
    if not exe.exists():
        return None
    # --gil: only samples holding the GIL, i.e. Python actually running (not threads asleep in a queue or epoll)
    return subprocess.Popen([str(exe), "record", "--pid", str(pid), "--duration", str(int(seconds)), "--rate", "200",
                             "--gil", "--format", "raw", "--output", str(out), "--nonblocking"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def run_capacity(n_bays: int, speed: float, log, profile: Path | None = None) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="bench-capacity-"))
    procs = Procs(tmp)
    try:
        eps = [start_sim(procs, i, speed) for i in range(n_bays)]
        serials = [u["serial"] for ep in eps for u in ep["units"]]
        queue = tmp / "queue.csv"
        queue.write_text("serial\n" + "\n".join(serials) + "\n")
        done = queue.with_name(queue.name + ".done.csv")
        cfg = station_toml(tmp, eps, speed, queue)
        give_fixture_models(tmp / "data", eps)
        sims = [procs.procs[f"sim-{i + 1}"].pid for i in range(n_bays)]
        idle = Sampler(-1, sims)
        idle.poll(force=True)
        time.sleep(3.0)
        idle.poll(force=True)
        sim_idle = idle.rows[-1]["sims"] - idle.rows[0]["sims"]
        sim_idle_pct = 100 * sim_idle / (idle.rows[-1]["t"] - idle.rows[0]["t"])

        t_spawn = time.time()
        st = procs.spawn("station", ["station.cli", "serve", "--config", str(cfg)])
        sampler = Sampler(st.pid, sims)
        spies = []
        if profile is not None:  # the steady part of the cycle: from 20 s in, for 40 s of simulated time
            profile.mkdir(parents=True, exist_ok=True)
            time.sleep(20 / speed)
            spies = [p for p in (spy(st.pid, profile / "station.txt", 40 / speed),
                                 spy(sims[0], profile / "sim.txt", 40 / speed)) if p is not None]
        t_serving = None
        timeout = 3 * 95 / speed + 120
        while True:
            sampler.poll()
            if t_serving is None and "serving" in procs.log("station"):
                t_serving = time.time()
            n_done = len(done.read_text().splitlines()) if done.exists() else 0
            if n_done >= len(serials):
                break
            for name, p in procs.procs.items():
                if p.poll() is not None:
                    raise RuntimeError(f"{name} exited with {p.returncode}:\n{procs.log(name)}")
            if time.time() - t_spawn > timeout:
                raise RuntimeError(f"timed out after {timeout:.0f} s with {n_done}/{len(serials)} units done:\n"
                                   f"{procs.log('station')}")
            time.sleep(0.05)
        t_done = time.time()
        for p in spies:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(30)
        done_mtime = done.stat().st_mtime
        sampler.poll(force=True)
        time.sleep(3.0)  # the station idle, the simulators no longer streaming: both baselines
        sampler.poll(force=True)
        t_idle_end = time.time()
        procs.stop("station")
        for i in range(n_bays):
            procs.stop(f"sim-{i + 1}")

        recs = read_records(tmp / "data" / "records.sqlite")
        link = read_links(recs)
        start, end = min(r["started"] for r in recs), max(r["ended"] for r in recs)
        steady = sampler.window(start + STEADY_MARGIN_S / speed, end - STEADY_MARGIN_S / speed)
        whole = sampler.window(t_spawn, t_done)
        after = sampler.window(t_done, t_idle_end)
        units = len(serials)
        plates = {}
        for r in recs:
            b = plates.setdefault(r["bay"], {"started": r["started"], "ended": r["ended"]})
            b["started"], b["ended"] = min(b["started"], r["started"]), max(b["ended"], r["ended"])
        cycles = [p["ended"] - p["started"] for p in plates.values()]
        outcomes: dict[str, int] = {}
        for r in recs:
            outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
        out = {
            "bays": n_bays, "units": units, "speed": speed, "records": len(recs),
            "outcomes": outcomes,
            "failure_codes": sorted({f"{r['serial']}: {r['failure_code']}" for r in recs if r["failure_code"]}),
            "dropped_samples": sum(v["gaps"] for v in link.values()),
            "expected_samples": sum(v["expected"] for v in link.values()),
            "units_with_loss": sum(1 for r in recs if (r["sample_loss"] or 0) > 0),
            "max_sample_loss": max((r["sample_loss"] or 0.0) for r in recs),
            "crc_errors": sum(v["crc_errors"] for v in link.values()),
            # units the engine gave up on for their link (timeouts, lost link): not counted as gaps
            "link_failures": sum(1 for r in recs if (r["failure_code"] or "").startswith("LINK")),
            "units_with_frame_errors": sum(1 for r in recs if (r["frame_error_rate"] or 0) > 0),
            "units_missing_link_channel": units - len(link),
            "cycle_wall_s": {"min": round(min(cycles), 2), "max": round(max(cycles), 2),
                             "mean": round(sum(cycles) / len(cycles), 2)},
            # service overheads around a plate: its first start, and storing the records afterwards
            "service_start_to_plate_s": round(start - t_serving, 2) if t_serving else None,
            "plate_end_to_stored_s": round(done_mtime - end, 2),
            "cpu_steady": steady, "cpu_whole_run": whole, "cpu_after_idle": after,
            "sim_idle_cpu_pct_before": round(sim_idle_pct, 1),
        }
        if steady:
            out["station_ms_per_unit_s"] = round(1000 * steady["station_cpu_s"] / units / steady["wall_s"], 2)
            out["sim_ms_per_unit_s"] = round(1000 * steady["sim_cpu_s"] / units / steady["wall_s"], 2)
            # per simulated second (bench_sim's figure): at speed 1 the same
            out["station_ms_per_unit_sim_s"] = round(out["station_ms_per_unit_s"] / speed, 2)
            out["sim_ms_per_unit_sim_s"] = round(out["sim_ms_per_unit_s"] / speed, 2)
            if after:
                # what streaming adds over the idle processes (the simulators keep their gimbals and clocks)
                st_idle = after["station_cpu_s"] / after["wall_s"]
                sim_idle_rate = after["sim_cpu_s"] / after["wall_s"]
                out["station_ms_per_unit_s_over_idle"] = round(
                    1000 * (steady["station_cpu_s"] / steady["wall_s"] - st_idle) / units, 2)
                out["sim_ms_per_unit_s_over_idle"] = round(
                    1000 * (steady["sim_cpu_s"] / steady["wall_s"] - sim_idle_rate) / units, 2)
        shutil.rmtree(tmp, ignore_errors=True)
        return out
    except Exception:
        log(f"kept the logs in {tmp}")
        raise
    finally:
        procs.close()


def read_records(db: Path) -> list[dict]:
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        rows = con.execute(
            "SELECT r.run_id, r.serial, r.bay, r.outcome, r.failure_code, r.started_at, r.ended_at, r.mcap_path,"
            " (SELECT value FROM measurements m WHERE m.run_id = r.run_id AND m.name = 'link.sample_loss'),"
            " (SELECT value FROM measurements m WHERE m.run_id = r.run_id AND m.name = 'link.frame_error_rate')"
            " FROM runs r").fetchall()
    finally:
        con.close()
    return [{"run_id": r[0], "serial": r[1], "bay": r[2], "outcome": r[3], "failure_code": r[4],
             "started": _ts(r[5]), "ended": _ts(r[6]), "mcap": r[7], "sample_loss": r[8],
             "frame_error_rate": r[9]} for r in rows]


def _ts(v) -> float:
    from datetime import UTC, datetime

    d = datetime.fromisoformat(str(v))
    return (d if d.tzinfo else d.replace(tzinfo=UTC)).timestamp()


def read_links(recs: list[dict]) -> dict[str, dict]:
    """Each unit's last link summary from its plate's MCAP (`/unit/<serial>/link`): gaps, expected, CRC errors."""
    from mcap.reader import make_reader

    out: dict[str, dict] = {}
    for path in sorted({r["mcap"] for r in recs if r["mcap"]}):
        with open(path, "rb") as f:
            for _, ch, msg in make_reader(f).iter_messages():
                if ch.topic.startswith("/unit/") and ch.topic.endswith("/link"):
                    d = json.loads(msg.data)
                    out[ch.topic.split("/")[2]] = {k: int(d.get(k) or 0) for k in ("gaps", "expected", "crc_errors")}
    return out


def predicted() -> dict:
    cmd = [sys.executable, "-m", "station.cli", "recipe", "check", str(RECIPE), "--json"]
    p = json.loads(subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=True).stdout)["prediction"]
    return {"command": f"station recipe check {RECIPE.relative_to(ROOT)} --json",
            "total_s": round(p["total_s"], 2), "lower_bound_s": round(p["lower_bound_s"], 2),
            "units_per_hour": round(UNITS_PER_BAY * 3600 / p["total_s"], 1)}


# ---- report --------------------------------------------------------------------------------------------
def table(results: dict) -> str:
    hdr = (f"{'run':<12}{'units':>6}{'dropped':>9}{'crc':>5}{'link fail':>10}{'outcomes':>22}"
           f"{'station%':>10}{'sim%':>7}"
           f"{'st ms/u/s':>10}{'sim ms/u/s':>11}{'cycle s':>9}{'load start→end':>18}")
    lines = [hdr, "-" * len(hdr)]
    for key, r in sorted(results["runs"].items(), key=lambda kv: (kv[1]["speed"], kv[1]["bays"])):
        s = r.get("cpu_steady") or {}
        oc = ",".join(f"{k}:{v}" for k, v in sorted(r["outcomes"].items()))
        la = f"{r['load']['load_at_start'][0]:.2f}→{r['load']['load_at_end'][0]:.2f}"
        lines.append(f"{key:<12}{r['units']:>6}{r['dropped_samples']:>9}{r['crc_errors']:>5}"
                     f"{r.get('link_failures', '?'):>10}{oc:>22}"
                     f"{s.get('station_cpu_pct', float('nan')):>10}{s.get('sim_cpu_pct', float('nan')):>7}"
                     f"{r.get('station_ms_per_unit_s', float('nan')):>10}{r.get('sim_ms_per_unit_s', float('nan')):>11}"
                     f"{r['cycle_wall_s']['mean']:>9}{la:>18}")
    uph = results.get("units_per_hour")
    if uph:
        lines.append(f"units/hour, one bay of 8: measured {uph['measured']} ({uph['cycle_s']} s cycle + "
                     f"{uph['changeover_s']} s changeover), predicted {results['predicted']['units_per_hour']} "
                     f"({results['predicted']['total_s']} s)")
    return "\n".join(lines)


def units_per_hour(results: dict) -> dict | None:
    # one bay alone at real time, else the smallest real-time run (its bays run in parallel, each a plate)
    runs = [r for r in results["runs"].values() if r["speed"] == 1.0]
    if not runs:
        return None
    r = min(runs, key=lambda r: r["bays"])
    cycle = r["cycle_wall_s"]["mean"]
    # loading is immediate in the simulator (no operator): the changeover is the service's own, storing the
    # records of one plate and starting the next (the feed loop looks for idle bays every 0.2 s)
    change = round((r["plate_end_to_stored_s"] or 0.0) + (r["service_start_to_plate_s"] or 0.0), 2)
    return {"from_run": f"{r['bays']}x8@{r['speed']:g}", "cycle_s": cycle, "changeover_s": change,
            "measured": round(UNITS_PER_BAY * 3600 / (cycle + change), 1),
            "note": "loading a plate takes no time in the simulator; a real operator's swap adds to changeover_s"}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bays", default="1,2,4,6", help="comma-separated bay counts, 8 units each, run in order")
    p.add_argument("--speed", type=float, default=1.0, help="simulated seconds per wall second (1 = real time)")
    p.add_argument("--load-below", type=float, default=2.5, help="measure only when the 1-min load is below this")
    p.add_argument("--max-wait-min", type=float, default=40.0, help="total minutes to wait for a quiet machine")
    p.add_argument("--no-wait", action="store_true", help="do not wait for a quiet machine (smoke tests)")
    p.add_argument("--keep-going", action="store_true", help="run larger bay counts even after a dropped sample")
    p.add_argument("--out", type=Path, default=RESULTS)
    p.add_argument("--table", action="store_true", help="only print the table of the results file")
    p.add_argument("--profile", type=Path, help="py-spy the station and the first simulator over 40 s of the "
                   "cycle into this directory (benchmarks/profile_top.py summarises; adds CPU to both)")
    a = p.parse_args()
    if a.table:
        print(table(json.loads(a.out.read_text())))
        return

    def log(msg: str) -> None:
        print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)

    results = json.loads(a.out.read_text()) if a.out.exists() else {}
    results.setdefault("runs", {})
    results["machine"] = {"cpus": os.cpu_count(), "python": sys.version.split()[0]}
    results["predicted"] = predicted()
    budget = {"left_s": 0.0 if a.no_wait else 60 * a.max_wait_min}
    for n in [int(x) for x in a.bays.split(",")]:
        load = wait_quiet(a.load_below, budget, log) if not a.no_wait else {
            "quiet": None, "waited_s": 0, "load_at_start": [round(x, 2) for x in os.getloadavg()]}
        log(f"{n} bays x {UNITS_PER_BAY} units at speed {a.speed:g}, load {load['load_at_start']}")
        t = time.time()
        r = run_capacity(n, a.speed, log, a.profile)
        load["load_at_end"] = [round(x, 2) for x in os.getloadavg()]
        r["load"], r["measured_at"] = load, time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(t))
        r["command"] = " ".join(["python -m benchmarks.bench_capacity", *sys.argv[1:]])
        results["runs"][f"{n}x8@{a.speed:g}"] = r
        results["units_per_hour"] = units_per_hour(results)
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(results, indent=1) + "\n")
        log(f"{n} bays: {r['units']} units, {r['dropped_samples']} dropped, outcomes {r['outcomes']}, "
            f"station {(r.get('cpu_steady') or {}).get('station_cpu_pct')} %, load {load['load_at_end']}")
        if (r["dropped_samples"] or r["units_with_loss"] or r["link_failures"]) and not a.keep_going:
            log("samples were dropped or links failed: not trying more bays")
            break
    print(table(results))


if __name__ == "__main__":
    main()
