"""A progress bar per step on the terminal: another subscriber of the run's documents (bounded queue). It
shows the effective speed: simulated (station-clock) seconds per wall second, which a host that cannot keep
up with `--speed` makes lower; a cycle's result never depends on it."""

from __future__ import annotations

import asyncio
import time

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn


def progress_observer(plan, stream):
    def start(bus) -> asyncio.Task:
        return asyncio.create_task(_show(plan, bus.subscribe("progress", maxsize=2000), stream), name="progress")

    return start


async def _show(plan, sub, stream) -> None:
    steps = len(plan.steps)
    wall0 = time.monotonic()
    with Progress(TextColumn("{task.description:<44}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                  TimeElapsedColumn(), TextColumn("{task.fields[speed]}"), console=Console(file=stream),
                  transient=False) as bar:
        overall = bar.add_task("run", total=steps, speed="")
        async for doc in sub:
            if doc.kind == "event_page" and doc.descriptor == "steps":
                wall = time.monotonic() - wall0
                speed = effective_speed(float(doc.time[-1]), wall)
                for idx, label, phase in zip(doc.data["index"], doc.data["label"], doc.data["phase"], strict=True):
                    if phase == "begin":
                        bar.update(overall, description=f"{idx + 1:>2}/{steps} {label}"[:44], speed=speed)
                    else:
                        bar.update(overall, completed=idx + 1, speed=speed)
            elif doc.kind == "stop":
                bar.update(overall, description=f"done: {doc.exit_status}")


def effective_speed(sim_s: float, wall_s: float) -> str:
    """'×4.2': simulated seconds of the run per wall second so far."""
    return f"×{sim_s / wall_s:.1f}" if wall_s > 0.5 and sim_s > 0 else ""
