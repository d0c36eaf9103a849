"""`station fixture characterise|check`: measure a bay's fixture with reference units, and check it later.

characterise: every pose of CHAR_POSES (the faces, the (180, 180) reversal, diagonals), each approached from
below on both axes so that the backlash is one constant side of each zero offset; then the technician re-seats
every reference unit 180° in its slot (with --sim, the simulator does) and the poses run again. The fit is
station.calib.fixture_fit's; the captures are kept as the model's recording (JSON).
check: CHECK_POSES once, each capture's gravity direction against the model's prediction (docs/operations.md).
"""

from __future__ import annotations

import asyncio
import datetime as dt
import hashlib
import json
import os
import sys
from pathlib import Path

import numpy as np

from station.calib.fixture import FixtureModel
from station.calib.fixture_fit import RefCapture, characterise, predict
from station.fixture_session import FixtureRunError, Session, _sim_settings

# +z and its (180, 180) reversal, -z both ways, ±y and ±x up, and two diagonals: every parameter of
# fixture_fit is observable from these (with one reference unit per slot, docs/calibration-math.md)
CHAR_POSES = [(0, 0), (180, 180), (90, 0), (270, 0), (0, 90), (0, 270), (180, 0), (90, 90), (45, 45), (135, -45)]
CHECK_POSES = [(0, 0), (180, 180), (90, 0), (270, 0), (0, 90), (0, 270)]
CHECK_LIMIT_DEG = 0.02  # the RMS of a check's residuals; 2 s captures have about 0.012° of noise each
EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


def add_characterise_parsers(fixture_sub) -> None:
    """`characterise` and `check` under `station fixture` (station/fixture_cli.py)."""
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
    from station.cli_env import db_url

    return RecordStore(db_url(args))


def _fixture_id(args) -> str:
    """--fixture-id, else a simulated bay's own fixture's (sim-K for the fixture drawn from seed K), else the bay."""
    if args.fixture_id:
        return args.fixture_id
    return _sim_settings(args).fixture_id() if args.sim is not None else args.bay


def _recording(args, kind: str, payload: dict) -> tuple[Path, str]:
    from station.cli_env import data_dir

    d = data_dir(args) / "fixture"
    d.mkdir(parents=True, exist_ok=True)
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    path = d / f"{stamp}_{_fixture_id(args)}_{kind}.json"
    body = json.dumps(payload, indent=1, default=float).encode()
    path.write_bytes(body)
    return path, hashlib.sha256(body).hexdigest()


def _caps_json(caps: list[RefCapture]) -> list[dict]:
    return [{"slot": c.slot, "unit": c.unit, "outer": c.outer, "inner": c.inner, "seat_deg": c.seat_deg,
             "accel": np.asarray(c.accel).tolist(), "sigma": np.asarray(c.sigma).tolist()} for c in caps]


def _progress(args):
    return (lambda _msg: None) if args.json else (lambda msg: print(f"  {msg}", file=sys.stderr))


# ---- characterise ----------------------------------------------------------------------------------------
async def characterisation_captures(s: Session, progress) -> list[RefCapture]:
    """The characterisation routine: CHAR_POSES, the technician re-seats the reference units 180°, CHAR_POSES
    again (benchmarks/bench_case.py runs the same on simulated fixtures)."""
    caps = await s.run_poses(CHAR_POSES, 0.0, progress)
    await s.reseat(180.0)
    caps += await s.run_poses(CHAR_POSES, 180.0, progress)
    if s.sim is not None:
        await s.reseat(0.0)
    return caps


async def _characterise(args, slots: list[int]) -> int:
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


async def characterise_and_store(args, slots: list[int], store, settings=None) -> tuple[dict, Path, bool, float]:
    """Both seatings of CHAR_POSES, the fit, its recording and (with a store) the stored version. Returns the
    model document, the recording's path, whether the bay was simulated and the seconds it took on its clock."""
    async with Session(args, slots, settings) as s:
        t0 = s.clock.now()
        settle = await s.ring_settle(_progress(args))
        caps = await characterisation_captures(s, _progress(args))
        took = s.clock.now() - t0
    fit = characterise(caps)
    model = {**model_document(fit, _fixture_id(args), args.technician, slots), "settle_s": settle}
    path, sha = _recording(args, "characterise", {"fixture_id": _fixture_id(args), "poses": CHAR_POSES,
                                                  "captures": _caps_json(caps), "model": model})
    if store is not None:
        model["version"] = store.add_fixture_model(_fixture_id(args), model, args.technician, str(path), sha)
    if getattr(args, "out", None):
        Path(args.out).write_text(json.dumps(model, indent=1))
    return model, path, s.sim is not None, took


