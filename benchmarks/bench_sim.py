"""Simulator benchmarks: wall time of the manual's whole procedure at a given speed, and the CPU cost of
units streaming at 500 Hz (simulator side plus a reader that decodes every frame).

    .venv/bin/python -m benchmarks.bench_sim [--speed 20] [--units 1] [--stream-seconds 20]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import resource
import time

from fixtures.bay import BaySettings, SimBay
from station.protocol.messages import Content
from tests.simclient import UnitClient, pumped_sleep, run_procedure


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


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


async def streaming(speed: float, units: int, seconds: float) -> dict:
    async with SimBay(BaySettings(units=units, speed=speed, seed=2)) as bay:
        clients = [UnitClient(u.port.path) for u in bay.units]
        for c in clients:
            await c.stream(500, Content.RAW | Content.CAL | Content.EULER)
        await pumped_sleep(bay, clients, 1.0)
        for c in clients:
            c.blocks.clear()
        t_sim, t_cpu = bay.clock.now(), cpu_s()
        await pumped_sleep(bay, clients, seconds)
        sim = bay.clock.now() - t_sim
        cpu = cpu_s() - t_cpu
        samples = sum(sum(len(b.records) for b in c.blocks) for c in clients)
        missing = 0
        for c in clients:
            ticks = [t for b in c.blocks for t in b.ticks.tolist()]
            missing += (ticks[-1] - ticks[0] + 1) - len(ticks) if ticks else 0
        for c in clients:
            c.close()
        return {
            "units": units,
            "sim_s": round(sim, 2),
            "samples": samples,
            "samples_per_unit_per_s": round(samples / units / sim, 1),
            "cpu_ms_per_unit_per_sim_s": round(1000 * cpu / units / sim, 2),
            "missing_ticks_inside_received_range": missing,
            "loop_overruns": bay.loop_overruns,
        }


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--speed", type=float, default=20)
    p.add_argument("--units", type=int, default=1)
    p.add_argument("--stream-seconds", type=float, default=20)
    a = p.parse_args()
    print(
        json.dumps(
            {
                "procedure": asyncio.run(procedure(a.speed, a.units)),
                "streaming_500hz": asyncio.run(streaming(a.speed, a.units, a.stream_seconds)),
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
