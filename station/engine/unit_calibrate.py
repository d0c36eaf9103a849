"""The engine's calibration steps on the plate's units (a mixin of station.engine.unit_steps.UnitSteps): one
CALIBRATE per unit at each pose, a moved capture retried once, a rejection judged by its own samples, and after
pass 2 of a case-frame run the host's gravity matrix written to the unit and read back."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import TYPE_CHECKING, TypeVar

import numpy as np

from station import analysis
from station.analysis import FACE_PHASES
from station.clock import hold
from station.engine.analysis_pool import ANALYSIS_HOLD_WALL_S, _discard_shared_pool
from station.engine.plan import Calibrate
from station.engine.slots import UnitSlot
from station.engine.unit_documents import UnitDocuments, _fmt, _values, _window_dict
from station.protocol.messages import FACES, CalResult
from station.results import MeasuredValue, Outcome

if TYPE_CHECKING:
    from station.fixture_use import FixtureUse

log = logging.getLogger("station.engine.unit_steps")  # the unit steps' logger, as before the split
_T = TypeVar("_T")


class CalibrateSteps(UnitDocuments):
    """UnitSteps' calibrate step; it uses the steps' _each, _emit, _wait_for_ticks, recording and _rebooted."""

    if TYPE_CHECKING:  # UnitSteps' own, declared for the type checker
        _pool: ProcessPoolExecutor | None

        @property
        def active(self) -> list[UnitSlot]: ...

        async def _each(self, fn: Callable[[UnitSlot], Awaitable[object]],
                        slots: list[UnitSlot] | None = None) -> None: ...

        async def _wait_for_ticks(self, targets: dict[int, int]) -> None: ...

        def recording(self, slot: UnitSlot) -> analysis.UnitRecording: ...

        def _rebooted(self, slot: UnitSlot) -> bool: ...

    # ---- calibration ---------------------------------------------------------------------------------
    @property
    def fixture(self) -> FixtureUse | None:
        """The case-frame run's station.fixture_use.FixtureUse; None when the plan calibrates in the fixture
        frame (today's behaviour)."""
        return self.e.fixture

    async def calibrate(self, step: Calibrate) -> None:
        pose = None
        if step.phase in FACE_PHASES:  # pass 2's true gravity comes from the fixture model at this pose
            status = await self.e.gimbal.read()
            pose = (status.outer.position, status.inner.position)
        await self._each(lambda s: self._calibrate_one(s, step, pose))
        if step.phase == "face-pass2" and self.fixture is not None:
            done = [s for s in self.active if s.written_cal is None and _pass2_complete(s)]
            await self._each(self._write_case_cal, done)

    async def _calibrate_one(self, slot: UnitSlot, step: Calibrate, pose: tuple[float, float] | None = None
                             ) -> None:
        for attempt in range(2):
            ev = await slot.driver.calibrate()
            window = analysis.Window("calibrate", ev.first_tick, ev.first_tick + max(ev.count, 1) - 1,
                                     phase=step.phase, face=step.face, result=ev.result, pose=pose)
            slot.windows.append(window)
            self._emit(slot, "windows", [_window_dict(window)])
            if ev.result == CalResult.OK:
                if step.face and ev.detail < len(FACES) and FACES[ev.detail] != step.face:
                    slot.fail(Outcome.FAIL, "FACE_MISMATCH", f"{step.phase}: the recipe put {step.face} up "
                              f"but the unit saw {FACES[ev.detail]} (mounted wrongly in its slot?)")
                return
            if ev.result == CalResult.MOVED and attempt == 0:
                continue  # a knock during the capture: capture again, once
            if self._rebooted(slot):
                return
            name = CalResult(ev.result).name if ev.result in CalResult._value2member_map_ else str(ev.result)
            where = f"{step.phase} {step.face or ''}".strip()
            if ev.result == CalResult.MOVED and (noisy := await self._noise_behind_moved(slot)) is not None:
                slot.measurements.append(noisy)  # the record and the plain words carry its numbers
                self._emit(slot, "measurements", [noisy.to_dict()])
                slot.fail(Outcome.FAIL, noisy.name, f"{where}: the unit rejected the capture as moved twice, "
                          f"and its samples are too noisy: {noisy.name} = {_fmt(noisy.value)} {noisy.unit} is "
                          f"outside [{_fmt(noisy.low)}, {_fmt(noisy.high)}]")
                return
            slot.fail(Outcome.FAIL, f"CAL_{name}", f"{where}: the unit rejected the calibration command "
                      f"({name.lower().replace('_', ' ')})")
            return

    async def _noise_behind_moved(self, slot: UnitSlot) -> MeasuredValue | None:
        """The failing noise measurement when the rejected captures' own samples explain the rejections."""
        moved = [w for w in slot.windows if w.kind == "calibrate" and w.result == CalResult.MOVED][-2:]
        await self._wait_for_ticks({slot.slot: moved[-1].last_tick})
        if not slot.active:
            return None
        return analysis.noise_behind_rejections(self.recording(slot), moved, self.e.plan.limits)

    async def _write_case_cal(self, slot: UnitSlot) -> None:
        """After the firmware's pass 2: the host's case-frame gravity matrix from the same captures and the
        model's true orientations, written to the unit's RAM (so verification sees it and SAVE stores it) and
        read back."""
        last = max(w.last_tick for w in slot.windows if w.kind == "calibrate")
        await self._wait_for_ticks({slot.slot: last})
        drv = slot.driver
        slot.unit_cal = _values(await drv.get_cal(0))  # the firmware's own set, fixture frame
        self._emit(slot, "calibration", [{"which": "unit", **slot.unit_cal}])
        rec = self.recording(slot)
        try:
            g = await self._off_loop(analysis.case_gravity_matrix, rec)
        except (ValueError, KeyError, np.linalg.LinAlgError) as exc:
            # failed after judging, so a reason the analysis finds (a lost capture, say) is the one that counts
            slot.case_error = f"the case-frame gravity matrix cannot be computed: {exc}"
            return
        want = {**slot.unit_cal, "accel_matrix": g}
        await drv.unlock()
        await drv.set_cal(want)
        back = _values(await drv.get_cal(0))
        if not all(np.array_equal(np.asarray(back[k], dtype=np.float32), np.asarray(v, dtype=np.float32))
                   for k, v in want.items()):
            slot.fail(Outcome.FAIL, "CASE_FRAME", "the unit did not take the case-frame calibration "
                      "(read back differs from what was written)")
            return
        slot.written_cal = back
        st = await drv.status()
        slot.cal_written_tick = drv.samples.unwrap(st.tick)
        self._emit(slot, "calibration", [{"which": "case", **back}])

    async def _off_loop(self, fn: Callable[..., _T], *args: object) -> _T:
        """Seconds of numpy in the analysis worker (in a thread its GIL would starve the other units' links).
        Held like the judging's analysis: the host's computing takes no simulated time, or a simulated world
        would run on meanwhile by the host's load (at load 10, up to 3 % of the cycle)."""
        with hold(self.e.clock, max_wall_s=ANALYSIS_HOLD_WALL_S):
            if self._pool is not None:
                try:
                    return await asyncio.get_running_loop().run_in_executor(self._pool, fn, *args)
                except BrokenProcessPool as exc:
                    log.warning("analysis worker unusable (%s); analysing in a thread", exc)
                    _discard_shared_pool(self._pool)
                    self._pool = None
            return await asyncio.to_thread(fn, *args)


def _pass2_complete(slot: UnitSlot) -> bool:
    ok = [w for w in slot.windows if w.kind == "calibrate" and w.phase == "face-pass2"
          and w.result in (None, int(CalResult.OK))]
    return len(ok) >= len(FACES)
