"""Where the wall time of one `station` command goes, beyond its CPU: run the command in this process with
light instrumentation and print, on stderr at exit,

- phases (start-up imports, the fixture's characterisation, the engine's run, the end) with the main thread's
  wall, on-core and run-queue seconds (/proc/self/task/TID/schedstat): wall - on-core - run-queue is the main
  thread asleep, the part a quiet machine does not shorten;
- the event loop's idle time (its selector waiting), by the task whose timer ended the wait and where the
  simulated world's loop stood meanwhile (fixtures/bay.py line);
- the simulated world's waits (`SimBay.waits`: requests in flight, unread bytes, the pace) and the requests
  held (`WorldClock.hold`) by caller.

    .venv/bin/python -m benchmarks.wall_breakdown run --recipe recipes/nt-ars-standard.toml --sim 8 \\
        --speed 20 --seed 9127 --json --data-dir /tmp/wb > /tmp/wb.json

Diagnostics only (it patches the selector, the engine's run and the bay's methods); docs/performance.md,
"Wall time", shows what it printed.
"""

from __future__ import annotations

import asyncio
import atexit
import collections
import contextlib
import os
import selectors
import sys
import threading
import time

T0 = time.monotonic()
PHASES: list[tuple[str, float, float, float]] = []
IDLE: collections.Counter[str] = collections.Counter()
IDLE_N: collections.Counter[str] = collections.Counter()
HOLDS: collections.Counter[str] = collections.Counter()
HOLDS_N: collections.Counter[str] = collections.Counter()
BAYS: list = []
WORLDS: list[str] = []


def _sched() -> tuple[float, float]:
    with open(f"/proc/self/task/{threading.get_native_id()}/schedstat") as f:
        on, wait, _ = f.read().split()
    return int(on) / 1e9, int(wait) / 1e9


S0 = _sched()


def mark(name: str) -> None:
    on, wait = _sched()
    PHASES.append((name, time.monotonic() - T0, on - S0[0], wait - S0[1]))


def _timer_owner(loop) -> str:
    """The innermost frame of the task whose timer is due first: what the loop waits for."""
    sch = getattr(loop, "_scheduled", None)
    if not sch:
        return "no timer"
    h = sch[0]
    fut = h._args[0] if h._args else None
    if isinstance(fut, asyncio.Future):
        for cb, _ in getattr(fut, "_callbacks", None) or []:
            task = getattr(cb, "__self__", None)
            if isinstance(task, asyncio.Task):
                coro, where = task.get_coro(), "?"
                while coro is not None:
                    fr = getattr(coro, "cr_frame", None)
                    if fr is not None and "asyncio" not in fr.f_code.co_filename:
                        where = f"{os.path.basename(fr.f_code.co_filename)}:{fr.f_code.co_name}:{fr.f_lineno}"
                    coro = getattr(coro, "cr_await", None)
                return where
    return getattr(h._callback, "__qualname__", "callback")


def _world_line() -> str:
    for bay in BAYS:
        t = bay._task
        if t is not None and not t.done() and (fr := t.get_coro().cr_frame) is not None:
            return f"world at bay.py:{fr.f_lineno}"
    return "no world"


_select = selectors.EpollSelector.select


def _timed_select(self, timeout=None):
    loop = asyncio._get_running_loop()
    key = _timer_owner(loop) if loop is not None and (timeout is None or timeout > 0) else None
    t = time.monotonic()
    ready = _select(self, timeout)
    if key is not None and (dt := time.monotonic() - t) > 2e-4:
        k = f"{'io' if ready else 'timer'}; {_world_line()}; {key}"
        IDLE[k] += dt
        IDLE_N[k] += 1
    return ready


def _instrument() -> None:
    import fixtures.bay as fb
    import station.cli.run_plate as rc
    import station.fixture_auto as fa
    from station.engine.runner import Engine

    def phased(fn, label):
        async def wrapped(*a, **k):
            mark(f"{label} start")
            try:
                return await fn(*a, **k)
            finally:
                mark(f"{label} end")
        return wrapped

    fa.characterise_sim_fixture = rc.characterise_sim_fixture = phased(fa.characterise_sim_fixture, "characterise")
    Engine.run = phased(Engine.run, "engine run")
    start, stop, hold = fb.SimBay.start, fb.SimBay.stop, fb.WorldClock.hold

    async def bay_start(self):
        BAYS.append(self)
        return await start(self)

    async def bay_stop(self):
        waits = getattr(self, "waits", {})  # a tree before the world counted its waits has none
        WORLDS.append(f"{len(BAYS)}: {self._sample / 500:.1f} s simulated; waits "
                      + ", ".join(f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}" for k, v in waits.items()))
        return await stop(self)

    @contextlib.contextmanager
    def timed_hold(self, *args, **kw):  # the hold's own parameters, whatever the tree's version takes
        f = sys._getframe(2)
        key = f"{os.path.basename(f.f_code.co_filename)}:{f.f_code.co_name}"
        t = time.monotonic()
        with hold(self, *args, **kw):
            yield
        HOLDS[key] += time.monotonic() - t
        HOLDS_N[key] += 1

    fb.SimBay.start, fb.SimBay.stop, fb.WorldClock.hold = bay_start, bay_stop, timed_hold


def report() -> None:
    mark("exit")
    out = sys.stderr
    print("\nwall breakdown: phase, wall s, main thread on a core s, on a run queue s (cumulative)", file=out)
    for name, wall, on, wait in PHASES:
        print(f"  {name:20s} {wall:8.2f} {on:8.2f} {wait:8.2f}", file=out)
    print(f"event loop idle: {sum(IDLE.values()):.2f} s", file=out)
    for k, v in IDLE.most_common(12):
        print(f"  {v:7.2f} s {IDLE_N[k]:6d}x  {k}", file=out)
    for line in WORLDS:
        print(f"world {line}", file=out)
    print("held requests (overlapping): " + ", ".join(f"{k} {v:.2f} s / {HOLDS_N[k]}" for k, v in HOLDS.items()),
          file=out)


def main() -> int:
    selectors.EpollSelector.select = _timed_select  # type: ignore[method-assign]
    _instrument()
    atexit.register(report)
    mark("imports")
    from station.cli import main as station_main

    return station_main(sys.argv[1:])


if __name__ == "__main__":  # the analysis worker is spawned: it must not run the command again
    sys.exit(main())
