"""Recording size per bay-hour, the per-unit cut, and what the retention policy does to the disk.

    nice -n 10 .venv/bin/python -m benchmarks.bench_recording --units 8 --speed 5
    nice -n 10 .venv/bin/python -m benchmarks.bench_recording --mcap var/demo/runs/X.mcap   # an existing plate

One real simulated plate (the standard recipe, real ptys and Modbus TCP) is recorded as `station serve` records
it (block mode). Its cycle time is the recording's own span on the run's clock (simulated seconds: what a real
bay takes), so size / cycle time x 3600 is the size per bay-hour of back-to-back plates. Then each unit's cut
(what the dashboard's download serves) is made and timed, and the retention policy is applied to copies of the
file in a temporary directory with a real SQLite records store: disk use before and after, and the CPU time per
audited removal (its SHA-256 and the audit event)."""

from __future__ import annotations

import argparse
import asyncio
import io
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

from station.recording.cut import cut_unit
from station.recording.reader import read_run
from station.recording.retention import RetentionPolicy, apply_retention, disk_use

RESULTS = Path(__file__).resolve().parent / "results" / "bench_recording.json"


async def _plate(root: Path, units: int, speed: float, ideal: bool) -> Path:
    """A plate as the demo runs it: seed 7, the realistic fixture (characterised first, into a scratch store)
    and so the case frame; `ideal`: the ideal fixture, the fixture frame."""
    from db.store import RecordStore
    from tests.station.plate import run_sim_plate

    store = RecordStore(f"sqlite:///{root}/records.sqlite")
    try:
        result, _ = await run_sim_plate(root, units=units, speed=speed, seed=7, ideal_fixture=ideal, writer=store)
    finally:
        store.close()
    return result.mcap_path


def _span_s(path: Path) -> float:
    run = read_run(path)
    times = [t for v in run.log_times.values() for t in v]
    return (max(times) - min(times)) / 1e9


def measure(path: Path, copies: int, cap_copies: float) -> dict:
    size = path.stat().st_size
    span = _span_s(path)
    serials = read_run(path).serials()
    cuts = []
    for s in serials:
        c0 = time.process_time()
        out = io.BytesIO()
        cut_unit(path, s, out)
        cuts.append({"serial": s, "bytes": len(out.getvalue()), "cpu_s": round(time.process_time() - c0, 3)})
    per_hour = size / span * 3600
    out: dict = {"file": path.name, "bytes": size, "units": len(serials), "cycle_s": round(span, 1),
                 "mb_per_bay_hour": round(per_hour / 1e6, 1), "gb_per_bay_day": round(per_hour * 24 / 1e9, 2),
                 "mb_per_unit": round(size / max(1, len(serials)) / 1e6, 2), "cuts": cuts,
                 "cut_mean_bytes": round(sum(c["bytes"] for c in cuts) / max(1, len(cuts))),
                 "cut_mean_cpu_s": round(sum(c["cpu_s"] for c in cuts) / max(1, len(cuts)), 3)}
    out["retention"] = _retention(path, copies, cap_copies * size / 1e6)
    # how much history a cap keeps, and the disk an age limit needs, for one bay running around the clock
    out["hours_kept_per_gb_cap"] = round(1e9 / per_hour, 2)
    out["gb_for_30_days"] = round(per_hour * 24 * 30 / 1e9, 1)
    return out


def _retention(path: Path, copies: int, cap_mb: float) -> dict:
    from db.store import RecordStore

    with tempfile.TemporaryDirectory(prefix="bench-retention-") as tmp:
        runs = Path(tmp) / "runs"
        runs.mkdir()
        now = time.time()
        for i in range(copies):  # a day of plates, oldest first, none being written
            p = runs / f"copy{i:03d}_{i:08x}.mcap"
            shutil.copyfile(path, p)
            t = now - (copies - i) * 3600
            os.utime(p, (t, t))
        store = RecordStore(f"sqlite:///{tmp}/records.sqlite")
        try:
            before = disk_use(runs)
            c0 = time.process_time()
            removed = apply_retention(runs, RetentionPolicy(max_total_mb=cap_mb), store, "bench:retention", now=now)
            cpu = time.process_time() - c0
            after = disk_use(runs)
            ok = store.verify().ok
        finally:
            store.close()
    return {"copies": copies, "cap_mb": round(cap_mb, 1), "before_mb": round(before["bytes"] / 1e6, 1),
            "after_mb": round(after["bytes"] / 1e6, 1), "removed": len(removed),
            "cpu_s_per_removal": round(cpu / max(1, len(removed)), 4), "chain_ok": ok}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--units", type=int, default=8)
    ap.add_argument("--speed", type=float, default=5.0)
    ap.add_argument("--ideal-fixture", action="store_true", help="the ideal fixture (fixture frame)")
    ap.add_argument("--mcap", type=Path, help="measure this recording instead of running a plate")
    ap.add_argument("--copies", type=int, default=10, help="copies of the file the retention policy sees")
    ap.add_argument("--cap-copies", type=float, default=3.5, help="the size cap, in copies of the file")
    ap.add_argument("--results", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-recording-") as tmp:
        path = args.mcap or asyncio.run(_plate(Path(tmp), args.units, args.speed, args.ideal_fixture))
        c0 = time.process_time()
        out = measure(path, args.copies, args.cap_copies)
    out["load_average"] = os.getloadavg()[0]
    out["measure_cpu_s"] = round(time.process_time() - c0, 2)
    args.results.parent.mkdir(parents=True, exist_ok=True)
    args.results.write_text(json.dumps(out, indent=1) + "\n")
    json.dump(out, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
