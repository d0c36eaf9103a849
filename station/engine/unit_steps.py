"""The engine's work on the plate's units: prepare, calibrate all at once, verification captures, judging,
save and read-back, and the per-unit part of cleanup. One unit's failure never stops the others."""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Awaitable, Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import TYPE_CHECKING

import numpy as np

from station import analysis
from station.clock import deadline_passed, hold
from station.devices.gimbal_profile import GimbalLatched
from station.devices.unit import UnitError, UnitPortInUse, UnitTimeout
from station.engine.analysis_pool import (  # shared_analysis_pool is looked up here (tests replace it)
    ANALYSIS_HOLD_WALL_S,
    _discard_shared_pool,
    shared_analysis_pool,
)
from station.engine.control import RunInterrupted
from station.engine.plan import FILTER_SETTLE_S, VerifyPose, VerifyTurn
from station.engine.slots import UnitSlot
from station.engine.unit_calibrate import CalibrateSteps
from station.engine.unit_documents import UnitDocuments, _fmt, _values, _window_dict, link_summary
from station.protocol.messages import TICK_HZ, Content
from station.results import Outcome, Parameter, first_failure, judge

if TYPE_CHECKING:
    from station.engine.runner import Engine

log = logging.getLogger(__name__)
STREAM_CONTENT = Content.RAW | Content.CAL | Content.EULER
CAPTURE_WAIT_S = 3.0  # how long past its end a verification window may wait for its last samples
# The unit's attitude filter follows a change of its input with a 0.27 s time constant (docs/simulator.md). A
# calibration step changes the correction in place, without any motion: the last face of pass 2 installs the
# gravity matrix, which moves the level angles by the chip's tilt (up to about 2.5°). A verification window must
# not open before the filter has caught up: 1.5 s (5.6 τ) leaves 0.4 % of the step at the window's start, i.e.
# below 0.002° in its 2 s mean, where a window opened at once would carry about 12 % of it.