def model_document(fit, fixture_id: str, made_by: str, slots: list[int]) -> dict:
    """The fixture model as stored and written: the geometry at the top (station.calib.fixture.FixtureModel's
    keys, so FixtureModel.from_dict reads it), each parameter's σ, every fitted parameter, what is
    unobservable and why, and the reference units' own tilts (a check predicts their readings with them)."""
    geo = {"level_x": "level_x_deg", "level_y": "level_y_deg", "outer_offset": "outer_offset_deg",
           "inner_offset": "inner_offset_deg", "nonorth": "nonorth_deg"}
    return {**fit.model.as_dict(),
            "sigma": {geo[k]: float(e.sigma) for k, e in fit.parameters.items() if k in geo},
            "fixture_id": fixture_id, "made_by": made_by, "made_at": dt.datetime.now(dt.UTC).isoformat(),
            "slots": list(slots),
            "parameters": {k: {"value": float(e.value), "sigma": float(e.sigma)} for k, e in fit.parameters.items()},
            "unobservable": dict(fit.unobservable),
            "reference_units": {u: list(v) for u, v in fit.ref_tilt_deg.items()},
            "chi2": fit.chi2, "dof": fit.dof, "residual_rms_deg": fit.residual_rms_deg}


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


# ---- check -----------------------------------------------------------------------------------------------
def _latest(args, store) -> tuple[dict, int | None]:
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
    rec = store.latest_fixture_model(_fixture_id(args))
    if rec is None:
        raise FixtureRunError(f"fixture {_fixture_id(args)} has no model yet: run station fixture characterise")
    doc = rec if "reference_units" in rec else rec["model"]  # the record, or the document inside it
    return doc, rec.get("version")


def check_residuals(doc: dict, caps: list[RefCapture], limit_deg: float) -> dict:
    """Each capture's angle between the gravity it read and the model's prediction; passes on the RMS."""
    model = FixtureModel.from_dict(doc)
    refs = {u: np.asarray(v, dtype=float) for u, v in doc.get("reference_units", {}).items()}
    stray = sorted({c.unit for c in caps} - set(refs))
    if stray:
        raise FixtureRunError(f"reference unit(s) {', '.join(stray)} are not in the model (characterised with "
                              f"{', '.join(sorted(refs)) or 'none'})")
    want = predict(model, refs, caps)
    rows = []
    for c, w in zip(caps, want, strict=True):
        a = np.asarray(c.accel, dtype=float)
        ang = float(np.degrees(np.arctan2(np.linalg.norm(np.cross(a, w)), a @ w)))
        sig = float(np.degrees(np.linalg.norm(np.asarray(c.sigma)) / np.linalg.norm(a)))
        rows.append({"slot": c.slot + 1, "unit": c.unit, "outer": c.outer, "inner": c.inner,
                     "residual_deg": ang, "sigma_deg": sig})
    res = np.array([r["residual_deg"] for r in rows])
    rms = float(np.sqrt(np.mean(res**2)))
    # the criterion nested: the top level's numbers are the residuals themselves (`station fixture history`)
    return {"captures": rows, "rms_deg": rms, "max_deg": float(res.max()),
            "criterion": {"on": "rms_deg", "limit_deg": limit_deg}}


def passed(res: dict) -> bool:
    return res["rms_deg"] <= res["criterion"]["limit_deg"]


async def _check(args, slots: list[int]) -> int:
    store = _store(args)
    try:
        doc, version = _latest(args, store)
        async with Session(args, slots) as s:
            caps = await s.run_poses(CHECK_POSES, 0.0, _progress(args))
        res = check_residuals(doc, caps, args.limit)
        ok = passed(res)
        path, _ = _recording(args, "check", {"fixture_id": _fixture_id(args), "model_version": version,
                                             "captures": _caps_json(caps), "residuals": res})
        if store is not None:
            store.add_fixture_check(_fixture_id(args), version, ok, res, args.technician, str(path))
    finally:
        if store is not None:
            store.close()
    if args.json:
        print(json.dumps({**res, "passed": ok, "model_version": version}, indent=1))
    else:
        for r in res["captures"]:
            print(f"  slot {r['slot']} {r['unit']} ({r['outer']:g}, {r['inner']:g}): {r['residual_deg']:.4f}°")
        print(f"fixture {_fixture_id(args)}: check {'PASSED' if ok else 'FAILED'} — residual RMS "
              f"{res['rms_deg']:.4f}° (limit {args.limit}°, max {res['max_deg']:.4f}°)")
    return EXIT_OK if ok else EXIT_FAILED


def main(argv: list[str] | None = None) -> int:
    """`python -m station.fixture_run characterise|check ...`: the same commands as `station fixture ...`."""
    import argparse

    p = argparse.ArgumentParser(prog="station fixture")
    add_characterise_parsers(p.add_subparsers(dest="fixture_cmd", required=True))
    args = p.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
