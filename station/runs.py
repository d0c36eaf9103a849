"""One plate run end to end: drivers, engine, MCAP recorder, progress, records. The CLI and the station
service call `run_plate`; nothing here knows whether the bay is simulated."""

from __future__ import annotations

import asyncio
import contextlib
import datetime as dt
import logging
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from station import __version__
from station.clock import TickClock, WallClock
from station.devices.gimbal import GimbalDriver
from station.devices.gimbal_profile import MoveInterrupted
from station.devices.unit import UnitDriver
from station.engine.documents import DocumentBus
from station.engine.plan import Plan, resolve_settles
from station.engine.runner import Engine, RunReport, StationInfo
from station.engine.slots import UnitSlot
from station.recording.writer import McapRecorder

if TYPE_CHECKING:
    from station.calib.fixture import FixtureModel

log = logging.getLogger(__name__)


@dataclass
class BayEndpoints:
    gimbal_url: str  # tcp://host:port or rtu:///dev/ttyX
    unit_ports: list[str]
    serials: list[str | None] = field(default_factory=list)  # what the operator scanned, per slot


@dataclass
class PlateResult:
    report: RunReport
    mcap_path: Path
    mcap_sha256: str | None
    mcap_size: int | None
    run_ids: dict[int, uuid.UUID]  # per slot: the record's id
    stored: list = field(default_factory=list)  # the records store's acknowledgements


class RunGimbal(GimbalDriver):
    """The run's gimbal driver: once hurried (a second Ctrl-C) it starts no new move, so the engine's cleanup
    skips parking and goes straight on to restoring the units."""

    hurried = False
    compensate: FixtureModel | None = None  # absolute poses go out through its command()

    async def move(self, outer=None, inner=None, *, relative: bool = False, **kw):
        # a pose of the plate (Rx(outer)·Ry(inner)) becomes the encoder angles that make it on this fixture:
        # encoder offsets and level error compensated as far as two axes can (docs/calibration-math.md)
        if self.compensate is not None and outer is not None and inner is not None and not relative:
            outer, inner = self.compensate.command(outer, inner)
        return await super().move(outer, inner, relative=relative, **kw)

    async def move_axes(self, targets, **kw):
        if self.hurried:
            raise MoveInterrupted("not parked: the operator asked to hurry (the gimbal stays where it stopped)")
        return await super().move_axes(targets, **kw)


async def hurry(engine: Engine) -> None:
    """End a run that is already aborting as fast as is safe: the gimbal stops where it is and is not parked;
    the units are still rebooted to their stored calibration and every unit still gets its record."""
    gimbal = engine.gimbal
    if isinstance(gimbal, RunGimbal):
        gimbal.hurried = True
    reason = engine.interrupter.reason
    if reason is not None and reason.kind == "estop":
        return  # an e-stopped fixture gets no command at all
    try:
        await gimbal.stop()  # ends the park move if it has begun (its wait then raises MoveInterrupted)
    except Exception as exc:
        log.warning("hurry: could not stop the gimbal: %s", exc)


def _utc(ts: float) -> dt.datetime:
    return dt.datetime.fromtimestamp(ts, dt.UTC)


