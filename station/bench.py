"""`station unit info|stream|cal-get|reset --port PORT`: bench work on one unit."""

from __future__ import annotations

import asyncio
import json
import sys

from station.devices.unit import UnitDriver, UnitError
from station.protocol.messages import CalState, Content


async def _unit(args) -> int:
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


def unit_command(args) -> int:
    if not args.speed > 0:
        print(f"station: unit: --speed must be > 0, got {args.speed:g}", file=sys.stderr)
        return 2
    try:
        return asyncio.run(_unit(args))
    except UnitError as exc:
        print(f"station: unit on {args.port}: {exc}", file=sys.stderr)
        return 1
