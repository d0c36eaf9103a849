"""`station gimbal status|clear --gimbal URL`: the drives' e-stop and alarm latches, and the technician's clear.

The station never clears a latch on its own: a run refuses to start on a latched gimbal, and the latch stays
until a person has looked at the fixture and runs `clear` (asked to confirm unless `--yes`). The clear writes
ALARM RESET to the latched axes only (never ENABLE: the next run enables a clean drive), reads the drives
again to say whether the latch really cleared, and is an audit event in the records store."""

from __future__ import annotations

import asyncio
import getpass
import json
import os
import sys
from pathlib import Path

from station.devices.gimbal_profile import AxisStatus, GimbalError, GimbalStatus, latch_text

EXIT_OK, EXIT_LATCHED, EXIT_USAGE = 0, 1, 2


def add_parser(sub) -> None:
    g = sub.add_parser("gimbal", help="the gimbal's e-stop and alarm latches: look at them, or clear them "
                                      "(a technician, after checking the fixture)")
    g.add_argument("action", choices=("status", "clear"))
    g.add_argument("--gimbal", required=True, metavar="URL", help="tcp://HOST:PORT or rtu:///dev/ttyX?baud=N")
    g.add_argument("--yes", action="store_true", help="clear: do not ask for confirmation")
    g.add_argument("--operator", default=f"cli:{_os_user()}", help="clear: who clears it (the audit's actor)")
    g.add_argument("--reason", default="", help="clear: why it is safe now (kept in the audit event)")
    g.add_argument("--fixture-id", default=None, help="clear: the audit event's target (default: the URL)")
    g.add_argument("--json", action="store_true")
    g.add_argument("--no-records", action="store_true", help="clear: do not write the audit event")
    g.add_argument("--data-dir", default=None, help="where the records store is (default $STATION_DATA_DIR or ./var)")
    g.add_argument("--db", default=None, help="records store URL (default $STATION_DB, else SQLite in the data dir)")
    g.set_defaults(func=gimbal_command)


def _os_user() -> str:
    try:
        return getpass.getuser()
    except Exception:  # no user name in a bare container
        return str(os.getuid())


def axis_view(a: AxisStatus) -> dict:
    return {"axis": a.axis, "status_word": a.status_word, "alarm_code": a.alarm_code, "alarm_name": a.alarm_name,
            "estop": a.estop, "alarm": a.alarm, "enabled": a.enabled, "moving": a.moving,
            "position": round(a.position, 4)}


def describe(st: GimbalStatus) -> str:
    parts = [latch_text(a) if a.faulted else f"{a.axis} axis: ready, {'enabled' if a.enabled else 'disabled'}"
             for a in st.axes.values()]
    return "; ".join(parts)


async def latch_refusal(url: str, time_scale: float = 1.0) -> str | None:
    """Why a plate must not start on this gimbal (it holds an e-stop or alarm), or None. A gimbal that cannot
    be reached is left to the run's own error path."""
    from station.devices.gimbal import GimbalDriver

    try:
        async with GimbalDriver(url, time_scale=time_scale) as g:
            st = await g.read()
    except (GimbalError, ValueError, OSError):
        return None
    if not st.latched:
        return None
    return (f"refusing to start: the gimbal at {url} is latched: {'; '.join(latch_text(a) for a in st.latched)}"
            f"; nothing was moved (a technician clears it: station gimbal clear --gimbal {url})")


def gimbal_command(args) -> int:
    try:
        return asyncio.run(_command(args))
    except (GimbalError, ValueError, OSError) as exc:
        print(f"station: gimbal: {exc}", file=sys.stderr)
        return EXIT_LATCHED


async def _command(args) -> int:
    from station.devices.gimbal import GimbalDriver

    async with GimbalDriver(args.gimbal) as g:
        st = await g.read()
        if args.action == "status":
            _print(args, {"gimbal": args.gimbal, "latched": bool(st.latched),
                          "axes": [axis_view(a) for a in st.axes.values()]}, describe(st))
            return EXIT_LATCHED if st.latched else EXIT_OK
        if not st.latched:
            _print(args, {"gimbal": args.gimbal, "cleared": True, "nothing_latched": True,
                          "axes": [axis_view(a) for a in st.axes.values()]}, f"nothing to clear: {describe(st)}")
            return EXIT_OK
        if not args.yes and not _confirm(st):
            print("station: not cleared (not confirmed; --yes skips the question)", file=sys.stderr)
            return EXIT_USAGE
        before, after = await g.clear_latches()
    cleared = not after.latched
    event = None if args.no_records else _audit(args, before, after, cleared)
    view = {"gimbal": args.gimbal, "cleared": cleared, "before": [axis_view(a) for a in before.axes.values()],
            "after": [axis_view(a) for a in after.axes.values()], "audit_event": event}
    if cleared:
        _print(args, view, f"cleared: {describe(after)} (the next run enables the drives)")
        return EXIT_OK
    _print(args, view, None)
    print(f"station: still latched after ALARM RESET: {'; '.join(latch_text(a) for a in after.latched)} "
          "(is the e-stop button still pressed?)", file=sys.stderr)
    return EXIT_LATCHED


def _confirm(st: GimbalStatus) -> bool:
    if not sys.stdin.isatty():
        return False
    print(f"latched: {'; '.join(latch_text(a) for a in st.latched)}", file=sys.stderr)
    # the question goes to stderr: stdout stays the command's answer (--json)
    print("Clear it? Only when the fixture is safe (cause found, e-stop released, nobody in the cell). [y/N] ",
          end="", file=sys.stderr, flush=True)
    return sys.stdin.readline().strip().lower() in ("y", "yes")


def _audit(args, before: GimbalStatus, after: GimbalStatus, cleared: bool) -> str:
    from db.engine import default_url
    from db.store import RecordStore

    data_dir = Path(args.data_dir or os.environ.get("STATION_DATA_DIR") or "./var")
    url = args.db or os.environ.get("STATION_DB") or default_url(str(data_dir))
    with RecordStore(url) as store:
        eid = store.record_event(args.operator, "gimbal.clear", "gimbals", args.fixture_id or args.gimbal,
                                 before={"axes": [axis_view(a) for a in before.latched]},
                                 after={"cleared": cleared, "reason": args.reason, "by": "station gimbal clear",
                                        "axes": [axis_view(a) for a in after.axes.values()]})
    return str(eid)


def _print(args, view: dict, text: str | None) -> None:
    if args.json:
        print(json.dumps(view, indent=1))
    elif text is not None:
        print(text)
