"""One bay under the station service: its gimbal and plate, the run in hand, and the status it reports.

A bay takes one plate at a time. `start` loads the plate (on a simulated bay the simulator swaps the units
in, as an operator would), checks every serial against the retest policy, writes the in-flight journal,
runs the plan and stores one record per unit; the status follows the engine's documents as they come.

A gimbal holding an e-stop or an alarm is never cleared by the station on its own: the bay faults and
refuses plates until a technician's `reset`, which is the audited clear (ALARM RESET to the latched axes,
then the drives are read again to say whether the latch really went).

A plate belongs to the operator until she lets go: a plate started by hand, or one she aborted, leaves the
bay `holding` its verdicts and taking no queued work until the plate is cleared (`clear`, or her next start)."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

from station import __version__
from station.devices.gimbal import GimbalDriver
from station.devices.gimbal_profile import AxisStatus, GimbalError, latch_text
from station.engine.plan import Plan
from station.engine.runner import Engine, StationInfo
from station.recipes.words import explain_dict
from station.runs import BayEndpoints, PlateResult, run_plate
from station.service.bay_gates import BayGates
from station.service.fixture_gate import CODES as FIXTURE_CODES
from station.service.fixture_gate import FixtureGate
from station.service.journal import Journal

if TYPE_CHECKING:  # for the checker only: the service opens the records store, the rest is imported where used
    from db.forward import ForwardingStore
    from db.store import RecordStore
    from station.engine.documents import DocumentBus, Subscription
    from station.fixture_use import FixtureUse
    from station.recipes.predict import Prediction

log = logging.getLogger(__name__)


# what the line sees of the engine's own states while a plate runs
_ENGINE_STATES = {"paused": "paused", "stopping": "stopping", "aborting": "stopping", "faulted": "faulted"}


class BayBusy(RuntimeError):
    pass


@dataclass
class ServiceContext:
    station: str
    plan: Plan
    prediction: Prediction
    writer: RecordStore | ForwardingStore
    data_dir: Path
    speed: float
    journal: Journal
    notify: Callable[[], object] | None = None  # called whenever a bay's status changes

    @property
    def store(self) -> RecordStore:
        """The store on this machine: a ForwardingStore's local one (audit events, retest checks and the
        fixture records are local), else the writer itself."""
        # holds: a ForwardingStore's `local` is its RecordStore, and a writer without one is a RecordStore
        return cast("RecordStore", getattr(self.writer, "local", self.writer))


@dataclass
class LastPlate:
    slots: list[dict] = field(default_factory=list)
    exit_status: str | None = None
    reason: str | None = None
    ended: float | None = None
    cycle_s: float | None = None  # on the fixture's clock (the report's sim_seconds)
    expected_s: float | None = None  # that plate's prediction (its plan's settles from the run's fixture model)


# called with the bay and its plate's result (None: the plate failed outside the engine) once a plate ends
OnDone = Callable[["BayController", PlateResult | None], object]


class BayController(BayGates):
    def __init__(self, name: str, ctx: ServiceContext, endpoints: BayEndpoints | None = None, sim: Any = None,
                 plate_size: int = 8, accepts_batch: bool = True, fixture_id: str | None = None) -> None:
        self.name, self.ctx = name, ctx
        self.endpoints = endpoints  # a hardware bay's
        self.sim = sim  # fixtures.bay.SimBay of a simulated bay (swaps the plate in `load`; not imported here)
        self.plate_size, self.accepts_batch = plate_size, accepts_batch
        # a simulated bay's fixture names itself (sim-K: drawn from seed K), so no model is applied to another one
        own_id = getattr(sim, "fixture_id", f"sim-{name}") if sim is not None else name
        self.fixture_id: str = fixture_id or own_id
        self.state = "idle"
        self.engine: Engine | None = None
        self.prediction: Prediction | None = None  # the running plate's: its plan's settles from the run's model
        self.task: asyncio.Task | None = None
        self.serials: list[str | None] = []
        self.operator: str | None = None
        self.batch_id: str | None = None
        self.command_id: str | None = None
        self.alarms: list[dict] = []
        self.last = LastPlate()
        self.changed_at = time.time()
        self.step: dict | None = None
        self.plates_done = 0
        self.fixture_gate: FixtureGate | None = None  # when the bay needs fixture checks
        self.holding = False  # the last plate is the operator's until she clears it: no queued work meanwhile
        self.operator_abort = False  # this plate was aborted by a person (not a fault or a shutdown)
        self._fixture: FixtureUse | None = None  # the plate's fixture model (None: a fixture-frame recipe)

    # ---- control ---------------------------------------------------------------------------------------
    def start(self, serials: Sequence[str | None], operator: str, batch_id: str | None = None,
              on_done: OnDone | None = None, command_id: str | None = None) -> asyncio.Task:
        if self.state == "faulted":
            why = "; ".join(f"{a['code']}: {a['message']}" for a in self.alarms[-3:])
            raise BayBusy(f"{self.name} is faulted ({why}); a technician must reset it before a plate can start")
        if self.state != "idle":
            raise BayBusy(f"{self.name} is {self.state}; a plate can start only when it is idle")
        serials = list(serials)
        if not any(serials):
            raise ValueError("scan at least one serial number")
        if len(serials) > self.plate_size:
            raise ValueError(f"{self.name} holds {self.plate_size} units, got {len(serials)} serial numbers")
        named = [s for s in serials if s]
        if len(set(named)) != len(named):
            raise ValueError("the same serial number is scanned twice")
        refused = self._refused(named)
        if refused:
            raise ValueError("; ".join(refused))
        self._fixture = self.resolve_fixture()  # FixtureModelMissing (a ValueError): refused, nothing moved
        self.serials, self.operator, self.batch_id, self.command_id = serials, operator, batch_id, command_id
        self.last = LastPlate()
        self.holding = self.operator_abort = False  # a new plate is letting go of the last one
        self._set_state("loading")
        self.task = asyncio.create_task(self._run(on_done), name=f"bay-{self.name}")
        return self.task

    def abort(self, reason: str = "aborted by the operator") -> None:
        """A person's abort: the plate ends ABORTED and the bay holds it (the units are never re-queued by
        themselves). A shutdown aborts the engine directly, which is an interruption, not this."""
        if self.engine is None:
            raise BayBusy(f"{self.name} has no run to abort")
        self.operator_abort = True
        self.engine.abort(reason)

    def clear(self) -> None:
        """The operator has unloaded the plate: drop its verdicts and take work again."""
        if self.state not in ("idle", "faulted"):
            raise BayBusy(f"{self.name} is {self.state}; a plate can be cleared only when the bay is idle")
        self.holding = self.operator_abort = False
        self.serials = []
        # the line keeps the last cycle time
        self.last = LastPlate(ended=self.last.ended, cycle_s=self.last.cycle_s, expected_s=self.last.expected_s)
        self._touch()

    def stop(self) -> None:
        if self.engine is None:
            raise BayBusy(f"{self.name} has no run to stop")
        self.engine.stop()

    def pause(self) -> None:
        if self.engine is None:
            raise BayBusy(f"{self.name} has no run to pause")
        self.engine.pause()
        self._touch()

    def resume(self) -> None:
        if self.engine is None:
            raise BayBusy(f"{self.name} has no run to resume")
        self.engine.resume()
        self._touch()

    async def reset(self, operator: str | None = None, reason: str | None = None,
                    command_id: str | None = None) -> str:
        """A technician has looked at the fault: clear the gimbal's latches (ALARM RESET to the latched
        axes only), read the drives again, and take work again only if they really cleared. Every reset
        is an audit event with the drive's registers before and after."""
        if self.state != "faulted":
            raise BayBusy(f"{self.name} is {self.state}, not faulted")
        fixture_alarms = [a for a in self.alarms if a["code"] in FIXTURE_CODES]
        before = after = None
        try:
            async with GimbalDriver(self.gimbal_url(), time_scale=self.ctx.speed) as g:
                before, after = await g.clear_latches()
        except GimbalError as exc:
            self._audit_reset(operator, reason, command_id, before, after, False, f"the gimbal: {exc}")
            raise BayBusy(f"{self.name} stays faulted: cannot read the gimbal: {exc}") from exc
        still = after.latched
        self._audit_reset(operator, reason, command_id, before, after, not still, None)
        if still:
            text = "; ".join(latch_text(a) for a in still)
            self.alarms = [a for a in self.alarms if a["code"] != "GIMBAL_LATCHED"]
            self._fault("GIMBAL_LATCHED", f"still latched after ALARM RESET: {text}")
            raise BayBusy(f"{self.name} stays faulted: the gimbal is still latched after ALARM RESET: {text} "
                          "(is the e-stop button still pressed?)")
        override = self._override_fixture(operator, reason, command_id, fixture_alarms)
        self.alarms = []
        self._set_state("idle")
        cleared = [a.axis for a in before.latched]
        return (f"reset {self.name}: cleared {' and '.join(cleared)} (drives read clear again)" if cleared
                else f"reset {self.name}: the gimbal held no latch") + override

    def gimbal_url(self) -> str:
        if self.sim is not None:
            m = self.sim.endpoints()["modbus"]
            return f"tcp://{m['host']}:{m['port']}"
        return self._hardware().gimbal_url

    def _hardware(self) -> BayEndpoints:
        if self.endpoints is None:  # StationService gives every bay a simulator or endpoints
            raise RuntimeError(f"{self.name} has neither a simulator nor a gimbal and units")
        return self.endpoints

    def _audit_reset(self, operator, reason, command_id, before, after, cleared: bool, error: str | None) -> None:
        def axes(st) -> list[dict] | None:
            return None if st is None else [_axis(a) for a in st.axes.values()]

        store = self.ctx.store
        try:
            store.record_event(operator or "unknown", "bay.reset", "bays", f"{self.ctx.station}/{self.name}",
                               before={"alarms": [{k: a[k] for k in ("code", "message")} for a in self.alarms],
                                       "gimbal": axes(before)},
                               after={"cleared": cleared, "gimbal": axes(after), "reason": reason,
                                      "command_id": command_id, "error": error})
        except Exception:  # the reset's outcome still reaches the dashboard in the ack
            log.exception("bay %s: could not record the reset's audit event", self.name)

    # ---- the plate -------------------------------------------------------------------------------------
    def _refused(self, serials: list[str]) -> list[str]:
        store = self.ctx.store
        out = []
        for serial in serials:
            try:
                store.check_can_test(serial, self.ctx.plan.recipe_name)
            except Exception as exc:  # SerialNumberError, RetestLimitError: each says what and why
                out.append(str(exc))
        return out

    async def _load(self) -> BayEndpoints:
        named = [s for s in self.serials if s]
        if self.sim is not None:
            await self.sim.replace_plate(named)
            ep = self.sim.endpoints()
            return BayEndpoints(f"tcp://{ep['modbus']['host']}:{ep['modbus']['port']}",
                                [u["port"] for u in ep["units"]], [u["serial"] for u in ep["units"]])
        # hardware: slot i is port i; empty slots are left out of the run
        hw = self._hardware()
        pairs = [(p, s) for p, s in zip(hw.unit_ports, self.serials, strict=False) if s]
        return BayEndpoints(hw.gimbal_url, [p for p, _ in pairs], [s for _, s in pairs])

    async def _run(self, on_done: OnDone | None) -> None:
        plan, ctx = self.ctx.plan, self.ctx
        plate_id = str(uuid.uuid4())
        info = StationInfo(ctx.station, self.name, self.operator or "unknown", self.fixture_id, __version__)
        entry = {"plate_id": plate_id, "station": ctx.station, "bay": self.name, "serials": self.serials,
                 "operator": info.operator, "recipe_name": plan.recipe_name, "recipe_version": plan.recipe_version,
                 "recipe_sha256": plan.recipe_sha256, "software_version": __version__,
                 "fixture_id": self.fixture_id, "started": time.time(), "batch_id": self.batch_id,
                 "command_id": self.command_id, "sim": self.sim is not None,
                 "ports": list(self.endpoints.unit_ports) if self.endpoints is not None else []}
        result = None
        try:
            ctx.journal.begin(self.name, entry)  # before anything moves
            endpoints = await self._load()
            self._set_state("running")
            result = await run_plate(plan, endpoints, info, ctx.data_dir, ctx.writer, time_scale=ctx.speed,
                                     observers=[self._observer], on_engine=self._on_engine,
                                     clock=self.sim.clock if self.sim is not None else None, fixture=self._fixture)
            ctx.journal.end(self.name)  # the records are stored (or queued for the central store)
            self._finished(result)
        except Exception as exc:
            log.exception("bay %s: the plate failed outside the engine", self.name)
            self._fault("BAY_FAILED", f"{type(exc).__name__}: {exc}")
            # the journal stays: the next start records these units as interrupted
        finally:
            self.engine = None
            self.prediction = None
            self.step = None
            self.plates_done += 1
            # a hand-started plate, or any plate a person aborted, stays hers until she clears it
            self.holding = self.operator_abort or self.batch_id is None
            if self.state not in ("faulted",):
                self._set_state("idle")
            if on_done is not None:
                with contextlib.suppress(Exception):
                    on_done(self, result)

    def _on_engine(self, engine: Engine) -> None:
        self.engine = engine
        if engine.plan is not self.ctx.plan:  # run_plate resolved the model settles: progress by those seconds
            from station.recipes.predict import predict

            self.prediction = predict(engine.plan)
        self.ctx.journal.update(self.name, run_uid=engine.run_uid)

    def _observer(self, bus: DocumentBus) -> asyncio.Task:
        sub = bus.subscribe(f"status-{self.name}", maxsize=500)
        return asyncio.create_task(self._follow(sub), name=f"status-{self.name}")

    async def _follow(self, sub: Subscription) -> None:
        steps = self.ctx.plan.steps
        async for doc in sub:
            if doc.kind == "event_page" and doc.descriptor == "steps":
                i = int(doc.data["index"][-1])
                self.step = {"index": i, "count": len(steps), "label": str(doc.data["label"][-1])[:200]}
                self._touch()
            elif doc.kind == "event_page" and (doc.descriptor == "engine" or doc.descriptor.endswith("/result")):
                self._touch()

    def _finished(self, result: PlateResult) -> None:
        rep = result.report
        self.last = LastPlate(
            [{"slot": i + 1, "serial": s.serial or s.expected_serial, "outcome": str(s.outcome) if s.outcome else None,
              "failure_code": s.failure_code, "reason": s.failure_message, "run_id": str(result.run_ids[s.slot]),
              **explain_dict(s.failure_code, s.measurements)}
             for i, s in enumerate(rep.slots)], rep.exit_status, rep.reason, time.time(),
            round(rep.sim_seconds, 2), round((self.prediction or self.ctx.prediction).total, 2))
        if rep.exit_status == "error":
            self._fault("RUN_ERROR", rep.reason)
        elif any(s.failure_code == "ESTOP" for s in rep.slots):
            # the fixture was e-stopped: it stays out of the batch until a technician resets the bay
            self._fault("ESTOP", rep.reason)

    def _fault(self, code: str, message: str) -> None:
        self.alarms.append({"code": code[:64], "message": message[:500], "since": time.time(), "severity": "fault",
                            **explain_dict(code)})
        self._set_state("faulted")

    # ---- status ----------------------------------------------------------------------------------------
    def _set_state(self, state: str) -> None:
        self.state = state
        self._touch()

    def _touch(self) -> None:
        self.changed_at = time.time()
        if self.ctx.notify is not None:
            self.ctx.notify()

    def status(self) -> dict:
        e = self.engine
        pred = self.prediction if e is not None and self.prediction is not None else self.ctx.prediction
        elapsed = e.now() if e is not None else None
        progress = 0.0
        if self.step is not None and pred.total > 0:
            progress = min(1.0, sum(pred.step_seconds[: self.step["index"]]) / pred.total)
        if e is not None:
            slots = [{"slot": i + 1, "serial": s.serial or s.expected_serial,
                      "outcome": str(s.outcome) if s.outcome else None, "failure_code": s.failure_code,
                      "reason": s.failure_message, **explain_dict(s.failure_code, s.measurements)}
                     for i, s in enumerate(e.slots)]
        elif self.last.slots and self.state in ("idle", "faulted"):
            slots = self.last.slots
        else:
            slots = [{"slot": i + 1, "serial": s} for i, s in enumerate(self.serials) if s]
        state = self.state
        if e is not None and state == "running":
            state = _ENGINE_STATES.get(e.sm.state.value, state)
        return {"bay": self.name, "state": state, "run_uid": e.run_uid if e is not None else None,
                "recipe": self.ctx.plan.recipe_name, "operator": self.operator, "step": self.step,
                "progress": round(progress, 4), "elapsed_s": round(elapsed, 2) if elapsed is not None else None,
                "expected_s": round(pred.total, 2), "last_cycle_s": self.last.cycle_s,
                "last_expected_s": self.last.expected_s, "slots": slots,
                "alarms": list(self.alarms)[-50:],
                "changed_at": self.changed_at, "plate_size": self.plate_size,
                "holding": self.holding, "last_exit": self.last.exit_status if e is None else None,
                "fixture_id": self.fixture_id, "fixture_check": self.fixture_gate is not None,
                "accepts_batch": self.accepts_batch and self.state == "idle" and not self.holding}


def _axis(a: AxisStatus) -> dict:
    return {"axis": a.axis, "status_word": a.status_word, "alarm_code": a.alarm_code, "alarm_name": a.alarm_name,
            "estop": a.estop, "enabled": a.enabled}
