"""`station unit info|stream|cal-get|reset --port PORT`: bench work on one unit."""

from __future__ import annotations

import argparse
import asyncio
import json
import sys


def add_parser(sub) -> None:
    u = sub.add_parser("unit", help="bench work on one unit")
    u.add_argument("action", choices=("info", "stream", "cal-get", "reset"))
    u.add_argument("--port", required=True)
    u.add_argument("--seconds", type=float, default=2.0, help="stream: how long")
    u.add_argument("--rate", type=int, default=50, help="stream: samples per second")
    u.add_argument("--speed", type=float, default=1.0, help="time scale of a simulated unit")
    u.add_argument("--json", action="store_true")
    u.set_defaults(func=unit_command)


async def _unit(args: argparse.Namespace) -> int:
    # the driver is imported once the command runs, not to build the parser (station.cli.CORE_COMMANDS)
    from station.devices.unit import UnitDriver
    from station.protocol.messages import CalState, Content

    async with UnitDriver(args.port, time_scale=args.speed) as drv:
        if args.action == "info":
            ident, st = await drv.identify(), await drv.status()
            out = {"serial": ident.serial, "model": ident.model, "firmware": ident.firmware,
                   "cal_state": CalState(st.cal_state).name, "flags": st.flags, "temperature_c": st.temp_centi_c / 100,
                   "tick": st.tick}
        elif args.action == "cal-get":
            out = {"active": (await drv.get_cal(0)).values, "stored": (await drv.get_cal(1)).values}
        elif args.action == "reset":
            await drv.reset()
            out = {"reset": True, "note": "RAM set to defaults; the stored calibration is untouched until SAVE"}
        else:
            await drv.stream_start(args.rate, int(Content.CAL | Content.EULER))
            await asyncio.sleep(args.seconds / args.speed)
            await drv.stream_stop()
            rec = drv.samples.since(-1)
            if not args.json:
                for r in rec[:: max(1, len(rec) // 20)]:
                    print(f"tick {r['tick']:>9}  a=({r['ax']:+.4f}, {r['ay']:+.4f}, {r['az']:+.4f}) g  "
                          f"w=({r['gx']:+.3f}, {r['gy']:+.3f}) deg/s  roll {r['roll']:+.2f}  pitch {r['pitch']:+.2f}")
            out = {"samples": len(rec), "link": drv.link_stats()}
    print(json.dumps(out, indent=1, default=list))
    return 0


def unit_command(args: argparse.Namespace) -> int:
    from station.devices.unit import UnitError

    if not args.speed > 0:
        print(f"station: unit: --speed must be > 0, got {args.speed:g}", file=sys.stderr)
        return 2
    try:
        return asyncio.run(_unit(args))
    except UnitError as exc:
        print(f"station: unit on {args.port}: {exc}", file=sys.stderr)
        return 1
