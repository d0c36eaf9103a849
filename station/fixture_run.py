"""The routines of `station fixture characterise|check` (its command: station/cli/fixture.py): measure a bay's
fixture with reference units, and check it later.

characterise: every pose of CHAR_POSES (the faces, the (180, 180) reversal, diagonals), each approached from
below on both axes so that the backlash is one constant side of each zero offset; then the technician re-seats
every reference unit 180° in its slot (with --sim, the simulator does) and the poses run again. The fit is
station.calib.fixture_fit's; the captures are kept as the model's recording (JSON).
check: CHECK_POSES once, each capture's gravity direction against the model's prediction (docs/operations.md).
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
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


def fixture_id(args) -> str:
    """--fixture-id, else a simulated bay's own fixture's (sim-K for the fixture drawn from seed K), else the bay."""
    if args.fixture_id:
        return args.fixture_id
    return _sim_settings(args).fixture_id() if args.sim is not None else args.bay


def write_recording(args, kind: str, payload: dict) -> tuple[Path, str]:
    """The captures (and the model or the residuals) as a JSON file in `args.data_dir` (the command has
    resolved it), and its SHA-256."""
    d = Path(args.data_dir) / "fixture"
    d.mkdir(parents=True, exist_ok=True)
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    path = d / f"{stamp}_{fixture_id(args)}_{kind}.json"
    body = json.dumps(payload, indent=1, default=float).encode()
    path.write_bytes(body)
    return path, hashlib.sha256(body).hexdigest()


def caps_json(caps: list[RefCapture]) -> list[dict]:
    return [{"slot": c.slot, "unit": c.unit, "outer": c.outer, "inner": c.inner, "seat_deg": c.seat_deg,
             "accel": np.asarray(c.accel).tolist(), "sigma": np.asarray(c.sigma).tolist()} for c in caps]


def progress_printer(args):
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


async def characterise_and_store(args, slots: list[int], store, settings=None) -> tuple[dict, Path, bool, float]:
    """Both seatings of CHAR_POSES, the fit, its recording and (with a store) the stored version. Returns the
    model document, the recording's path, whether the bay was simulated and the seconds it took on its clock."""
    async with Session(args, slots, settings) as s:
        t0 = s.clock.now()
        settle = await s.ring_settle(progress_printer(args))
        caps = await characterisation_captures(s, progress_printer(args))
        took = s.clock.now() - t0
    fit = characterise(caps)
    model = {**model_document(fit, fixture_id(args), args.technician, slots), "settle_s": settle}
    path, sha = write_recording(args, "characterise", {"fixture_id": fixture_id(args), "poses": CHAR_POSES,
                                                  "captures": caps_json(caps), "model": model})
    if store is not None:
        model["version"] = store.add_fixture_model(fixture_id(args), model, args.technician, str(path), sha)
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


# ---- check -----------------------------------------------------------------------------------------------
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