class UnitSteps(CalibrateSteps, UnitDocuments):
    def __init__(self, engine: Engine) -> None:
        self.e = engine
        self._pool: ProcessPoolExecutor | None = None
        self._described: set[str] = set()  # slots whose topics are declared (a page needs its descriptor)
        self._reported: set[str] = set()  # slots whose result is recorded
        self._prepared: set[int] = set()  # slots past preflight, whose unit the run may have changed
        self._held_samples: dict[int, list[np.ndarray]] = {}  # per slot: pumped, not yet in a page
        self._boots: dict[int, int] = {}  # each prepared unit's BOOT count after the run's own reboot

    def start_analysis_worker(self) -> None:
        self._pool = shared_analysis_pool()

    def stop_analysis_worker(self) -> None:
        self._pool = None  # the pool outlives the run: the next run (another bay's, too) finds it warm

    @property
    def active(self) -> list[UnitSlot]:
        return [s for s in self.e.slots if s.active]

    async def _each(self, fn: Callable[[UnitSlot], Awaitable[object]], slots: list[UnitSlot] | None = None) -> None:
        """Run fn(slot) for every slot concurrently; a unit's exception fails that unit only."""
        slots = self.active if slots is None else slots
        results = await asyncio.gather(*(fn(s) for s in slots), return_exceptions=True)
        for slot, res in zip(slots, results, strict=True):
            if isinstance(res, BaseException) and not isinstance(res, asyncio.CancelledError):
                code = "NO_RESPONSE" if "Timeout" in type(res).__name__ else "UNIT_ERROR"
                st = slot.driver.link_stats() if slot.opened else {}
                if st.get("frames") and (st.get("crc_errors") or st.get("retries")):
                    code = "LINK_ERRORS"  # it answers, but the line garbles and loses frames
                    res = f"{res} ({st.get('crc_errors', 0)} bad frames, {st.get('retries', 0)} retries)"
                elif code == "UNIT_ERROR" and slot.opened and not slot.driver.link_ok:
                    code = "LINK_LOST"  # the port itself failed (a cable pulled): the stream monitor's code too
                slot.fail(Outcome.ERROR, code, f"slot {slot.slot + 1}: {res}")
                log.warning("unit %s: %s", slot.name, res)

    # ---- preflight and prepare ---------------------------------------------------------------------
    async def preflight(self) -> None:
        """Before anything moves and before any unit is changed: every port opens (exclusively), every unit
        identifies and is the unit that was scanned, the gimbal answers and has no alarm latched. Read-only
        on the units and the gimbal. A slot that fails is ERROR with its reason and its port is closed again;
        the plate goes on without it, unless the recipe says `on_preflight_failure = "refuse"`, and ends at
        once when no slot is left. Raises RunInterrupted (kind fault: cleanup sends no motion)."""
        slots = self.active
        gimbal, *units = await asyncio.gather(self._preflight_gimbal(), *(self._preflight_one(s) for s in slots),
                                              return_exceptions=True)
        for slot, res in zip(slots, units, strict=True):
            if isinstance(res, asyncio.CancelledError):
                raise res
            if isinstance(res, Exception):  # none expected: still, the slot's, not the plate's
                await self._refuse(slot, "UNIT_ERROR", f"{type(res).__name__}: {res}")
        if isinstance(gimbal, BaseException):  # a cancel: _preflight_gimbal returns its failures as refusals
            raise gimbal
        if gimbal is not None:
            self._end_plate(gimbal)
        failed = [s for s in self.e.slots if s.outcome is not None]
        if failed and self.e.plan.settings.get("on_preflight_failure", "continue") == "refuse":
            why = "; ".join(f"slot {s.slot + 1} {s.failure_code}" for s in failed)
            self._end_plate(RunInterrupted("fault", "PREFLIGHT_REFUSED", f"the recipe refuses a plate with a slot that "
                                 f"failed preflight ({why}); nothing moved"))
        if not self.active:
            self._end_plate(RunInterrupted("fault", "NO_UNITS", "no unit passed preflight; nothing moved"))

    def _end_plate(self, why: RunInterrupted) -> None:
        # through the engine's fault path, so cleanup knows the run faulted and sends the gimbal no motion
        self.e.fault(why.code, why.message)
        self.e.interrupter.check()

    async def _preflight_gimbal(self) -> RunInterrupted | None:
        try:
            status = await self.e.gimbal.read()
        except Exception as exc:  # GimbalError, a closed link: either way it does not answer
            return RunInterrupted("fault", "GIMBAL_LINK", f"the gimbal does not answer: {exc}")
        if status.latched:  # the same refusal as the engine's own check before ENABLE
            return RunInterrupted("fault", "GIMBAL_LATCHED", f"{GimbalLatched(status.latched)}; nothing was moved "
                                  "(a technician clears it: station gimbal clear, or the bay's reset on the dashboard)")
        return None

    async def _preflight_one(self, slot: UnitSlot) -> None:
        drv = slot.driver
        drv.on_frame = lambda direction, ftype, seq, payload: self.emit_io(slot, direction, ftype, seq, payload)
        try:
            await drv.open()
        except UnitPortInUse as exc:
            return await self._refuse(slot, "PORT_IN_USE", str(exc))
        except UnitError as exc:
            return await self._refuse(slot, "PORT_UNAVAILABLE", str(exc))
        slot.opened = True
        try:
            ident = await drv.identify()
        except UnitTimeout as exc:
            return await self._refuse(slot, "NO_RESPONSE", f"the unit on {slot.port} does not answer: {exc}")
        except UnitError as exc:
            return await self._refuse(slot, "UNIT_ERROR", f"the unit on {slot.port} cannot identify: {exc}")
        slot.serial, slot.firmware = ident.serial, ident.firmware
        if slot.expected_serial and ident.serial != slot.expected_serial:
            return await self._refuse(slot, "SERIAL_MISMATCH", f"it was scanned as {slot.expected_serial} but "
                                      f"the unit on {slot.port} identifies as {ident.serial}")
        self._describe(slot)

    async def _refuse(self, slot: UnitSlot, code: str, message: str) -> None:
        slot.fail(Outcome.ERROR, code, f"slot {slot.slot + 1}: {message}")
        log.warning("slot %d (%s) failed preflight: %s: %s", slot.slot + 1, slot.name, code, message)
        if slot.opened:  # nothing was changed on it: close it now, so cleanup leaves it alone
            await slot.driver.close()
            slot.opened = False
        self._describe(slot)
        self._emit_result(slot)

    async def prepare(self) -> None:
        await self._each(self._prepare_one)

    async def _prepare_one(self, slot: UnitSlot) -> None:
        drv = slot.driver
        self._prepared.add(slot.slot)  # from here on the unit may change: cleanup puts it back
        slot.previous_cal = _values(await drv.get_cal(1))
        await drv.reboot()  # a fresh procedure, with the stored calibration active
        self._boots[slot.slot] = drv.boots
        await drv.stream_start(self.e.plan.stream_rate_hz, int(STREAM_CONTENT))
        self._emit(slot, "calibration", [{"which": "previous", **slot.previous_cal}])

    # ---- verification captures -----------------------------------------------------------------------
    async def verify_pose(self, step: VerifyPose) -> None:
        # the window waits FILTER_SETTLE_S after the motion (the unit's filter trails it), whatever the settle
        rest = self.e.motion_ended + FILTER_SETTLE_S - self.e.now()
        if rest > 0:
            await self.e.sleep(rest)
        status = await self.e.gimbal.read()
        pose = (status.outer.position, status.inner.position)
        now = await self.unit_ticks()
        slots = {s.slot: s for s in self.active}
        firsts = {k: max(v + 1, _filter_settled_tick(slots[k])) for k, v in now.items() if k in slots}
        wait = max((firsts[k] - 1 - now[k] for k in firsts), default=0) / TICK_HZ
        n = round(step.seconds * TICK_HZ)
        await self.e.sleep(wait + step.seconds)
        await self._wait_for_ticks({k: v + n - 1 for k, v in firsts.items()})
        for slot in self.active:
            w = analysis.Window("verify_pose", firsts[slot.slot], firsts[slot.slot] + n - 1, name=step.name,
                                pose=pose)
            slot.windows.append(w)
            self._emit(slot, "windows", [_window_dict(w)])

    async def unit_ticks(self) -> dict[int, int]:
        """Each active unit's own current tick, asked of the unit: the stream arrives a little late."""
        ticks: dict[int, int] = {}

        async def ask(slot: UnitSlot) -> None:
            st = await slot.driver.status()
            ticks[slot.slot] = slot.driver.samples.unwrap(st.tick)

        await self._each(ask)
        return ticks

    async def verify_turn(self, step: VerifyTurn) -> None:
        ends = await self.unit_ticks()
        await self._wait_for_ticks(ends)
        for slot in self.active:
            first = self.e.turn_start_ticks.get(slot.slot, slot.last_tick) + 1
            w = analysis.Window("verify_turn", first, ends[slot.slot], name=step.name, axis=step.axis,
                                degrees=step.degrees)
            slot.windows.append(w)
            self._emit(slot, "windows", [_window_dict(w)])

    async def _wait_for_ticks(self, targets: dict[int, int]) -> None:
        # on the station's clock (a simulated bay's own time), and never under half a wall second
        deadline, wall_deadline = self.e.clock.now() + CAPTURE_WAIT_S, time.monotonic() + 0.5
        from station.engine.monitors import pump_once

        while not deadline_passed(self.e.clock, deadline, wall_deadline):
            pump_once(self.e)
            if all(s.last_tick >= targets.get(s.slot, -1) for s in self.active):
                return
            # on the clock: a simulated world stops right there and lets the samples in hand arrive, where a
            # wall-clock poll would let it run on by the host's speed
            await self.e.clock.sleep(0.01)
        for s in self.active:
            if s.last_tick < targets.get(s.slot, -1):
                s.fail(Outcome.ERROR, "STREAM_STALLED", f"slot {s.slot + 1}: samples stopped arriving")

    # ---- judging, save, read-back --------------------------------------------------------------------
    async def _judge(self, slot: UnitSlot) -> None:
        if slot.unit_cal is None:
            slot.unit_cal = _values(await slot.driver.get_cal(0))
            self._emit(slot, "calibration", [{"which": "unit", **slot.unit_cal}])
        rec = self.recording(slot)
        # seconds of numpy work: off the event loop, so streams, monitors and the other units go on
        t0 = time.monotonic()
        args = (rec, self.e.plan.limits, self.e.plan.settings)
        result = None
        # the host's computing takes no simulated time: a simulated world waits for it (so --speed never
        # changes the cycle); a wall clock ignores the hold
        with hold(self.e.clock, max_wall_s=ANALYSIS_HOLD_WALL_S):
            if self._pool is not None:
                try:
                    loop = asyncio.get_running_loop()
                    result = await loop.run_in_executor(self._pool, analysis.analyze_unit, *args)
                except BrokenProcessPool as exc:  # e.g. a caller's script without a __main__ guard: use a thread
                    log.warning("analysis worker unusable (%s); analysing in a thread", exc)
                    _discard_shared_pool(self._pool)
                    self._pool = None
            if result is None:
                result = await asyncio.to_thread(analysis.analyze_unit, *args)
        log.info("unit %s analysed in %.2f s", slot.name, time.monotonic() - t0)
        slot.parameters, slot.notes = list(result.parameters), list(result.notes)
        if self.fixture is not None:
            slot.notes.insert(0, self.fixture.note)
        slot.measurements = [m for m in result.measurements if m.name != "readback.match"]
        self._emit(slot, "parameters", [p.to_dict() for p in slot.parameters])
        self._emit(slot, "measurements", [m.to_dict() for m in slot.measurements])
        bad = first_failure(slot.measurements)
        if bad is not None:
            slot.fail(Outcome.FAIL, bad.name, f"{bad.name} = {_fmt(bad.value)} {bad.unit} is outside "
                      f"[{_fmt(bad.low)}, {_fmt(bad.high)}]")
        if slot.case_error:
            slot.fail(Outcome.FAIL, "CASE_FRAME", slot.case_error)

    def recording(self, slot: UnitSlot) -> analysis.UnitRecording:
        fx = self.fixture
        return analysis.UnitRecording(slot.name, slot.samples(), list(slot.windows), slot.unit_cal or {},
                                      slot.stored_cal, slot.previous_cal, link_summary(slot.driver),
                                      fixture=None if fx is None else fx.model, slot=slot.slot,
                                      written_cal=slot.written_cal)

    async def save(self) -> None:
        await self._each(self._judge)
        await self._each(self._save_one)

    async def _save_one(self, slot: UnitSlot) -> None:
        await slot.driver.save()
        slot.saved = True

    async def read_back(self) -> None:
        await self._each(self._read_back_one, [s for s in self.active if s.saved])

    async def _read_back_one(self, slot: UnitSlot) -> None:
        slot.stored_cal = back = _values(await slot.driver.get_cal(1))
        self._emit(slot, "calibration", [{"which": "stored", **back}])
        wrote = slot.written_cal or slot.unit_cal  # the case-frame set, or the firmware's own
        assert wrote is not None  # the save's judging read the unit's own set (_judge)
        same = all(np.array_equal(np.asarray(back[k], dtype=np.float32), np.asarray(v, dtype=np.float32))
                   for k, v in wrote.items())
        g = np.asarray(back["accel_matrix"], dtype=float).reshape(3, 3)
        stored = [Parameter(f"accel.G_stored.{i}.{j}", "unit", float(g[i, j]), None, "")
                  for i in range(3) for j in range(3)]
        slot.parameters.extend(stored)
        self._emit(slot, "parameters", [p.to_dict() for p in stored])
        m = judge("readback.match", 1.0 if same else 0.0, "", 1.0, 1.0)
        slot.measurements.append(m)
        self._emit(slot, "measurements", [m.to_dict()])
        if m.outcome != Outcome.PASS and not self._rebooted(slot):
            slot.fail(Outcome.FAIL, "readback.match", "the stored calibration differs from the one computed")

    def _rebooted(self, slot: UnitSlot) -> bool:
        """The unit booted again by itself (a power glitch, a watchdog): its RAM went back to NVM and its procedure
        was forgotten, so a rejected step or a stale read-back says nothing about the unit. ERROR, not FAIL."""
        if slot.driver.boots <= self._boots.get(slot.slot, slot.driver.boots):
            return False
        slot.fail(Outcome.ERROR, "UNIT_REBOOTED", "the unit rebooted during the run (power glitch or reset): "
                  "its RAM went back to its stored calibration and the procedure was lost")
        return True

    async def judge_remaining(self) -> None:
        await self._each(self._judge, [s for s in self.active if not s.measurements])
        for slot in self.active:
            slot.outcome = Outcome.PASS
        for slot in self.e.slots:
            if slot.name in self._described and slot.name not in self._reported:
                self._emit_result(slot)

    # ---- cleanup -------------------------------------------------------------------------------------
    async def cleanup(self) -> None:
        self.flush_samples()  # the pump has stopped: the last samples go to the record now
        await asyncio.gather(*(self._cleanup_one(s) for s in self.e.slots), return_exceptions=True)

    async def _cleanup_one(self, slot: UnitSlot) -> None:
        drv = slot.driver
        if not slot.opened:
            return
        if slot.slot not in self._prepared:  # only identified (a refused plate): nothing to put back
            await drv.close()
            slot.opened = False
            return
        try:
            await drv.stream_stop()
            if slot.outcome != Outcome.PASS:
                if slot.saved and slot.previous_cal is not None:
                    # it saved but then failed: put the previous calibration back (factory unlock)
                    await drv.unlock()
                    await drv.set_cal(slot.previous_cal)
                    await drv.save()
                await drv.reboot()  # RAM from NVM: the previous calibration is active again
            self._emit(slot, "link", [link_summary(drv)])
        except Exception as exc:
            log.warning("cleanup of unit %s failed: %s", slot.name, exc)
            slot.notes.append(f"cleanup failed: {exc}")
        finally:
            await drv.close()
            slot.opened = False

def _filter_settled_tick(slot: UnitSlot) -> int:
    """The first tick at which the unit's attitude filter has settled after its last calibration command."""
    last = max((w.last_tick for w in slot.windows if w.kind == "calibrate"), default=None)
    if slot.cal_written_tick is not None:  # the case-frame set written after pass 2 is a step of its own
        last = max(last or -1, slot.cal_written_tick)
    return -1 if last is None else last + 1 + round(FILTER_SETTLE_S * TICK_HZ)
