"""The engine: runs one plan on one bay (a gimbal and its plate), for every unit at once.

Every way out of a run — pass, fail, abort, e-stop, fault, a crashing step, Ctrl-C — goes through
`_cleanup`: park the gimbal (only after a clean end: after an e-stop or a fault it sends nothing that could
move or re-arm it), stop the streams, and reboot every unit that did not pass and save so it comes back
with its previous non-volatile calibration."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

from station.clock import Clock, WallClock
from station.devices.gimbal_profile import GimbalError, GimbalFault, GimbalLatched, MoveTimeout, latch_text
from station.engine import documents as docs
from station.engine.control import Interrupter, RunInterrupted
from station.engine.devices import Gimbal, GimbalStatus
from station.engine.monitors import gimbal_monitor, stream_pump
from station.engine.plan import (
    Calibrate,
    Checkpoint,
    Move,
    Plan,
    ReadBack,
    Save,
    Settle,
    Turn,
    VerifyPose,
    VerifyTurn,
)
from station.engine.slots import UnitSlot
from station.engine.state import RunState, StateMachine
from station.engine.unit_steps import UnitSteps
from station.recording import layout
from station.results import Outcome

if TYPE_CHECKING:
    from station.fixture_use import FixtureUse

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StationInfo:
    station: str = "station-1"
    bay: str = "bay-1"
    operator: str = "unknown"
    fixture_id: str = "sim-fixture"
    software_version: str = "0"


@dataclass
class RunReport:
    run_uid: str
    exit_status: str  # success | fail | error | abort
    reason: str
    slots: list[UnitSlot]
    started: float
    ended: float
    sim_seconds: float  # the run's duration on the station's clock (a simulated bay's: simulated seconds)


class Engine:
    def __init__(self, plan: Plan, gimbal: Gimbal, slots: list[UnitSlot], info: StationInfo | None = None,
                 bus: docs.DocumentBus | None = None, time_scale: float = 1.0, clock: Clock | None = None) -> None:
        self.plan, self.gimbal, self.slots = plan, gimbal, slots
        self.info = info or StationInfo()
        self.bus = bus or docs.DocumentBus()
        self.clock = clock if clock is not None else WallClock(time_scale)
        self.sm = StateMachine(self._state_changed)
        self.interrupter = Interrupter()
        self.run_uid = docs.new_uid()
        self.step_index = -1
        self._t0 = self.clock.now()
        self._resume = asyncio.Event()
        self._resume.set()
        self._stop_requested = False
        self.units = UnitSteps(self)
        self.pose = (0.0, 0.0)  # last commanded pose
        self.turn_start_ticks: dict[int, int] = {}
        self.motion_ended = 0.0  # run time the last move or turn came to rest (verification waits on it)
        self.monitors_stopped = False
        self._estop_task: asyncio.Future | None = None  # the operator's ESTOP write, while it is in flight
        self.fixture: FixtureUse | None = None  # a case-frame run's model (station.runs.run_plate sets it)

    # ---- control, from the operator, the API or a monitor ------------------------------------------
    def now(self) -> float:
        """Seconds since the run started, on the station's clock (a simulated bay's own time)."""
        return self.clock.now() - self._t0

    async def sleep(self, seconds: float) -> None:
        await self.clock.sleep(max(0.0, seconds))

    def pause(self) -> None:
        if self.sm.can("pause"):
            self.sm.fire("pause")
            self._resume.clear()

    def resume(self) -> None:
        if self.sm.can("resume"):
            self.sm.fire("resume")
            self._resume.set()

    def stop(self) -> None:
        """End cleanly at the next checkpoint; units not finished by then end ABORTED (STOPPED)."""
        if self.sm.can("stop"):
            self.sm.fire("stop")
            self._stop_requested = True
            self._resume.set()

    def abort(self, message: str = "aborted by the operator") -> None:
        if self.sm.can("abort"):
            self.sm.fire("abort")
        self.interrupter.interrupt(RunInterrupted("abort", "ABORTED", message))
        self._resume.set()

    def estop(self, message: str = "emergency stop", send: bool = True) -> None:
        """Halt the gimbal at once, then end the run ABORTED with code ESTOP. `send=False` when the
        gimbal itself reports the e-stop (its button was pressed)."""
        if send:
            self._estop_task = asyncio.ensure_future(self._estop_gimbal())
        if self.sm.can("abort"):
            self.sm.fire("abort")
        self.interrupter.interrupt(RunInterrupted("estop", "ESTOP", message))
        self._resume.set()

    def fault(self, code: str, message: str) -> None:
        if self.sm.can("fault"):
            self.sm.fire("fault")
        self.interrupter.interrupt(RunInterrupted("fault", code, message))
        self._resume.set()

    async def _estop_gimbal(self) -> None:
        try:
            await self.gimbal.estop()
        except Exception:
            log.exception("e-stop command failed")

    # ---- the run -------------------------------------------------------------------------------------
    async def run(self) -> RunReport:
        started = time.time()
        self._t0 = self.clock.now()
        self._emit_start()
        self.sm.fire("start")
        exit_status, reason = "success", "completed"
        tasks: list[asyncio.Task] = []
        self.units.start_analysis_worker()
        try:
            await self.interrupter.guard(self.units.preflight())  # before any motion or change to a unit
            await self.interrupter.guard(self.units.prepare())
            tasks = [asyncio.create_task(stream_pump(self), name="stream-pump"),
                     asyncio.create_task(gimbal_monitor(self), name="gimbal-monitor")]
            await self.interrupter.guard(self._prepare_gimbal())
            for index, step in enumerate(self.plan.steps):
                self.step_index = index
                await self._checkpoint(step)
                self._emit_step(index, step, "begin")
                await self.interrupter.guard(self._execute(step))
                self._emit_step(index, step, "end")
            await self.interrupter.guard(self.units.judge_remaining())
        except RunInterrupted as exc:
            exit_status, reason = self._interrupted(exc)
        except asyncio.CancelledError:
            exit_status, reason = self._interrupted(RunInterrupted("abort", "CANCELLED", "the run was cancelled"))
            raise
        except Exception as exc:
            log.exception("step %d crashed", self.step_index)
            crash = RunInterrupted("fault", "STEP_CRASH", f"{type(exc).__name__}: {exc}")
            exit_status, reason = self._interrupted(crash)
        finally:
            await asyncio.shield(self._cleanup(tasks))
            exit_status = self._final_status(exit_status)
            report = RunReport(self.run_uid, exit_status, reason, self.slots, started, time.time(), self.now())
            self.sm.fire("finish")  # before the stop: its state page is the run's, and nothing follows a stop
            self._emit_stop(report)
        return report

    async def _checkpoint(self, step) -> None:
        if isinstance(step, Checkpoint) or not self._resume.is_set():
            await self.interrupter.guard(self._resume.wait())
        if self._stop_requested:
            raise RunInterrupted("stop", "STOPPED", "stopped by the operator before the run was complete")

    def _interrupted(self, exc: RunInterrupted) -> tuple[str, str]:
        outcome = Outcome.ERROR if exc.kind == "fault" else Outcome.ABORTED
        for slot in self.slots:
            slot.fail(outcome, exc.code, exc.message)
        return ("error" if exc.kind == "fault" else "abort"), str(exc)

    def _final_status(self, status: str) -> str:
        if status != "success":
            return status
        if any(s.outcome == Outcome.ERROR for s in self.slots):
            return "error"
        return "success" if all(s.outcome == Outcome.PASS for s in self.slots) else "fail"

    async def _prepare_gimbal(self) -> None:
        """Read the drives before anything is written: a latched e-stop or alarm is a person's to clear,
        so the run ends here (never ALARM RESET from the station). A clean drive is enabled and homed."""
        try:
            status = await self.gimbal.read()
            if status.latched:
                raise GimbalLatched(status.latched)
            await self.gimbal.enable()
        except GimbalLatched as exc:
            self._gimbal_interrupt("fault", "GIMBAL_LATCHED", f"{exc}; nothing was moved (a technician "
                                   "clears it: station gimbal clear, or the bay's reset on the dashboard)")
        except GimbalFault as exc:  # latched between the read and ENABLE
            self._gimbal_interrupt("fault", f"GIMBAL_{exc.name}", f"the gimbal refused ENABLE: {exc}")
        except GimbalError as exc:
            self._gimbal_interrupt("fault", "GIMBAL_LINK", f"the gimbal does not answer: {exc}")
        await self._move(0.0, 0.0, self.plan.settings.get("velocity", 90.0), self.plan.settings.get("accel", 360.0))

    def _gimbal_interrupt(self, kind: str, code: str, message: str):
        """Raise a gimbal interruption, recorded in the interrupter too: cleanup must know the fixture is
        e-stopped or faulted even when the step itself raised it (not a monitor)."""
        exc = RunInterrupted(kind, code, message)
        self.interrupter.interrupt(exc)
        raise exc

    async def _execute(self, step) -> None:
        if isinstance(step, Move):
            await self._move(step.outer, step.inner, step.velocity, step.accel)
        elif isinstance(step, Turn):
            self.turn_start_ticks = await self.units.unit_ticks()
            outer, inner = self.pose
            if step.axis == "x":
                outer += step.degrees
            else:
                inner += step.degrees
            await self._move(outer, inner, step.velocity, step.accel)
        elif isinstance(step, Settle):
            await self.sleep(step.seconds)
        elif isinstance(step, Calibrate):
            await self.units.calibrate(step)
        elif isinstance(step, VerifyPose):
            if (step.outer, step.inner) != self.pose:
                await self._move(step.outer, step.inner, self.plan.settings.get("velocity", 90.0),
                                 self.plan.settings.get("accel", 360.0))
                await self.sleep(self.plan.settings.get("settle_s", 0.5))
            await self.units.verify_pose(step)
        elif isinstance(step, VerifyTurn):
            await self.units.verify_turn(step)
        elif isinstance(step, Save):
            await self.units.save()
        elif isinstance(step, ReadBack):
            await self.units.read_back()
        elif isinstance(step, Checkpoint):
            pass
        else:
            raise TypeError(f"the engine has no executor for {type(step).__name__}")

    async def _move(self, outer: float, inner: float, velocity: float, accel: float) -> None:
        self.pose = (outer, inner)
        try:
            status = await self.gimbal.move(outer=outer, inner=inner, velocity=velocity, accel=accel, decel=accel)
            await status.wait()
            self.motion_ended = self.now()
        except GimbalFault as exc:
            if exc.name == "ESTOP" or (exc.status is not None and exc.status.estop):
                self._gimbal_interrupt("estop", "ESTOP", f"emergency stop on the {exc.axis} axis "
                                       f"(alarm {exc.code} {exc.name}) during a move to ({outer:g}, {inner:g})")
            self._gimbal_interrupt("fault", f"GIMBAL_{exc.name}", f"gimbal {exc.axis} axis: alarm {exc.code} "
                                   f"({exc.name}) during a move to ({outer:g}, {inner:g})")
        except MoveTimeout as exc:
            self._gimbal_interrupt("fault", "GIMBAL_MOVE_TIMEOUT", f"the gimbal did not reach ({outer:g}, "
                                   f"{inner:g}): {exc}")
        except GimbalError as exc:
            self._gimbal_interrupt("fault", "GIMBAL_LINK", f"the gimbal stopped answering: {exc}")

    async def _cleanup(self, tasks: list[asyncio.Task]) -> None:
        # a flag as well as cancel(): a library deep in a monitor's await may swallow one cancellation
        self.monitors_stopped = True
        for task in tasks:
            task.cancel()
        if tasks:
            await asyncio.wait(tasks, timeout=2.0)
        await self._cleanup_gimbal()
        await self.units.cleanup()
        self.units.stop_analysis_worker()

    async def _cleanup_gimbal(self) -> None:
        """Park only after a clean end. After an e-stop or a fault nothing can move or re-arm the gimbal
        (no START, HOME, ALARM RESET or ENABLE); a latched axis gets no command at all, since even a
        refused one overwrites the alarm code that says why it stopped; an unlatched partner gets STOP."""
        if self._estop_task is not None:  # the operator's ESTOP goes out before anything is read
            with contextlib.suppress(Exception):
                await asyncio.wait_for(asyncio.shield(self._estop_task), 2.0)
        reason = self.interrupter.reason
        safety = reason is not None and reason.kind in ("estop", "fault")
        try:
            status = await self.gimbal.read()
        except Exception as exc:
            log.warning("cleanup: cannot read the gimbal (%s): %s", exc, "left alone" if safety else "parking")
            status = None
        try:
            if status is not None and (safety or status.latched):
                self._note_latches(status, reason)
                await self.gimbal.stop_unlatched(self.gimbal.axes)
            elif not safety:
                await self.gimbal.stop()
                await (await self.gimbal.move(outer=0.0, inner=0.0, velocity=90.0, accel=360.0)).wait()
        except Exception as exc:
            log.warning("cleanup: could not stop and park the gimbal: %s", exc)

    def _note_latches(self, status: GimbalStatus, reason: RunInterrupted | None) -> None:
        """Keep the drive's own alarm codes in the record of every unit the interruption ended."""
        if not status.latched:
            return
        note = "; the gimbal stays latched: " + "; ".join(latch_text(a) for a in status.latched)
        for slot in self.slots:
            if reason is not None and slot.failure_code == reason.code and slot.failure_message:
                slot.failure_message += note

    # ---- documents -----------------------------------------------------------------------------------
    def _state_changed(self, old: RunState, new: RunState, event: str) -> None:
        self.bus.emit(docs.EventPage("engine", [self.now()], {"state": [new.value], "event": [event],
                                                               "step": [self.step_index]}))

    def _emit_start(self) -> None:
        p, i = self.plan, self.info
        self.bus.emit(docs.Start(
            self.run_uid, time.time(), i.station, i.bay, i.operator,
            {"name": p.recipe_name, "version": p.recipe_version, "sha256": p.recipe_sha256,
             "limits": {k: {"low": v.low, "high": v.high, "unit": v.unit} for k, v in p.limits.items()},
             "checks": dict(p.settings)},
            i.software_version, i.fixture_id,
            [{"slot": s.slot, "serial": s.expected_serial, "port": s.port} for s in self.slots],
            None if (fx := getattr(self, "fixture", None)) is None else
            {"model": fx.model, "version": fx.version, "source": fx.source}))
        for name, keys in layout.PLATE_TOPICS.items():  # io, engine, steps, gimbal
            self.bus.emit(docs.Descriptor(name, name, keys, source="unit drivers" if name == layout.IO else "engine"))

    def _emit_step(self, index: int, step, phase: str) -> None:
        label = getattr(step, "label", "") or type(step).__name__
        self.bus.emit(docs.EventPage("steps", [self.now()], {"index": [index], "kind": [type(step).__name__],
                                                              "label": [label], "phase": [phase]}))

    def _emit_stop(self, report: RunReport) -> None:
        results = {s.name: {"slot": s.slot, "outcome": s.outcome, "failure_code": s.failure_code,
                            "failure_message": s.failure_message} for s in self.slots}
        self.bus.emit(docs.Stop(self.run_uid, time.time(), report.exit_status, report.reason, results))
