"""`station run`: one plate, on a simulated bay in this process or on hardware (or a separate simulator)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import signal
import sys
import time

from station import __version__
from station.engine.runner import StationInfo
from station.progress import progress_observer
from station.results import Outcome
from station.runs import BayEndpoints, PlateResult, run_plate


async def run_command(args, plan) -> int:
    from station.cli import EXIT_NOT_PASSED, EXIT_OK, EXIT_USAGE, data_dir, db_url

    writer = None
    if not args.no_records:
        from db.forward import ForwardingStore
        from db.policy import Policy
        from db.store import RecordStore

        policy = Policy(max_attempts={plan.recipe_name: plan.max_attempts})  # the recipe's retest policy
        # local first, always; the central store gets it when it can (store-and-forward)
        writer = (ForwardingStore(db_url(args), args.central, policy=policy) if args.central
                  else RecordStore(db_url(args), policy=policy))
        refused = _refused_serials(writer, list(args.serial), plan.recipe_name)
        if refused:
            writer.close()
            for line in refused:
                print(f"station: {line}", file=sys.stderr)
            return EXIT_USAGE
    sim = None
    try:
        if args.sim is not None:
            try:
                sim, endpoints = await _start_sim(args)
            except ValueError as exc:
                print(f"station: {exc}", file=sys.stderr)
                return EXIT_USAGE
        else:
            endpoints = BayEndpoints(args.gimbal, list(args.unit), list(args.serial))
        info = StationInfo(args.station_name, args.bay, args.operator,
                           args.fixture_id or ("sim-bay" if sim else args.gimbal), __version__)
        observers = [] if args.json else [progress_observer(plan, sys.stderr)]
        wall0 = time.monotonic()
        result = await _run_with_signals(plan, endpoints, info, data_dir(args), writer, args.speed, observers,
                                         sim.clock if sim is not None else None)
        wall = time.monotonic() - wall0
    finally:
        if sim is not None:
            await sim.stop()
        if writer is not None:
            if args.central:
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


async def _start_sim(args):
    from fixtures.bay import BaySettings, SimBay  # the simulator is imported only when asked for
    from fixtures.cli import parse_defects

    if not 1 <= args.sim <= 8:
        raise ValueError("--sim takes 1 to 8 units")
    try:
        defects = parse_defects(args.defect)
    except Exception as exc:
        raise ValueError(str(exc)) from exc
    settings = BaySettings(units=args.sim, speed=args.speed, seed=args.seed, defects=defects, modbus_port=0,
                           serials=list(args.serial) or None)
    bay = await SimBay(settings).start()
    ep = bay.endpoints()
    return bay, BayEndpoints(f"tcp://{ep['modbus']['host']}:{ep['modbus']['port']}",
                             [u["port"] for u in ep["units"]], [u["serial"] for u in ep["units"]])


async def _run_with_signals(plan, endpoints, info, data_dir, writer, speed, observers, clock=None) -> PlateResult:
    loop = asyncio.get_running_loop()
    holder: dict = {}
    task = asyncio.current_task()

    def on_sigint() -> None:
        engine = holder.get("engine")
        if engine is None or holder.get("aborting"):
            task.cancel()  # a second Ctrl-C: stop waiting for a clean end (cleanup still runs)
            return
        holder["aborting"] = True
        print("\nstation: aborting (cleaning up; Ctrl-C again to hurry)", file=sys.stderr)
        engine.abort("interrupted by Ctrl-C")

    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, on_sigint)
    try:
        return await run_plate(plan, endpoints, info, data_dir, writer, time_scale=speed, observers=observers,
                               on_engine=lambda e: holder.update(engine=e), clock=clock)
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(Exception):
                loop.remove_signal_handler(sig)


def summarize(result: PlateResult, wall_s: float) -> dict:
    rep = result.report
    units = []
    for s in rep.slots:
        units.append({
            "slot": s.slot + 1, "serial": s.serial or s.expected_serial, "port": s.port,
            "outcome": str(s.outcome), "failure_code": s.failure_code, "failure_message": s.failure_message,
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
    from rich.table import Table

    con = Console()
    t = Table(title=f"run {summary['run_uid'][:8]} — {summary['exit_status']} — cycle {summary['cycle_time_s']:.1f} s")
    for col in ("slot", "serial", "outcome", "reason"):
        t.add_column(col)
    for u in summary["units"]:
        style = "bold" if u["outcome"] == "PASS" else "bold reverse"
        t.add_row(str(u["slot"]), u["serial"] or "?", f"[{style}]{u['outcome']}[/]",
                  f"{u['failure_code'] or ''} {u['failure_message'] or ''}".strip())
    con.print(t)
    con.print(f"recording: {summary['mcap']}")
