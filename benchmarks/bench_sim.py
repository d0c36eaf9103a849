"""Simulator benchmarks: wall time of the manual's whole procedure at a given speed, and the CPU cost of
units streaming at 500 Hz split between the simulator and the station.

    .venv/bin/python -m benchmarks.bench_sim [--speed 1] [--units 8] [--stream-seconds 20]

The streaming figure runs the simulator as its own `station-sim` process and, in this process, one station
`UnitDriver` per unit with the engine's stream pump (`since()` every PUMP_WALL_S into a list of chunks), so each side's
CPU is its own process's: `/proc/<pid>/stat` for the simulator, `getrusage` for the station. The cost is in
ms of CPU per unit-second of simulated time, the simulated time counted by the units' own ticks.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

from benchmarks.bench_capacity import ROOT, TICK, proc_cpu
from fixtures.bay import BaySettings, SimBay
from station.devices.unit import ALL_CONTENT, UnitDriver
from station.engine.monitors import PUMP_WALL_S as PUMP_S
from station.protocol.messages import TICK_HZ
from tests.simclient import UnitClient, run_procedure


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def sys_s() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_stime


def proc_sys(pid: int) -> float:
    """System (kernel) CPU seconds of a live process: stime, field 15 of /proc/<pid>/stat."""
    with open(f"/proc/{pid}/stat") as f:
        return int(f.read().rsplit(")", 1)[1].split()[12]) / TICK


async def procedure(speed: float, units: int) -> dict:
    async with SimBay(BaySettings(units=units, speed=speed, seed=1)) as bay:
        clients = [UnitClient(u.port.path) for u in bay.units]
        await bay.clock.sleep(0.3)
        t_sim, t_wall, t_cpu = bay.clock.now(), time.monotonic(), cpu_s()
        results = await run_procedure(bay, clients)
        out = {
            "commands": len(results),
            "all_ok": all(r.result == 0 for step in results for r in step),
            "sim_s": round(bay.clock.now() - t_sim, 2),
            "wall_s": round(time.monotonic() - t_wall, 2),
            "cpu_s": round(cpu_s() - t_cpu, 2),
        }
        for c in clients:
            c.close()
        return out


def _pump(drivers: list[UnitDriver], last: list[int], chunks: list[list]) -> None:
    for i, d in enumerate(drivers):
        if d.samples.last_tick is None or d.samples.last_tick <= last[i]:
            continue  # as the engine's pump: nothing new
        new = d.samples.since(last[i] + 1)
        if len(new):
            chunks[i].append(new)
            last[i] = int(new["tick"][-1])


def _spy(pid: int, out: Path, seconds: float) -> subprocess.Popen:
    spy = Path(sys.executable).with_name("py-spy")
    return subprocess.Popen([str(spy), "record", "--pid", str(pid), "--duration", str(max(1, int(seconds))),
                             "--rate", "200", "--gil", "--format", "raw", "--output", str(out), "--nonblocking"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


async def streaming(speed: float, units: int, seconds: float, profile: Path | None = None) -> dict:
    """`seconds` of simulated time with every unit streaming everything at 500 Hz; with `profile`, py-spy
    records both processes meanwhile into profile/station.txt and profile/sim.txt."""
    sim = subprocess.Popen([sys.executable, "-m", "fixtures.cli", "--units", str(units), "--speed", str(speed),
                            "--modbus-port", "0", "--seed", "2"], cwd=ROOT, stdout=subprocess.PIPE)
    drivers: list[UnitDriver] = []
    try:
        line = sim.stdout.readline()
        if not line:
            raise RuntimeError("station-sim did not start")
        ports = [u["port"] for u in json.loads(line)["units"]]
        drivers = [UnitDriver(p, time_scale=speed) for p in ports]
        for d in drivers:
            await d.open()
        for d in drivers:
            await d.stream_start(500, ALL_CONTENT)  # 10 records a frame at 500 Hz (docs/protocol.md)
        last, chunks = [-1] * units, [[] for _ in drivers]
        t_end = time.monotonic() + 1.0 / speed + 0.5  # warm up: the stream running, the buffers allocated
        while time.monotonic() < t_end:
            _pump(drivers, last, chunks)
            await asyncio.sleep(PUMP_S)
        tick0 = list(last)
        spies = []
        if profile is not None:
            profile.mkdir(parents=True, exist_ok=True)
            spies = [_spy(os.getpid(), profile / "station.txt", seconds / speed),
                     _spy(sim.pid, profile / "sim.txt", seconds / speed)]
        c_st, c_sys, c_sim, s_sim, t0 = cpu_s(), sys_s(), proc_cpu(sim.pid), proc_sys(sim.pid), time.monotonic()
        while min(last[i] - tick0[i] for i in range(units)) < seconds * TICK_HZ:
            _pump(drivers, last, chunks)
            await asyncio.sleep(PUMP_S)
            if time.monotonic() - t0 > 10 * seconds / speed + 30:
                raise RuntimeError("the stream stalled")
        c_st, c_sys, c_sim, wall = cpu_s() - c_st, sys_s() - c_sys, proc_cpu(sim.pid) - c_sim, time.monotonic() - t0
        s_sim = proc_sys(sim.pid) - s_sim
        unit_s = sum(last[i] - tick0[i] for i in range(units)) / TICK_HZ
        stats = [d.link_stats() for d in drivers]
        for d in drivers:
            await d.stream_stop()
        for spy in spies:
            await asyncio.to_thread(spy.wait, 30)
        return {
            "units": units, "speed": speed, "unit_seconds": round(unit_s, 1),
            "wall_s": round(wall, 2),
            "station_cpu_ms_per_unit_s": round(1000 * c_st / unit_s, 2),
            "station_sys_ms_per_unit_s": round(1000 * c_sys / unit_s, 2),  # of which in the kernel
            "sim_cpu_ms_per_unit_s": round(1000 * c_sim / unit_s, 2),
            "sim_sys_ms_per_unit_s": round(1000 * s_sim / unit_s, 2),
            "sample_gaps": sum(s["sample_gaps"] for s in stats),
            "crc_errors": sum(s["crc_errors"] for s in stats),
            "frames": sum(s["frames"] for s in stats),
        }
    finally:
        for d in drivers:
            await d.close()
        sim.terminate()
        try:
            sim.wait(10)
        except subprocess.TimeoutExpired:
            sim.kill()
            sim.wait()
        sim.stdout.close()


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--speed", type=float, default=1.0)
    p.add_argument("--units", type=int, default=8)
    p.add_argument("--stream-seconds", type=float, default=20)
    p.add_argument("--procedure-speed", type=float, default=20, help="speed of the in-process procedure run")
    p.add_argument("--no-procedure", action="store_true", help="only the streaming figures")
    p.add_argument("--profile", type=Path, help="py-spy both sides of the streaming run into this directory "
                   "(py-spy installed in the venv; the profile adds CPU to both figures)")
    a = p.parse_args()
    out = {}
    if not a.no_procedure:
        out["procedure"] = asyncio.run(procedure(a.procedure_speed, 1))
    out["streaming_500hz"] = asyncio.run(streaming(a.speed, a.units, a.stream_seconds, profile=a.profile))
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
