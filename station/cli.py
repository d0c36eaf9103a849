"""`station`: run a plate, check a recipe, bench work on one unit, analyze a recording, the records."""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import select
import sys

from station import __version__

# re-exported: the commands' shared exit codes and paths (tests and scripts import them from here too)
from station.cli_env import EXIT_NOT_PASSED, EXIT_OK, EXIT_STDOUT_CLOSED, EXIT_USAGE, data_dir, db_url

__all__ = ["EXIT_NOT_PASSED", "EXIT_OK", "EXIT_STDOUT_CLOSED", "EXIT_USAGE", "build_parser", "data_dir", "db_url",
           "main"]


CORE_COMMANDS = ("run", "recipe", "unit", "analyze")  # their parsers are built here, without other imports


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The whole CLI's parser; for an `argv` that names one of CORE_COMMANDS, only the core commands' (the other
    subcommands' modules import sqlalchemy's, fastapi's and the exports' code: a second of a `station run`'s
    start-up on a loaded machine)."""
    p = argparse.ArgumentParser(prog="station", description=__doc__)
    p.add_argument("--version", action="version", version=f"station {__version__}")
    p.add_argument("-v", "--verbose", action="store_true")
    sub = p.add_subparsers(dest="command", required=True)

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
    _common(r)
    r.set_defaults(func=cmd_run)

    rc = sub.add_parser("recipe", help="recipes")
    rs = rc.add_subparsers(dest="recipe_cmd", required=True)
    chk = rs.add_parser("check", help="validate a recipe and print its plan with the predicted duration")
    chk.add_argument("file")
    chk.add_argument("--json", action="store_true")
    chk.add_argument("--fixture-model", metavar="FILE", default=None,
                     help='predict a settle = "model" recipe with this fixture model\'s ring-down (JSON)')
    chk.set_defaults(func=_recipe_check)

    u = sub.add_parser("unit", help="bench work on one unit")
    u.add_argument("action", choices=("info", "stream", "cal-get", "reset"))
    u.add_argument("--port", required=True)
    u.add_argument("--seconds", type=float, default=2.0, help="stream: how long")
    u.add_argument("--rate", type=int, default=50, help="stream: samples per second")
    u.add_argument("--speed", type=float, default=1.0, help="time scale of a simulated unit")
    u.add_argument("--json", action="store_true")
    u.set_defaults(func=lambda a: _lazy("station.bench", "unit_command")(a))

    an = sub.add_parser("analyze", help="re-compute a run's parameters and measurements from its MCAP file")
    an.add_argument("file")
    an.add_argument("--json", action="store_true")
    an.set_defaults(func=lambda a: _lazy("station.analyze_cmd", "analyze_command")(a.file, a.json))

    if argv is not None and _command(argv) in CORE_COMMANDS:
        return p
    from db.cli import add_records_parser
    from station.gimbal_cli import add_gimbal_parser
    from station.service.cli import add_serve_parser

    add_gimbal_parser(sub)
    from station.fixture_cli import add_fixture_parser

    add_fixture_parser(sub)

    add_records_parser(sub)
    add_serve_parser(sub)
    from station.demo import add_demo_parser
    from station.web_cli import add_web_parsers

    add_demo_parser(sub)
    add_web_parsers(sub)
    return p


def _command(argv: list[str]) -> str | None:
    """The subcommand `argv` names: its first word that is not an option (the top level's take no value)."""
    return next((a for a in argv if not a.startswith("-")), None)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data-dir", default=None, help="where runs and records go (default $STATION_DATA_DIR or ./var)")
    p.add_argument("--db", default=None, help="records store URL (default $STATION_DB, else SQLite in the data dir)")
    p.add_argument("--central", default=os.environ.get("STATION_CENTRAL_DB"), metavar="URL",
                   help="the line's central PostgreSQL: records are written locally first, then forwarded "
                        "(default $STATION_CENTRAL_DB)")


def _lazy(module: str, name: str):
    import importlib

    return getattr(importlib.import_module(module), name)


def _recipe_check(args) -> int:
    settle_for = None
    if args.fixture_model is not None:
        from station.fixture_use import from_file

        try:
            settle_for = from_file(args.fixture_model).fixture_model().settle_after
        except ValueError as exc:
            print(f"station: {exc}", file=sys.stderr)
            return 2
    return _lazy("station.recipes.check", "check_command")(args.file, args.json, settle_for)


def cmd_run(args) -> int:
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
    from station.devices.gimbal_profile import GimbalError
    from station.run_cli import run_command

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


def _explain(exc: BaseException) -> str:
    """One line for an error no command handled itself (the safety net: never a traceback)."""
    from pydantic import ValidationError
    from sqlalchemy.exc import SQLAlchemyError

    if isinstance(exc, ValidationError):
        e = exc.errors()[0]
        return f"{'.'.join(map(str, e['loc'])) or 'value'}: {e['msg']}"
    if isinstance(exc, SQLAlchemyError):
        text = str(getattr(exc, "orig", None) or exc).strip().splitlines()[0]
        return f"the records store: {text}"
    if isinstance(exc, OSError) and exc.strerror:
        return f"{exc.strerror}" + (f": {exc.filename}" if exc.filename else "")
    return f"{type(exc).__name__}: {str(exc).strip().splitlines()[0] if str(exc).strip() else ''}"


def _stdout_closed() -> bool:
    """Whether stdout's reader has gone; if so, stdout becomes /dev/null so the exit's flush is quiet.

    Not SIGPIPE's default action: the station serves HTTP and talks Modbus TCP in this process, and a peer
    that hangs up would kill it (and, in-process, the test run)."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, ValueError, OSError):
        return False
    poll = select.poll()
    poll.register(fd, select.POLLOUT)
    if not any(ev & select.POLLERR for _, ev in poll.poll(0)):  # a pipe without a reader polls as an error
        return False
    os.dup2(os.open(os.devnull, os.O_WRONLY), fd)
    return True


def main(argv: list[str] | None = None) -> int:
    try:  # building the parser imports the subcommands' modules: a Ctrl-C there is an exit, not a traceback
        argv = sys.argv[1:] if argv is None else argv
        args = build_parser(argv).parse_args(argv)
    except KeyboardInterrupt:
        return 130
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if not args.verbose:  # pymodbus warns of every refused connect; the driver's own error says it once
        for name in ("pymodbus", "pymodbus.logging"):
            logging.getLogger(name).setLevel(logging.ERROR)
    try:
        rc = int(args.func(args) or 0)
        sys.stdout.flush()  # a reader that went away (`| head`) shows here, not at the interpreter's exit
        return rc
    except KeyboardInterrupt:
        return 130
    except Exception as exc:
        if isinstance(exc, BrokenPipeError) and _stdout_closed():
            return EXIT_STDOUT_CLOSED
        if args.verbose:
            raise  # -v: the whole story, for a bug report
        print(f"station: {args.command}: {_explain(exc)}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