async def run_plate(plan: Plan, bay: BayEndpoints, info: StationInfo, data_dir: Path, writer=None,
                    time_scale: float = 1.0, observers: list | None = None,
                    on_engine=None, clock=None, fixture=None) -> PlateResult:
    """Run `plan` on one plate. `observers` are callables taking a DocumentBus (e.g. a progress view)
    and returning a task; `on_engine` receives the engine as soon as it exists (for abort/e-stop).
    `clock` (station.clock) is the time of the run: a simulated bay's own clock in its process; by default
    the wall clock, or at `time_scale` > 1 (a separate simulator) the units' tick counters.
    `fixture` (station.fixture_use.FixtureUse) is the fixture model a case-frame calibration uses; None: the
    records store's latest for the fixture id (none there: FixtureModelMissing, before anything moves)."""
    use = _fixture_for(plan, info, writer, fixture, len(bay.unit_ports))  # refuses before anything opens
    bus = DocumentBus()
    runs_dir = data_dir / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    if clock is None:
        clock = WallClock() if time_scale == 1 else TickClock(time_scale, lambda: _ticks(slots))
    gimbal = RunGimbal(bay.gimbal_url, time_scale=time_scale, clock=clock)
    slots = [UnitSlot(i, port, UnitDriver(port, time_scale=time_scale, clock=clock),
                      expected_serial=(bay.serials[i] if i < len(bay.serials) else None) or None)
             for i, port in enumerate(bay.unit_ports)]
    plan = with_model_settles(plan, use or fixture)
    engine = Engine(plan, gimbal, slots, info, bus, time_scale, clock=clock)
    engine.fixture = use
    if engine.fixture is not None and not engine.fixture.ideal:
        gimbal.compensate = engine.fixture.fixture_model()
    mcap_path = runs_dir / f"{stamp}_{info.bay}_{engine.run_uid[:8]}.mcap"
    # samples as columnar blocks (lossless, cheap) plus every 10th as its own message for Foxglove's plots
    recorder = McapRecorder(mcap_path, sample_blocks=True)
    tasks = [asyncio.create_task(recorder.run(bus.subscribe("mcap")), name="mcap")]
    tasks += [obs(bus) for obs in observers or []]
    if on_engine is not None:
        on_engine(engine)
    try:
        await gimbal.connect()
        report = await engine.run()
    finally:
        bus.close()
        for t in tasks:
            with contextlib.suppress(Exception):
                await t
        await gimbal.close()
    result = PlateResult(report, mcap_path, recorder.sha256, recorder.size,
                         {s.slot: uuid.uuid4() for s in slots})
    if recorder.failed:
        log.error("the MCAP recorder failed: %s", recorder.failed)
    if writer is not None:
        for slot in slots:
            if slot.serial or slot.expected_serial:
                version = getattr(engine.fixture, "version", None)
                result.stored.append(writer.write_run(run_record(plan, info, report, slot, result, version)))
    return result


def _ticks(slots: list[UnitSlot]) -> list[int | None]:
    return [getattr(s.driver.samples, "last_tick", None) if s.opened else None for s in slots]


def with_model_settles(plan: Plan, use) -> Plan:
    """`plan` with its model settles (`[motion] settle = "model"`) from the fixture model's ring-down, when the
    run has a model that knows one (station.fixture_use.FixtureUse); else they keep their fixed seconds."""
    if use is None or getattr(use, "ideal", True):
        return plan
    return resolve_settles(plan, use.fixture_model().settle_after)


def _fixture_for(plan: Plan, info: StationInfo, writer, given, slots: int):
    """The model a case-frame plan calibrates with (station.fixture_use.resolve); None for a fixture-frame plan.
    With no model that covers the plate it raises FixtureModelMissing before anything moves: a case-frame
    calibration with an ideal model on a real fixture would be silently wrong."""
    from station.fixture_use import resolve

    return resolve(plan, info.fixture_id, getattr(writer, "local", writer), given, range(slots))


def run_record(plan: Plan, info: StationInfo, report: RunReport, slot: UnitSlot, result: PlateResult,
               fixture_model_version: int | None = None):
    from db.models import Measurement, Parameter, RunRecord

    def finite(v):
        return v if v is None or (v == v and abs(v) != float("inf")) else None

    return RunRecord(
        run_id=result.run_ids[slot.slot], serial=slot.serial or slot.expected_serial, station=info.station,
        bay=info.bay, slot=slot.slot + 1, operator=info.operator, recipe_name=plan.recipe_name,
        recipe_version=plan.recipe_version, recipe_sha256=plan.recipe_sha256,
        software_version=info.software_version or __version__, fixture_id=info.fixture_id,
        fixture_model_version=fixture_model_version, started_at=_utc(report.started), ended_at=_utc(report.ended),
        outcome=str(slot.outcome),
        failure_code=(slot.failure_code or None) and slot.failure_code[:64], failure_message=slot.failure_message,
        mcap_path=str(result.mcap_path), mcap_sha256=result.mcap_sha256, mcap_size=result.mcap_size,
        measurements=[Measurement(name=m.name, value=finite(m.value), unit=m.unit[:32], low=m.low, high=m.high,
                                  outcome=m.outcome) for m in slot.measurements],
        parameters=[Parameter(name=p.name, source=p.source, value=p.value, sigma=finite(p.sigma), unit=p.unit[:32])
                    for p in slot.parameters if finite(p.value) is not None])
