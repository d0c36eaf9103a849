"""Run the real engine on fake devices (tests/engine/fakes.py) and collect every document of the run."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable
from dataclasses import dataclass, field

import pytest

from station.clock import WallClock
from station.engine import documents as docs
from station.engine.plan import Calibrate, Checkpoint, Limit, Move, Plan, ReadBack, Save, Settle, Turn, VerifyPose
from station.engine.runner import Engine, RunReport
from station.engine.slots import UnitSlot
from tests.engine.fakes import FakeGimbal, FakeUnit, settle_tasks

SPEED = 20.0  # the engine's clock runs this much faster than the wall: a run of ~6 clock s takes ~0.3 s
V, A = 180.0, 360.0
STEPS = (
    Move(0.0, 0.0, V, A, "level"),          # 0
    Settle(0.3, "settle"),                  # 1
    Calibrate("gyro-bias", label="bias"),   # 2
    Checkpoint("checkpoint"),               # 3
    Turn("x", 90.0, V, A, "turn x"),        # 4
    Move(0.0, 0.0, V, A, "back to level"),  # 5
    Settle(0.3, "settle"),                  # 6
    VerifyPose("level", 0.0, 0.0, 0.5),     # 7
    Save(),                                 # 8
    ReadBack(),                             # 9
)
LIMITS = {"temperature": Limit(15.0, 35.0, "degC"), "verify.level.roll_err": Limit(-0.5, 0.5, "deg"),
          "verify.level.pitch_err": Limit(-0.5, 0.5, "deg"), "readback.match": Limit(1.0, 1.0, "")}
PLAN = Plan("fake-plate", "1", "0" * 64, STEPS, LIMITS, stream_rate_hz=500)


@dataclass
class Run:
    engine: Engine
    report: RunReport | None  # None: run() raised (cancelled)
    documents: list = field(default_factory=list)
    raised: BaseException | None = None

    def pages(self, descriptor: str) -> list[docs.EventPage]:
        return [d for d in self.documents if d.kind == "event_page" and d.descriptor == descriptor]

    @property
    def stop(self) -> docs.Stop:
        return self.documents[-1]

    def steps_begun(self) -> list[int]:
        return [p.data["index"][0] for p in self.pages("steps") if p.data["phase"][0] == "begin"]


Action = Callable[[Engine, asyncio.Task], object]


@pytest.fixture
def clock() -> WallClock:
    return WallClock(SPEED)


@pytest.fixture
def gimbal(clock) -> FakeGimbal:
    return FakeGimbal(clock)


@pytest.fixture
def units(clock) -> list[FakeUnit]:
    return [FakeUnit(f"NTA00000{k}", clock, seed=k) for k in (1, 2)]


@pytest.fixture(autouse=True)
def _analysis_in_a_thread(monkeypatch):
    """The analysis (the real one) runs on the engine's own fallback, a thread: spawning the analysis worker
    process costs seconds of CPU per session, and where it runs is not these tests' point (the end-to-end tests
    in tests/station/ use the worker)."""
    monkeypatch.setattr("station.engine.unit_steps.shared_analysis_pool", lambda: None)


async def run_engine(gimbal: FakeGimbal, units: list[FakeUnit], clock, plan: Plan = PLAN,
                     at: dict[int, Action] | None = None) -> Run:
    """Run `plan`; `at[k](engine, task)` is called when step k begins (as the operator or a test hook would)."""
    bus = docs.DocumentBus()
    everything = bus.subscribe("test")  # unbounded: every document, in order
    slots = [UnitSlot(k, f"fake://{u.serial}", u, expected_serial=u.serial) for k, u in enumerate(units)]
    engine = Engine(plan, gimbal, slots, bus=bus, clock=clock)
    task = asyncio.create_task(engine.run())
    hooks = bus.subscribe("hooks")

    async def watch() -> None:
        async for d in hooks:
            if d.kind == "event_page" and d.descriptor == "steps" and d.data["phase"][0] == "begin":
                action = (at or {}).get(d.data["index"][0])
                if action is not None:
                    res = action(engine, task)
                    if asyncio.iscoroutine(res):
                        await res

    watcher = asyncio.create_task(watch())
    run = Run(engine, None)
    try:
        run.report = await asyncio.wait_for(asyncio.shield(task), 30)
    except asyncio.CancelledError as exc:
        if not task.cancelled():
            raise
        run.raised = exc
    finally:
        bus.close()
        watcher.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await watcher
        await settle_tasks()
    run.documents = [d async for d in everything]
    return run
