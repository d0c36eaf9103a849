"""`station run`: its parser and the checks of its arguments (the plate itself: station/cli/run_plate.py, imported
only once the arguments hold, so that building the parser stays cheap)."""

from __future__ import annotations

import argparse
import asyncio
import os
import sys

from station.cli.env import EXIT_NOT_PASSED, EXIT_USAGE


def add_parser(sub) -> None:
    r = sub.add_parser("run", help="calibrate one plate of units from a recipe")
    r.add_argument("--recipe", required=True, help="recipe TOML file")
    where = r.add_mutually_exclusive_group(required=True)
    where.add_argument("--sim", type=int, metavar="N", help="an in-process simulated bay of N units")
    where.add_argument("--gimbal", metavar="URL", help="tcp://HOST:PORT or rtu:///dev/ttyX?baud=115200")
    r.add_argument("--unit", action="append", default=[], metavar="PORT",
                   help="a unit's serial port (/dev/ttyUSB0, socket://HOST:PORT), once per slot")
    r.add_argument("--serial", action="append", default=[], metavar="SERIAL",
                   help="the scanned serial number of each slot, in slot order (checked against the unit)")
    r.add_argument("--speed", type=float, default=1.0,
                   help="simulator speed; against a separate simulator, scales the station's timeouts and settles")
    r.add_argument("--seed", type=int, default=1, help="--sim: draws the units' errors and serials")
    r.add_argument("--defect", action="append", default=[], metavar="SERIAL=MODE", help="--sim: give a unit a defect")
    r.add_argument("--operator", default=os.environ.get("USER", "operator"))
    r.add_argument("--station", default="station-1", dest="station_name")
    r.add_argument("--bay", default="bay-1")
    r.add_argument("--fixture-id", default=None,
                   help="the fixture's name in the records (default: --gimbal's URL; --sim: sim-K, its fixture seed)")
    r.add_argument("--fixture-model", default=None, metavar="FILE",
                   help="the fixture model (JSON) to calibrate the case frame with, instead of the records store's "
                        "latest for the fixture id; with --sim, 'truth' gives the simulated fixture's own")
    fx = r.add_mutually_exclusive_group()
    fx.add_argument("--fixture-seed", type=int, default=None,
                    help="--sim: the realistic fixture drawn from this seed (level error, offsets, mounts, "
                         "ring-down; default: from --seed); with no model yet it is characterised first")
    fx.add_argument("--ideal-fixture", action="store_true",
                    help="--sim: exact axes and a level base, calibrated with no fixture model")
    r.add_argument("--json", action="store_true", help="print one JSON result instead of tables")
    r.add_argument("--no-records", action="store_true", help="do not write to the records store")
    r.add_argument("--data-dir", default=None, help="where runs and records go (default $STATION_DATA_DIR or ./var)")
    r.add_argument("--db", default=None, help="records store URL (default $STATION_DB, else SQLite in the data dir)")
    r.add_argument("--central", default=os.environ.get("STATION_CENTRAL_DB"), metavar="URL",
                   help="the line's central PostgreSQL: records are written locally first, then forwarded "
                        "(default $STATION_CENTRAL_DB)")
    r.set_defaults(func=cmd_run)


def cmd_run(args: argparse.Namespace) -> int:
    from station.recipes.compiler import compile_recipe
    from station.recipes.errors import RecipeError

    try:
        plan, warnings = compile_recipe(args.recipe)
    except RecipeError as exc:
        print(f"station: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if args.speed < 1.0:
        print("station: --speed must be >= 1", file=sys.stderr)
        return EXIT_USAGE
    if args.gimbal and not args.unit:
        print("station: --gimbal needs at least one --unit PORT", file=sys.stderr)
        return EXIT_USAGE
    if args.gimbal and (problem := _gimbal_problem(args.gimbal)):
        print(f"station: --gimbal {args.gimbal}: {problem}", file=sys.stderr)
        return EXIT_USAGE
    for w in warnings:
        print(f"station: warning: {w}", file=sys.stderr)
    from station.cli.run_plate import run_command
    from station.devices.gimbal_profile import GimbalError

    try:
        return asyncio.run(run_command(args, plan))
    except GimbalError as exc:  # the gimbal did not answer at connect: nothing was started or moved
        print(f"station: the gimbal at {args.gimbal} does not answer: {exc}", file=sys.stderr)
        return EXIT_NOT_PASSED


def _gimbal_problem(url: str) -> str | None:
    """What is wrong with a --gimbal URL that can be seen without connecting, or None."""
    from urllib.parse import urlsplit

    from station.devices.gimbal import GimbalDriver

    try:
        GimbalDriver(url)  # parses the URL and nothing else
    except ValueError as exc:
        return str(exc)
    u = urlsplit(url)
    if u.scheme == "rtu" and not os.path.exists(u.netloc + u.path):
        return f"no such serial port {u.netloc + u.path}"
    if u.scheme == "tcp":
        try:
            u.port  # noqa: B018 - raises on a port that is not a number or out of range
        except ValueError as exc:
            return str(exc)
    return None
