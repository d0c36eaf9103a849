"""`station run`: one plate, on a simulated bay in this process or on hardware (or a separate simulator)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import signal
import sys
import time
import uuid
from typing import TYPE_CHECKING

from station import __version__
from station.cli.env import EXIT_NOT_PASSED, EXIT_OK, EXIT_USAGE, data_dir, db_url
from station.engine.runner import StationInfo
from station.progress import progress_observer
from station.recipes.words import explain_dict
from station.results import Outcome
from station.runs import BayEndpoints, PlateResult, hurry, run_plate
from station.service.journal import Journal, JournalBusy, recover

if TYPE_CHECKING:
    from db.forward import ForwardingStore
    from db.store import RecordStore


async def run_command(args, plan) -> int:
    writer: RecordStore | ForwardingStore | None = None
    if not args.no_records:
        from db.forward import ForwardingStore
        from db.policy import Policy
        from db.signing import HeadPublisher
        from db.store import RecordStore

        policy = Policy(max_attempts={plan.recipe_name: plan.max_attempts})  # the recipe's retest policy
        signer = HeadPublisher.for_station(args.station_name, data_dir(args))  # every run's head, signed
        # local first, always; the central store gets it when it can (store-and-forward)
        writer = (ForwardingStore(db_url(args), args.central, policy=policy, signer=signer) if args.central
                  else RecordStore(db_url(args), policy=policy, signer=signer))
    journal = Journal(data_dir(args) / "inflight")
    try:
        # before anything else: a plate the last process did not finish gets its records, its units a reboot
        for line in await recover(journal, writer, data_dir(args) / "runs"):
            print(f"station: {line}", file=sys.stderr)
        refused = _refused_serials(writer, list(args.serial), plan.recipe_name) if writer is not None else []
    except Exception as exc:
        refused = [f"could not record the interrupted plate in {journal.dir}: {exc}"]
    if refused:
        if writer is not None:
            writer.close()
        for line in refused:
            print(f"station: {line}", file=sys.stderr)
        return EXIT_USAGE
    sim = None
    ctl = _Control(journal, args.bay)
    try:
        with ctl.signals():
            settings = None
            try:
                if args.sim is not None:
                    settings = _sim_settings(args)
                fixture_id = args.fixture_id or (settings.fixture_id() if settings is not None else args.gimbal)
                fixture = await _fixture_use(args, plan, settings, fixture_id, writer)
                if settings is not None:
                    sim, endpoints = await _start_sim(settings)
                    if args.fixture_model == "truth" and fixture is not None:
                        fixture = _truth(sim)
                else:
                    endpoints = BayEndpoints(args.gimbal, list(args.unit), list(args.serial))
            except ValueError as exc:  # FixtureModelMissing too: one line naming `station fixture characterise`
                print(f"station: {exc}", file=sys.stderr)
                return EXIT_USAGE
            if ctl.signals_seen:
                print("station: interrupted before anything moved", file=sys.stderr)
                return 130
            from station.cli.gimbal import latch_refusal

            refusal = await latch_refusal(endpoints.gimbal_url, args.speed)  # a latch is a person's to clear
            if refusal:
                print(f"station: {refusal}", file=sys.stderr)
                return EXIT_USAGE
            info = StationInfo(args.station_name, args.bay, args.operator, fixture_id, __version__)
            try:
                journal.begin(args.bay, _journal_entry(plan, info, endpoints, sim is not None, writer is not None))
            except JournalBusy as exc:
                print(f"station: {exc}", file=sys.stderr)
                return EXIT_USAGE
            observers = [ctl.observer] + ([] if args.json else [progress_observer(plan, sys.stderr)])
            wall0 = time.monotonic()
            result = await ctl.run(plan, endpoints, info, data_dir(args), writer, args.speed, observers,
                                  sim.clock if sim is not None else None, fixture)
            wall = time.monotonic() - wall0
    finally:
        if sim is not None:
            await sim.stop()
        if writer is not None:
            from db.forward import ForwardingStore

            if isinstance(writer, ForwardingStore):
                writer.close(flush_timeout=5.0)  # give the forwarder a moment; what is left waits for next time
            else:
                writer.close()
    summary = summarize(result, wall)
    if args.json:
        print(json.dumps(summary, indent=1, default=str))
    else:
        print_summary(summary)
    passed = all(u["outcome"] == Outcome.PASS for u in summary["units"])
    return EXIT_OK if passed and summary["units"] else EXIT_NOT_PASSED


def _refused_serials(writer, serials: list[str], recipe: str) -> list[str]:
    """Scanned serials that are malformed or have used up their attempts: refused before anything moves."""
    store = getattr(writer, "local", writer)
    out = []
    for serial in serials:
        try:
            store.check_can_test(serial, recipe)
        except Exception as exc:  # SerialNumberError, RetestLimitError: both say what and why
            out.append(str(exc))
    return out


async def _fixture_use(args, plan, settings, fixture_id: str, writer):
    """The fixture model of a case-frame run (None for a fixture-frame one), before anything starts:
    --fixture-model FILE; 'truth' (--sim: the simulated fixture's own, once the bay is up); an ideal simulated
    fixture needs none; else the records store's latest for the fixture id. With none, a simulated bay's fixture
    is characterised now (and stored); a hardware bay is refused (FixtureModelMissing, a ValueError)."""
    from station.fixture_use import FixtureModelMissing, FixtureUse, from_file, resolve

    given = args.fixture_model
    if given == "truth":
        if settings is None:
            raise ValueError("--fixture-model: 'truth' is only known of a simulated bay (--sim)")
        return None if plan.settings.get("calibration_frame") != "case" else FixtureUse()  # replaced once it runs
    use = None
    if given is not None:
        try:
            use = from_file(given)
        except ValueError as exc:
            raise ValueError(f"--fixture-model: {exc}") from None
    elif settings is not None and settings.ideal():
        use = FixtureUse()  # an ideal fixture: its case frame is the nominal one
    store = getattr(writer, "local", writer)
    try:
        return resolve(plan, fixture_id, store, use, range(args.sim if settings is not None else len(args.unit)))
    except FixtureModelMissing as exc:
        if settings is None:
            raise ValueError(f"{exc}, or give --fixture-model FILE") from None
    from station.fixture_auto import characterise_sim_fixture

    return await characterise_sim_fixture(settings, fixture_id, store, data_dir(args), args.operator,
                                          say=lambda line: print(f"station: {line}", file=sys.stderr, flush=True))


def _truth(sim):
    from station.fixture_use import from_sim_truth

    return from_sim_truth(sim.fixture.truth())


def _sim_settings(args):
    from fixtures.bay import BaySettings  # the simulator is imported only when asked for
    from fixtures.cli import parse_defects

    if not 1 <= args.sim <= 8:
        raise ValueError("--sim takes 1 to 8 units")
    try:
        defects = parse_defects(args.defect)
    except Exception as exc:
        raise ValueError(str(exc)) from exc
    return BaySettings(units=args.sim, speed=args.speed, seed=args.seed, defects=defects, modbus_port=0,
                       serials=list(args.serial) or None, fixture_seed=args.fixture_seed,
                       ideal_fixture=True if args.ideal_fixture else None)


async def _start_sim(settings):
    from fixtures.bay import SimBay  # the simulator is imported only when asked for

    bay = await SimBay(settings).start()
    ep = bay.endpoints()
    return bay, BayEndpoints(f"tcp://{ep['modbus']['host']}:{ep['modbus']['port']}",
                             [u["port"] for u in ep["units"]], [u["serial"] for u in ep["units"]])


def _journal_entry(plan, info: StationInfo, endpoints: BayEndpoints, sim: bool, record: bool) -> dict:
    serials = [endpoints.serials[i] if i < len(endpoints.serials) else None for i in range(len(endpoints.unit_ports))]
    return {"plate_id": str(uuid.uuid4()), "station": info.station, "bay": info.bay, "serials": serials,
            "ports": list(endpoints.unit_ports), "sim": sim, "record": record, "operator": info.operator,
            "recipe_name": plan.recipe_name, "recipe_version": plan.recipe_version,
            "recipe_sha256": plan.recipe_sha256, "software_version": __version__, "fixture_id": info.fixture_id,
            "started": time.time(), "command": "station run"}


class _Control:
    """Ctrl-C and SIGTERM, and the journal, around one `station run`. The first signal aborts the run (the
    engine parks the gimbal and restores the units); the second makes it hurry (no parking: the gimbal stops
    where it is; the units are still restored and recorded); later ones only say what it is waiting for."""

    def __init__(self, journal: Journal, bay: str) -> None:
        self.journal, self.bay = journal, bay
        self.engine = None
        self.started = False  # the engine has begun: from here on a failure leaves the journal for next time
        self.signals_seen = 0
        self._hurry: asyncio.Task | None = None

    @contextlib.contextmanager
    def signals(self):
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, self.on_signal)
        try:
            yield
        finally:
            for sig in (signal.SIGINT, signal.SIGTERM):
                with contextlib.suppress(Exception):
                    loop.remove_signal_handler(sig)

    def on_signal(self) -> None:
        self.signals_seen += 1
        if self.signals_seen == 1:
            print("\nstation: aborting (cleaning up; Ctrl-C again to hurry)", file=sys.stderr)
            if self.engine is not None:
                self.engine.abort("interrupted by Ctrl-C")
        elif self.signals_seen == 2 and self.engine is not None:
            print("station: hurrying: the gimbal stops where it is (not parked); the units are still restored "
                  "and recorded", file=sys.stderr)
            self._hurry = asyncio.ensure_future(hurry(self.engine))
        elif self.engine is not None:
            print("station: still restoring the units and writing the records (a few seconds); a kill now "
                  "leaves them to the next start", file=sys.stderr)

    def on_engine(self, engine) -> None:
        self.engine = engine
        self.journal.update(self.bay, run_uid=engine.run_uid)
        if self.signals_seen:
            engine.abort("interrupted by Ctrl-C")

    def observer(self, bus) -> asyncio.Task:
        return asyncio.create_task(self._follow(bus, bus.subscribe("journal")), name="journal")

    async def _follow(self, bus, sub) -> None:
        async for doc in sub:
            self.started = True
            if doc.kind == "event_page" and doc.descriptor == "steps" and self.engine is not None:
                # every unit has identified: the journal names each, so a killed run records each
                self.journal.update(self.bay, serials=[s.serial or s.expected_serial for s in self.engine.slots])
                break
        bus.unsubscribe(sub)  # the samples that follow are not the journal's business

    async def run(self, plan, endpoints, info, data_dir, writer, speed, observers, clock=None,
                  fixture=None) -> PlateResult:
        try:
            result = await run_plate(plan, endpoints, info, data_dir, writer, time_scale=speed,
                                     observers=observers, on_engine=self.on_engine, clock=clock, fixture=fixture)
        except BaseException:
            if not self.started:
                self.journal.end(self.bay)  # nothing moved and no unit was touched: no attempt to record
            raise
        if self._hurry is not None:
            with contextlib.suppress(Exception):
                await self._hurry
        unrestored = [s for s in result.report.slots if any(n.startswith("cleanup failed") for n in s.notes)]
        if unrestored:  # recorded, but their RAM may still differ from NVM: the next start reboots them
            self.journal.update(self.bay, recorded=True, ports=[s.port for s in unrestored],
                                serials=[s.serial or s.expected_serial for s in unrestored])
            self.journal.release(self.bay)
        else:
            self.journal.end(self.bay)
        return result


def summarize(result: PlateResult, wall_s: float) -> dict:
    rep = result.report
    units = []
    for s in rep.slots:
        units.append({
            "slot": s.slot + 1, "serial": s.serial or s.expected_serial, "port": s.port,
            "outcome": str(s.outcome), "failure_code": s.failure_code, "failure_message": s.failure_message,
            **explain_dict(s.failure_code, s.measurements),
            "run_id": str(result.run_ids[s.slot]),
            "parameters": {f"{p.source}:{p.name}": {"value": p.value, "sigma": p.sigma, "unit": p.unit}
                           for p in s.parameters},
            "measurements": [m.to_dict() for m in s.measurements], "notes": s.notes})
    return {"run_uid": rep.run_uid, "exit_status": rep.exit_status, "reason": rep.reason,
            "cycle_time_s": round(rep.sim_seconds, 3), "wall_time_s": round(wall_s, 3),
            "mcap": str(result.mcap_path), "mcap_sha256": result.mcap_sha256, "units": units,
            "stored": [s.model_dump(mode="json") for s in result.stored]}


def print_summary(summary: dict) -> None:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    con = Console()
    t = Table(title=f"run {summary['run_uid'][:8]} — {summary['exit_status']} — cycle {summary['cycle_time_s']:.1f} s")
    for col in ("slot", "serial", "outcome", "reason"):
        t.add_column(col)
    for u in summary["units"]:
        style = "bold" if u["outcome"] == "PASS" else "bold reverse"
        # plain words first (station.recipes.words), then the station's own code and message for a technician
        said = f"{u['plain']} — {u['action']}" if u.get("plain") else ""
        code, msg = u["failure_code"] or "", u["failure_message"] or ""
        detail = msg if msg.startswith(code) else f"{code}: {msg}" if msg else code
        t.add_row(str(u["slot"]), u["serial"] or "?", f"[{style}]{u['outcome']}[/]",
                  escape(said) + (f"\n[dim]{escape(detail)}[/]" if detail else ""))
    con.print(t)
    con.print(f"recording: {summary['mcap']}")
