"""`station`: run a plate, check a recipe, bench work on one unit, analyze a recording, the records.

This package is the composition root: the only place that puts the station, the records store, the dashboard
and the simulator together. One module per command group, each with `add_parser(subparsers)` setting
`func(args) -> exit code`; the library code a command calls stays in its own package (docs/code-map.md)."""

from __future__ import annotations

import argparse
import logging
import os
import select
import sys

from station import __version__

# re-exported: the commands' shared exit codes and paths (tests and scripts import them from here too)
from station.cli.env import EXIT_NOT_PASSED, EXIT_OK, EXIT_STDOUT_CLOSED, EXIT_USAGE, data_dir, db_url

__all__ = ["EXIT_NOT_PASSED", "EXIT_OK", "EXIT_STDOUT_CLOSED", "EXIT_USAGE", "build_parser", "data_dir", "db_url",
           "main"]


CORE_COMMANDS = ("run", "recipe", "unit", "analyze")  # their modules import nothing heavy to build a parser
OTHER_COMMANDS = ("gimbal", "fixture", "records", "serve", "demo", "web", "users")  # each module's one command


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The whole CLI's parser; for an `argv` that names one of CORE_COMMANDS, only the core commands' (the other
    commands' modules import sqlalchemy's, fastapi's and the exports' code: a second of a `station run`'s
    start-up on a loaded machine)."""
    p = argparse.ArgumentParser(prog="station", description=__doc__.split("\n\n")[0])  # the first paragraph
    p.add_argument("--version", action="version", version=f"station {__version__}")
    p.add_argument("-v", "--verbose", action="store_true")
    sub = p.add_subparsers(dest="command", required=True)
    from station.cli import analyze, recipe, run, unit

    run.add_parser(sub)
    recipe.add_parser(sub)
    unit.add_parser(sub)
    analyze.add_parser(sub)
    command = _command(argv) if argv is not None else None
    if command in CORE_COMMANDS:
        return p
    import importlib

    # a named command builds its own parser only: each module imports what its command runs on (records and
    # users import sqlalchemy and fastapi, ~1 s of CPU), and tests start these commands by the hundred
    names = [command] if command in OTHER_COMMANDS else OTHER_COMMANDS
    for name in names:
        importlib.import_module(f"station.cli.{name}").add_parser(sub)
    return p


def _command(argv: list[str]) -> str | None:
    """The subcommand `argv` names: its first word that is not an option (the top level's take no value)."""
    return next((a for a in argv if not a.startswith("-")), None)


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
