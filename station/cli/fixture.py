"""`station fixture show|history --fixture-id ID`: a fixture's stored model (station.calib.fixture) and the
versions and checks before it, from the records store; `station fixture characterise|check`: measure a bay's
fixture with reference units, and check it later (the routines: station/fixture_run.py)."""

from __future__ import annotations

import asyncio
import json
import os
import sys
from pathlib import Path

from station.cli.env import data_dir, db_url

EXIT_OK, EXIT_NONE, EXIT_FAILED, EXIT_USAGE = 0, 1, 1, 2
CHECK_LIMIT_DEG = 0.02  # the RMS of a check's residuals; 2 s captures have about 0.012° of noise each


def store_args(p) -> None:
    p.add_argument("--fixture-id", required=True, help="the fixture (bay) the model belongs to")
    p.add_argument("--data-dir", default=None, help="where the records store is (default $STATION_DATA_DIR or ./var)")
    p.add_argument("--db", default=None, help="records store URL (default $STATION_DB, else SQLite in the data dir)")
    p.add_argument("--json", action="store_true")


def open_store(args):
    from db.store import RecordStore

    return RecordStore(db_url(args))


def add_parser(sub):
    f = sub.add_parser("fixture", help="the fixture's metrology: its stored model, its history and checks")
    fs = f.add_subparsers(dest="fixture_cmd", required=True)
    show = fs.add_parser("show", help="the latest (or a given) version of the fixture's model")
    store_args(show)
    show.add_argument("--version", type=int, default=None, dest="model_version", help="this version, not the latest")
    show.set_defaults(func=show_command)
    hist = fs.add_parser("history", help="every version of the fixture's model and its latest checks")
    store_args(hist)
    hist.add_argument("--checks", type=int, default=20, help="how many of the latest checks (default 20)")
    hist.set_defaults(func=history_command)
    add_characterise_parsers(fs)
    return fs


def _jsonable(row: dict) -> dict:
    return {k: (v.isoformat() if hasattr(v, "isoformat") else v) for k, v in row.items()}


def _geometry_lines(model: dict) -> list[str]:
    sig = model.get("sigma", {}) or {}
    lines = []
    for key in ("level_x_deg", "level_y_deg", "outer_offset_deg", "inner_offset_deg", "nonorth_deg"):
        if key in model:
            s = sig.get(key)
            lines.append(f"  {key:<18} {model[key]:+.4f}°" + (f" ± {s:.4f}" if isinstance(s, int | float) else ""))
    for slot, rv in sorted((model.get("mounts_deg") or {}).items(), key=lambda kv: int(kv[0])):
        lines.append(f"  mount slot {int(slot) + 1:<7} ({', '.join(f'{x:+.4f}' for x in rv)})° rotvec")
    for axis, r in sorted((model.get("ring") or {}).items()):
        lines.append(f"  ring {axis:<13} {r['hz']:.2f} Hz, ζ {r['damping']:.3f}, "
                     f"{r['deg_per_dps2'] * 360:.3f}° after a stop from 360 °/s²")
    if model.get("settle_s") is not None:
        lines.append(f"  {'settle_s':<18} {model['settle_s']} s (measured: every model settle)")
    return lines


def show_command(args) -> int:
    with open_store(args) as store:
        if args.model_version is None:
            row = store.latest_fixture_model(args.fixture_id)
        else:
            row = store.fixture_model(args.fixture_id, args.model_version)
    if row is None:
        which = "model" if args.model_version is None else f"model version {args.model_version}"
        print(f"station: fixture {args.fixture_id} has no {which} in the records store", file=sys.stderr)
        return EXIT_NONE
    if args.json:
        print(json.dumps(_jsonable(row), indent=2))
        return EXIT_OK
    print(f"fixture {row['fixture_id']} model v{row['version']}, made by {row['made_by']} at "
          f"{row['made_at']:%Y-%m-%d %H:%M:%S} UTC (chain seq {row['seq']})")
    if row["recording_path"]:
        print(f"  from {row['recording_path']}" + (f" sha256 {row['recording_sha256']}"
                                                    if row["recording_sha256"] else ""))
    for line in _geometry_lines(row["model"]):
        print(line)
    return EXIT_OK


