"""`station serve --config station.toml`: run the station service until SIGTERM or Ctrl-C.

The first signal finishes the cycles in hand (up to `shutdown_grace_s`) and then stops; a second one aborts
them at once (cleanup still parks the gimbal and restores the units)."""

from __future__ import annotations

import asyncio
import contextlib
import signal
import sys


def add_parser(sub) -> None:
    s = sub.add_parser("serve", help="run the station service: several bays, fed by the dashboard and a queue")
    s.add_argument("--config", required=True, help="station.toml (see docs/operations.md)")
    s.add_argument("--speed", type=float, default=None, help="override [station] speed (simulated bays)")
    s.add_argument("--grace", type=float, default=None, help="override [station] shutdown_grace_s")
    s.add_argument("--allow-privileged-db", action="store_true",
                   help="run even if the central PostgreSQL login is a superuser or owns the tables (tests only)")
    s.set_defaults(func=serve_command)


def serve_command(args) -> int:
    from station.service.config import ConfigError, load_config

    overrides = {}
    if args.speed is not None:
        overrides["station"] = {"speed": args.speed}
    if args.grace is not None:
        overrides.setdefault("station", {})["shutdown_grace_s"] = args.grace
    if args.allow_privileged_db:
        overrides.setdefault("station", {})["allow_privileged_db"] = True
    try:
        cfg = load_config(args.config, overrides)
        if cfg.dashboard is not None:
            cfg.dashboard.resolve_token()
    except ConfigError as exc:
        print(f"station: {exc}", file=sys.stderr)
        return 2
    return asyncio.run(run_service(cfg))


async def start_sim_bay(name: str, sim_cfg, speed: float):
    from fixtures.bay import BaySettings, SimBay  # only a simulated bay imports the simulator

    settings = BaySettings(units=sim_cfg.units, speed=speed, seed=sim_cfg.seed, defects=dict(sim_cfg.defects),
                           modbus_port=0, transport=sim_cfg.transport, fixture_seed=sim_cfg.fixture_seed,
                           ideal_fixture=True if sim_cfg.ideal_fixture else None)
    return await SimBay(settings).start()


async def run_service(cfg, ready=None) -> int:
    from station.service.service import StationService

    service = StationService(cfg, sim_factory=start_sim_bay)
    loop = asyncio.get_running_loop()
    signals = {"n": 0}

    def on_signal() -> None:
        signals["n"] += 1
        if signals["n"] == 1:
            print("station: shutting down after the cycles in hand (signal again to abort them)", file=sys.stderr)
            service.request_shutdown()
        else:
            for bay in service.bays.values():
                if bay.engine is not None:
                    bay.engine.abort("the station was told to stop now")

    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, on_signal)
    try:
        await service.start()
    except Exception as exc:
        print(f"station: could not start: {exc}", file=sys.stderr)
        with contextlib.suppress(Exception):
            await service.shutdown(grace_s=0)
        return 1
    print(f"station {service.name}: serving {len(service.bays)} bays", file=sys.stderr, flush=True)
    if ready is not None:
        ready(service)
    await service.serve()
    return 0
