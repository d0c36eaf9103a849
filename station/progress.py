"""A progress bar per step on the terminal: another subscriber of the run's documents (bounded queue)."""

from __future__ import annotations

import asyncio

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn


def progress_observer(plan, stream):
    def start(bus) -> asyncio.Task:
        return asyncio.create_task(_show(plan, bus.subscribe("progress", maxsize=2000), stream), name="progress")

    return start


async def _show(plan, sub, stream) -> None:
    steps = len(plan.steps)
    with Progress(TextColumn("{task.description:<44}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                  TimeElapsedColumn(), console=Console(file=stream), transient=False) as bar:
        overall = bar.add_task("run", total=steps)
        async for doc in sub:
            if doc.kind == "event_page" and doc.descriptor == "steps":
                for idx, label, phase in zip(doc.data["index"], doc.data["label"], doc.data["phase"], strict=True):
                    if phase == "begin":
                        bar.update(overall, description=f"{idx + 1:>2}/{steps} {label}"[:44])
                    else:
                        bar.update(overall, completed=idx + 1)
            elif doc.kind == "stop":
                bar.update(overall, description=f"done: {doc.exit_status}")