def history_command(args) -> int:
    with open_store(args) as store:
        models = store.fixture_models(args.fixture_id)
        checks = store.fixture_checks(args.fixture_id, args.checks)
    if not models:
        print(f"station: fixture {args.fixture_id} has no model in the records store", file=sys.stderr)
        return EXIT_NONE
    if args.json:
        print(json.dumps({"models": [_jsonable(m) for m in models], "checks": [_jsonable(c) for c in checks]},
                         indent=2))
        return EXIT_OK
    print(f"fixture {args.fixture_id}: {len(models)} model version(s)")
    for m in models:
        print(f"  v{m['version']:<3} {m['made_at']:%Y-%m-%d %H:%M:%S}  {m['made_by']:<16} "
              f"{m['recording_path'] or '(no recording)'}")
    print(f"latest {len(checks)} check(s):" if checks else "no checks yet")
    for c in checks:
        worst = max((abs(v) for v in c["residuals"].values() if isinstance(v, int | float)), default=None)
        print(f"  {c['at']:%Y-%m-%d %H:%M:%S}  v{c['model_version']:<3} {'PASS' if c['passed'] else 'FAIL'}  "
              f"{c['made_by']:<16}" + (f" worst residual {worst:.4f}" if worst is not None else ""))
    return EXIT_OK


# ---- characterise and check: a bay with reference units ------------------------------------------------
def add_characterise_parsers(fixture_sub) -> None:
    """`characterise` and `check` under `station fixture`."""
    c = fixture_sub.add_parser("characterise", help="measure the fixture with reference units (the fixture model)")
    _bay_args(c)
    c.add_argument("--out", metavar="FILE", help="also write the model as JSON to FILE")
    c.set_defaults(func=lambda a: _main(a, _characterise))
    k = fixture_sub.add_parser("check", help="compare the fixture with its latest model (reference unit)")
    _bay_args(k)
    k.add_argument("--model", metavar="FILE", help="check against this model file instead of the store's latest")
    k.add_argument("--limit", type=float, default=CHECK_LIMIT_DEG, metavar="DEG",
                   help=f"largest RMS of the residuals that passes (default {CHECK_LIMIT_DEG}°)")
    k.set_defaults(func=lambda a: _main(a, _check))


def _bay_args(p) -> None:
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--sim", type=int, metavar="N", help="an in-process simulated bay of N reference units")
    where.add_argument("--gimbal", metavar="URL", help="tcp://HOST:PORT or rtu:///dev/ttyX?baud=115200")
    p.add_argument("--unit", action="append", default=[], metavar="PORT", help="a reference unit's port, per slot")
    p.add_argument("--slot", action="append", type=int, default=[], metavar="N",
                   help="the 1-based slot of each --unit (default 1, 2, ...)")
    p.add_argument("--fixture-id", default=None, help="the fixture's name in the records (default: the bay's)")
    p.add_argument("--bay", default="bay-1")
    p.add_argument("--technician", default=os.environ.get("USER", "technician"))
    p.add_argument("--speed", type=float, default=1.0, help="simulator speed (as for station run)")
    p.add_argument("--seed", type=int, default=1, help="--sim: the units' seed")
    p.add_argument("--fixture-seed", type=int, default=None, help="--sim: a realistic fixture from this seed")
    p.add_argument("--fixture-drift", type=float, default=0.0, metavar="DEG_PER_HOUR",
                   help="--sim: the base's level drifts at this rate")
    p.add_argument("--fixture-drift-max", type=float, default=None, metavar="DEG", help="--sim: up to this much")
    p.add_argument("--json", action="store_true")
    p.add_argument("--no-records", action="store_true", help="do not write to the records store")
    p.add_argument("--data-dir", default=None)
    p.add_argument("--db", default=None)


def _main(args, fn) -> int:
    if args.speed < 1.0:
        return _fail("--speed must be >= 1")
    if args.gimbal and not args.unit:
        return _fail("--gimbal needs at least one --unit PORT (a reference unit)")
    n = args.sim if args.sim is not None else len(args.unit)
    if args.sim is not None and not 1 <= args.sim <= 8:
        return _fail("--sim takes 1 to 8 units")
    slots = [s - 1 for s in args.slot] or list(range(n))
    if len(slots) != n or len(set(slots)) != n or min(slots) < 0:
        return _fail(f"--slot: give one distinct slot (1-based) per reference unit, got {args.slot}")
    args.data_dir = str(data_dir(args))  # the routines write their recordings there
    from station.fixture_session import FixtureRunError

    try:
        return asyncio.run(fn(args, slots))
    except FixtureRunError as exc:
        return _fail(str(exc))


