"""`station demo`: a simulated bay of 8 units, the station service, the SQLite store and the dashboard on
http://127.0.0.1:8080, in one process, calibrating batch after batch so the pages stay alive.

It creates the four demo users (and a station account) with fresh passwords each start and prints them."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import secrets
import signal
import sys
from pathlib import Path

log = logging.getLogger(__name__)

DEMO_USERS = {"admin": "admin", "olga": "operator", "tom": "technician", "quinn": "quality"}


def add_parser(sub) -> None:
    d = sub.add_parser("demo", help="a simulated bay, the station and the dashboard, calibrating without end")
    d.add_argument("--speed", type=float, default=5.0, help="simulated seconds per wall second at most (1 = real time)")
    d.add_argument("--host", default="127.0.0.1")
    d.add_argument("--port", type=int, default=8080)
    d.add_argument("--data-dir", default="var/demo")
    d.add_argument("--units", type=int, default=8, choices=range(1, 9), metavar="1..8")
    d.add_argument("--rest", type=float, default=15.0,
                   help="wall seconds the bay rests between automatic batches (time to start one by hand)")
    d.add_argument("--no-feed", action="store_true", help="no automatic batches: runs start from the pages")
    d.add_argument("--ideal-fixture", action="store_true",
                   help="an ideal fixture (exact axes, a level base) instead of the realistic one, which the demo "
                        "characterises once at its first start")
    d.add_argument("--keep-mb", type=float, default=200.0,
                   help="the recordings' retention cap: the oldest are removed (audited) past this many MB")
    d.add_argument("--recipe", default=str(Path(__file__).resolve().parents[2] / "recipes/nt-ars-standard.toml"))
    d.set_defaults(func=demo_command)


def demo_command(args) -> int:
    if args.speed < 1:
        print("station: --speed must be >= 1", file=sys.stderr)
        return 2
    try:
        return asyncio.run(run_demo(args))
    except KeyboardInterrupt:
        return 130


def demo_users(store, passwords) -> dict[str, str]:
    """Fresh passwords for the demo users (created on first start), printed for the person at the desk."""
    creds = {}
    for name, role in DEMO_USERS.items():
        pw = secrets.token_urlsafe(9)
        if store.get_user(name) is None:
            store.create_user(name, role, passwords.hash(pw), actor="demo")
        else:
            store.set_password_hash(name, passwords.hash(pw), actor="demo")
        creds[name] = pw
    return creds


def station_token(store) -> str:
    if store.get_user("demo-station") is None:
        # a station account bound to the demo's station; "!" is no argon2 hash: no password login
        store.create_user("demo-station", "station", "!", actor="demo", station="demo-station")
    return store.create_api_token("demo-station", "demo station service", actor="demo")


async def run_demo(args, ready=None) -> int:
    import uvicorn

    from db.batches import BatchQueue
    from db.policy import Policy
    from db.store import RecordStore
    from station.cli.serve import start_sim_bay
    from station.recipes.compiler import compile_recipe
    from station.service.config import (
        BayConfig,
        DashboardSection,
        QueueSection,
        RetentionSection,
        SimBayConfig,
        StationConfig,
        StationSection,
    )
    from station.service.service import StationService
    from web.app import create_app
    from web.config import WebConfig

    data = Path(args.data_dir).resolve()
    data.mkdir(parents=True, exist_ok=True)
    plan, _ = compile_recipe(args.recipe)
    db_url = f"sqlite:///{data / 'records.sqlite'}"
    from db.signing import HeadPublisher

    store = RecordStore(db_url, policy=Policy(max_attempts={plan.recipe_name: plan.max_attempts}),
                        signer=HeadPublisher.for_station("demo-station", data))
    app = create_app(WebConfig(db_url=db_url, host=args.host, port=args.port, recordings_roots=[data]), store)
    creds = demo_users(store, app.state.passwords)
    from web.serving import server_config

    server = uvicorn.Server(server_config(app, app.state.cfg))  # as `station web`: no proxy's headers believed
    web_task = asyncio.create_task(server.serve(), name="dashboard")
    while not server.started:
        if web_task.done():
            store.close()
            print(f"station: the dashboard could not listen on {args.host}:{args.port}", file=sys.stderr)
            return 1
        await asyncio.sleep(0.05)
    port = server.servers[0].sockets[0].getsockname()[1]
    url = f"http://{args.host}:{port}"
    cfg = StationConfig(
        station=StationSection(name="demo-station", data_dir=data, recipe=Path(args.recipe), speed=args.speed,
                               shutdown_grace_s=0),
        dashboard=DashboardSection(url=url, token=station_token(store), heartbeat_s=1.0),
        queue=QueueSection(),
        # a small cap, checked every minute: the demo records ~19 MB a bay-minute (docs/operations.md)
        retention=RetentionSection(max_total_mb=args.keep_mb, interval_s=60.0),
        bay=[BayConfig(name="bay-1", sim=SimBayConfig(units=args.units, seed=7, defects={str(args.units): "noisy"},
                                                      ideal_fixture=args.ideal_fixture))])
    service = StationService(cfg, writer=store, sim_factory=start_sim_bay)
    # the realistic fixture (sim-7) has no model at the first start: the service characterises it (about 80 s
    # simulated, under a minute of wall time) and stores it in ./var/demo, so later starts go straight on
    print(f"NT-ARS calibration demo: dashboard on {url}; starting the bay", file=sys.stderr, flush=True)
    await service.start()
    _print_banner(url, creds, args)
    feeder = None if args.no_feed else asyncio.create_task(
        _feed(BatchQueue(store), service, args.units, args.rest), name="demo-feeder")
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    if ready is not None:
        ready(url, creds, service)
    await stop.wait()
    print("\nstation: stopping the demo (aborting the cycle in hand, cleaning up)", file=sys.stderr)
    if feeder is not None:
        feeder.cancel()
    await service.shutdown(grace_s=0)
    app.state.hub.close()  # end the live streams, or uvicorn waits for open browsers
    server.should_exit = True
    with contextlib.suppress(Exception):
        await web_task
    store.close()
    return 0


async def _feed(queue, service, units: int, rest_s: float) -> None:
    """Queue a new batch of made-up serials whenever the line's queue is empty and the bay has rested."""
    import time

    n = 0
    stamp = int(time.time()) % 100_000
    while True:
        await asyncio.sleep(1.0)
        bay = next(iter(service.bays.values()))
        rested = time.time() - (bay.last.ended or 0.0) >= rest_s
        if bay.state == "idle" and rested and queue.queued_count() == 0:
            n += 1
            serials = [f"NTD{stamp:05d}{n:03d}{i}" for i in range(1, units + 1)]
            try:
                queue.submit(serials, "demo-feeder", note=f"demo batch {n}")
            except ValueError as exc:
                log.warning("demo feeder: %s", exc)


def _print_banner(url: str, creds: dict[str, str], args) -> None:
    lines = [f"NT-ARS calibration demo: dashboard on {url}  (speed up to {args.speed:g}x, Ctrl-C to stop)",
             "log in as:"]
    lines += [f"  {name:<6} {DEMO_USERS[name]:<11} password {pw}" for name, pw in creds.items()]
    print("\n".join(lines), flush=True)
