"""`station fixture show|history --fixture-id ID`: a fixture's stored model (station.calib.fixture) and the
versions and checks before it, from the records store.

`add_fixture_parser` returns the `fixture` subparsers, so other modules add their subcommands (characterise,
check) to the same command; `store_args` and `open_store` are for them too."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

EXIT_OK, EXIT_NONE, EXIT_USAGE = 0, 1, 2


def store_args(p) -> None:
    p.add_argument("--fixture-id", required=True, help="the fixture (bay) the model belongs to")
    p.add_argument("--data-dir", default=None, help="where the records store is (default $STATION_DATA_DIR or ./var)")
    p.add_argument("--db", default=None, help="records store URL (default $STATION_DB, else SQLite in the data dir)")
    p.add_argument("--json", action="store_true")


def open_store(args):
    from db.engine import default_url
    from db.store import RecordStore

    data_dir = Path(args.data_dir or os.environ.get("STATION_DATA_DIR") or "./var")
    return RecordStore(args.db or os.environ.get("STATION_DB") or default_url(str(data_dir)))


def add_fixture_parser(sub):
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
    from station.fixture_run import add_characterise_parsers  # characterise and check run a bay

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