def _fail(msg: str, rc: int = EXIT_USAGE) -> int:
    print(f"station: fixture: {msg}", file=sys.stderr)
    return rc


def _store(args):
    if args.no_records:
        return None
    from db.store import RecordStore

    return RecordStore(db_url(args))


async def _characterise(args, slots: list[int]) -> int:
    from station.fixture_run import characterise_and_store

    store = _store(args)
    try:
        model, path, simulated, _ = await characterise_and_store(args, slots, store)
    finally:
        if store is not None:
            store.close()
    if args.json:
        print(json.dumps(model, indent=1))
    else:
        _print_model(model, path)
    if not simulated:
        print("station: fixture: turn the reference unit back to its usual seat", file=sys.stderr)
    return EXIT_OK


def _print_model(model: dict, path: Path) -> None:
    print(f"fixture {model['fixture_id']}" + (f" — model version {model['version']}" if "version" in model else ""))
    for name, e in model["parameters"].items():
        print(f"  {name:<18} {e['value']:+.4f}° ± {e['sigma']:.4f}°")
    for name, why in model["unobservable"].items():
        print(f"  {name:<18} unobservable: {why}")
    print(f"  residual RMS {model['residual_rms_deg']:.4f}°, χ²/dof {model['chi2'] / model['dof']:.2f}")
    if model.get("settle_s") is not None:
        print(f"  settle after a move {model['settle_s']:.2f} s (measured ring-down)")
    print(f"recording: {path}")


def _latest(args, store) -> tuple[dict, int | None]:
    from station.fixture_run import fixture_id
    from station.fixture_session import FixtureRunError

    if args.model:
        try:
            doc = json.loads(Path(args.model).read_text())
        except (OSError, ValueError) as exc:
            raise FixtureRunError(f"--model {args.model}: {exc}") from None
        if store is not None and doc.get("version") is None:
            raise FixtureRunError(f"--model {args.model} has no stored version to record a check against: "
                                  "add --no-records, or check against the store's latest")
        return doc, doc.get("version")
    if store is None:
        raise FixtureRunError("--no-records needs --model FILE: there is no store to take the latest model from")
    rec = store.latest_fixture_model(fixture_id(args))
    if rec is None:
        raise FixtureRunError(f"fixture {fixture_id(args)} has no model yet: run station fixture characterise")
    doc = rec if "reference_units" in rec else rec["model"]  # the record, or the document inside it
    return doc, rec.get("version")


async def _check(args, slots: list[int]) -> int:
    from station.fixture_run import (
        CHECK_POSES,
        caps_json,
        check_residuals,
        fixture_id,
        passed,
        progress_printer,
        write_recording,
    )
    from station.fixture_session import Session

    store = _store(args)
    try:
        doc, version = _latest(args, store)
        async with Session(args, slots) as s:
            caps = await s.run_poses(CHECK_POSES, 0.0, progress_printer(args))
        res = check_residuals(doc, caps, args.limit)
        ok = passed(res)
        path, _ = write_recording(args, "check", {"fixture_id": fixture_id(args), "model_version": version,
                                             "captures": caps_json(caps), "residuals": res})
        if store is not None:
            store.add_fixture_check(fixture_id(args), version, ok, res, args.technician, str(path))
    finally:
        if store is not None:
            store.close()
    if args.json:
        print(json.dumps({**res, "passed": ok, "model_version": version}, indent=1))
    else:
        for r in res["captures"]:
            print(f"  slot {r['slot']} {r['unit']} ({r['outer']:g}, {r['inner']:g}): {r['residual_deg']:.4f}°")
        print(f"fixture {fixture_id(args)}: check {'PASSED' if ok else 'FAILED'} — residual RMS "
              f"{res['rms_deg']:.4f}° (limit {args.limit}°, max {res['max_deg']:.4f}°)")
    return EXIT_OK if ok else EXIT_FAILED
