"""The host's analysis of one unit's run: its own estimates from the raw stream, the unit's reported values,
their agreement, the verification errors and the link and sensor health, each judged against the plan's
limits. Shared by the live engine and `station analyze`, so a recording re-analysed later gives the same
numbers the station decided on."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeVar

import numpy as np
from scipy.spatial.transform import Rotation

from station import calib
from station.calib.accel import polar_tilt
from station.protocol.messages import ACCEL_LSB_G, GYRO_LSB_DPS, TEMP_LSB_C, TEMP_OPEN_RAW, TICK_HZ, CalResult
from station.recording.layout import UnitRecording, Window
from station.results import Limit, MeasuredValue, Outcome, Parameter, judge

T_REF_C = 25.0
AXES3, AXES2 = ("x", "y", "z"), ("x", "y")
FACE_PHASES = ("face-pass1", "face-pass2")
MIN_CAPTURE = 100  # fewer samples of a 1000-sample capture than this is a broken link, not a capture
AGREE_PARAMS = (*(f"gyro.bias.{a}" for a in AXES2), *(f"gyro.scale.{a}" for a in AXES2),
                *(f"accel.bias.{a}" for a in AXES3), *(f"accel.scale.{a}" for a in AXES3), "accel.tilt")
_T = TypeVar("_T")
PARAM_UNITS = {"gyro.bias": "deg/s", "gyro.scale": "", "accel.bias": "g", "accel.scale": "", "accel.G": "",
               "accel.tilt": "deg"}  # "accel.G" also covers accel.G_case and accel.G_stored


@dataclass
class UnitAnalysis:
    parameters: list[Parameter] = field(default_factory=list)
    measurements: list[MeasuredValue] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


class _Stream:
    """The samples in physical units, temperature-compensated with the unit's factory coefficients."""

    def __init__(self, rec: UnitRecording) -> None:
        s = rec.samples
        if len(s) > 1 and not np.all(np.diff(s["tick"]) > 0):  # the stream arrives in order; a file may not
            s = np.sort(s, order="tick")
        self.s, self.tick = s, s["tick"].astype(np.int64)
        self.t = self.tick / TICK_HZ
        raw_t = s["temp_raw"].astype(float)
        self.temp_open = bool(np.any(s["temp_raw"] == TEMP_OPEN_RAW))
        # an open sensor gives no temperature: compensate at the reference, as the firmware does
        self.temp_c = np.where(s["temp_raw"] == TEMP_OPEN_RAW, T_REF_C, raw_t * TEMP_LSB_C)
        accel = np.stack([s[f"a{a}_raw"] for a in AXES3], axis=-1) * ACCEL_LSB_G
        gyro = np.stack([s[f"g{a}_raw"] for a in AXES2], axis=-1) * GYRO_LSB_DPS
        cal = rec.unit_cal
        accel_tc = np.asarray(cal.get("accel_tempco", [0.0] * 3))
        gyro_tc = np.asarray(cal.get("gyro_tempco", [0.0] * 2))
        self.accel = calib.temperature_compensate(accel, self.temp_c, accel_tc, T_REF_C)
        self.gyro = calib.temperature_compensate(gyro, self.temp_c, gyro_tc, T_REF_C)

    def select(self, first: int, last: int) -> np.ndarray:
        return (self.tick >= first) & (self.tick <= last)

    def capture(self, w: Window) -> calib.StaticCapture:
        m = self.select(w.first_tick, w.last_tick)
        return calib.StaticCapture(self.t[m], self.accel[m], self.gyro[m])


def _ok(w: Window) -> bool:
    return w.kind == "calibrate" and w.result in (None, int(CalResult.OK))


def _captures(rec: UnitRecording, st: _Stream, notes: list[str]):
    """The firmware's accepted captures by phase; turns run from the end of the preceding calibrate window to
    the start of this one (exclusive), exactly where the firmware integrates."""
    static: dict[str, calib.StaticCapture] = {}
    turns: dict[str, calib.Turn] = {}
    faces: dict[str, dict[str, calib.StaticCapture]] = {p: {} for p in FACE_PHASES}
    prev: Window | None = None
    # below 500 Hz the stream carries every `step`-th tick only (protocol section 7)
    step = max(1, int(np.median(np.diff(st.tick[:1000])))) if st.tick.size > 1 else 1
    for w in (w for w in rec.windows if w.kind == "calibrate"):
        present = int(st.select(w.first_tick, w.last_tick).sum())
        if _ok(w) and present < MIN_CAPTURE:
            notes.append(f"{w.phase} {w.face or ''}: only {present} samples recorded, capture not used")
        elif _ok(w):
            cap = st.capture(w)
            if w.phase in ("turn-x", "turn-y") and prev is not None:
                m = (st.tick > prev.last_tick) & (st.tick < w.first_tick)
                if m.sum() >= 2:
                    turns[w.phase[-1]] = calib.Turn(st.t[m], st.gyro[m], axis=w.phase[-1])
            elif w.phase is not None and w.phase in FACE_PHASES:
                # a face neither the recipe names nor the samples show is "?": the estimates refuse it by name
                face = w.face or calib.detect_face(cap.accel.mean(axis=0)) or "?"
                faces[w.phase][face] = cap
            static[w.phase or "?"] = cap
            missing = (w.last_tick // step - (w.first_tick - 1) // step) - present
            if missing:
                notes.append(f"{w.phase} {w.face or ''}: {missing} samples missing from the capture")
        prev = w
    return static, turns, faces


def _try(notes: list[str], what: str, fn: Callable[..., _T], *args: object) -> _T | None:
    try:
        return fn(*args)
    except (ValueError, KeyError, IndexError, np.linalg.LinAlgError) as exc:
        notes.append(f"{what} not estimated: {exc}")
        return None


def _estimate(rec: UnitRecording, st: _Stream, autocorr: bool, notes: list[str]):
    """Host estimates {param: (value, sigma)} for what the captures allow (missing phases are noted), the
    pass-1 -> pass-2 tilt stability and the accepted static captures."""
    static, turns, faces = _captures(rec, st, notes)
    est: dict[str, tuple[float, float]] = {}
    for name, cap in static.items():
        chk = _try(notes, f"static check {name}", calib.is_static, cap)
        if chk is not None and not chk.static:
            notes.append(f"{name} moved: {chk.worst} off by {chk.max_deviation:.3g} ({chk.max_z:.1f} sigma)")
    gb = None
    if "gyro-bias" in static:
        gb = _try(notes, "gyro bias", calib.estimate_gyro_bias, static["gyro-bias"], autocorr)
    else:
        notes.append("gyro-bias phase missing: gyro bias and scale not estimated")
    if gb is not None:
        for k, a in enumerate(AXES2):
            est[f"gyro.bias.{a}"] = (gb.bias.value[k], gb.bias.sigma[k])
            if a not in turns:
                notes.append(f"turn-{a} missing: gyro scale {a} not estimated")
                continue
            gs = _try(notes, f"gyro scale {a}", calib.estimate_gyro_scale, turns[a], gb)
            if gs is not None:
                est[f"gyro.scale.{a}"] = (float(gs.scale.value), float(gs.scale.sigma))
    bs = gm = None
    if len(faces["face-pass1"]) == 6:
        bs = _try(notes, "accel bias/scale", calib.estimate_accel_bias_scale, faces["face-pass1"], True,
                  autocorr)
    else:
        notes.append(f"face-pass1 has {sorted(faces['face-pass1'])}: accel bias/scale not estimated")
    if bs is not None:
        for k, a in enumerate(AXES3):
            est[f"accel.bias.{a}"] = (bs.bias.value[k], bs.bias.sigma[k])
            est[f"accel.scale.{a}"] = (bs.scale.value[k], bs.scale.sigma[k])
        if len(faces["face-pass2"]) == 6:
            gm = _try(notes, "gravity matrix", calib.estimate_gravity_matrix, faces["face-pass2"], bs, True,
                      autocorr)
        else:
            notes.append(f"face-pass2 has {sorted(faces['face-pass2'])}: gravity matrix not estimated")
    if gm is not None:
        for i in range(3):
            for j in range(3):
                est[f"accel.G.{i}.{j}"] = (gm.G[i, j], gm.sigma[i, j])
        est["accel.tilt"] = (float(gm.tilt_deg.value), float(gm.tilt_deg.sigma))
    stability = _tilt_stability(faces, bs) if gm is not None and bs is not None else None  # gm needs bs
    return est, stability, static


def case_gravity(rec: UnitRecording) -> calib.GravityMatrix:
    """Pass 2 in the unit's case frame: the gravity matrix that makes the case read the *true* gravity at each
    pass-2 capture (the fixture model at the capture's encoder pose), with the unit's own bias and scale (the
    ones it stores beside it). Raises ValueError when the captures do not allow it."""
    from station.calib.fixture import FixtureModel, case_gravity_targets

    if rec.fixture is None or not rec.unit_cal:
        raise ValueError("a case-frame gravity matrix needs the fixture model and the unit's calibration")
    notes: list[str] = []
    st = _Stream(rec)
    _, _, faces = _captures(rec, st, notes)
    for phase in FACE_PHASES:
        if len(faces[phase]) != 6:
            raise ValueError(f"{phase} has {sorted(faces[phase])}: all six faces are needed")
    poses = {w.face or calib.detect_face(st.capture(w).accel.mean(axis=0)) or "?": w.pose for w in rec.windows
             if w.kind == "calibrate" and w.phase == "face-pass2" and _ok(w)}
    if set(poses) != set(faces["face-pass2"]) or any(p is None for p in poses.values()):
        raise ValueError("pass 2's captures carry no gimbal pose")
    host = calib.estimate_accel_bias_scale(faces["face-pass1"], True, True)
    bs = calib.AccelBiasScale(calib.Estimate(np.asarray(rec.unit_cal["accel_bias"], dtype=float), host.bias.sigma),
                              calib.Estimate(np.asarray(rec.unit_cal["accel_scale"], dtype=float), host.scale.sigma))
    targets = case_gravity_targets(FixtureModel.from_dict(rec.fixture), rec.slot,
                                   {f: p for f, p in poses.items() if p is not None})  # none is, by the check
    from station.calib.fixture import estimate_case_gravity_matrix

    return estimate_case_gravity_matrix(faces["face-pass2"], bs, targets)


def case_gravity_matrix(rec: UnitRecording) -> list[float]:
    """case_gravity's matrix, row-major, as plain floats (it crosses the analysis worker's process boundary)."""
    return [float(x) for x in case_gravity(rec).G.ravel()]


def _true_rotation(rec: UnitRecording, pose: tuple[float, float]) -> Rotation:
    """The case's true orientation at an encoder pose: the fixture model's, or the ideal gimbal's."""
    if rec.fixture is None:
        return Rotation.from_euler("XY", pose, degrees=True)  # intrinsic: Rx(outer)·Ry(inner)
    from station.calib.fixture import FixtureModel

    return Rotation.from_matrix(FixtureModel.from_dict(rec.fixture).case_rotation(rec.slot, *pose))


def _tilt_stability(faces: dict, bs: calib.AccelBiasScale) -> float:
    """Angle (deg) of the rotation best mapping pass-1 gravity directions onto pass 2's, after bias/scale:
    a unit that shifted in its slot between the passes shows here, while the gravity matrix absorbs it."""
    names = sorted(faces["face-pass1"])

    def corrected(phase: str) -> np.ndarray:
        means = np.array([faces[phase][f].accel.mean(axis=0) for f in names])
        return (means - bs.bias.value) / bs.scale.value

    rot, _ = Rotation.align_vectors(corrected("face-pass2"), corrected("face-pass1"))
    return float(np.degrees(rot.magnitude()))


def _unit_values(cal: dict) -> dict[str, float]:
    out: dict[str, float] = {}
    for key in ("gyro_bias", "gyro_scale", "accel_bias", "accel_scale"):
        axes = AXES2 if key.startswith("gyro") else AXES3
        for k, a in enumerate(axes):
            out[f"{key.replace('_', '.')}.{a}"] = float(cal[key][k])
    g = np.asarray(cal["accel_matrix"], dtype=float).reshape(3, 3)
    for i in range(3):
        for j in range(3):
            out[f"accel.G.{i}.{j}"] = float(g[i, j])
    try:
        out["accel.tilt"] = polar_tilt(g)[1]
    except ValueError:
        out["accel.tilt"] = float("nan")
    return out


def _punit(name: str) -> str:
    return next(u for prefix, u in PARAM_UNITS.items() if name.startswith(prefix))


class _Judge:
    def __init__(self, limits: dict[str, Limit], out: UnitAnalysis, checks: dict) -> None:
        self.limits, self.out, self.checks = limits, out, checks

    def __call__(self, name: str, value: float | None, unit: str, *fallbacks: str) -> None:
        lim = next((self.limits[n] for n in (name, *fallbacks) if n in self.limits), None)
        if lim is None and name.startswith("agree.") and "agreement_k" in self.checks:
            lim = Limit(None, float(self.checks["agreement_k"]))
        if lim is None:
            self.out.notes.append(f"no limit for {name}: not bounded")
            lim = Limit(None, None)
        self.out.measurements.append(judge(name, value, unit, lim.low, lim.high))


def analyze_unit(rec: UnitRecording, limits: dict[str, Limit], checks: dict | None = None) -> UnitAnalysis:
    checks = checks or {}
    out = UnitAnalysis()
    notes, jd = out.notes, _Judge(limits, out, checks)
    if len(rec.samples) == 0:
        notes.append("no samples recorded: nothing to analyse")
        return out
    st = _Stream(rec)
    est, stability, static = _estimate(rec, st, bool(checks.get("autocorr", True)), notes)
    if not rec.unit_cal:
        notes.append("no unit calibration recorded: uncompensated, and nothing to compare the host's with")
    unit = _unit_values(rec.unit_cal) if rec.unit_cal else {}
    for name, v in unit.items():
        out.parameters.append(Parameter(name, "unit", v, None, _punit(name)))
    for name, (v, s) in est.items():
        out.parameters.append(Parameter(name, "host", float(v), float(s), _punit(name)))
    for name in AGREE_PARAMS:
        if name not in est or name not in unit:
            continue  # its phase is missing: the note says so, and the firmware's code fails the unit
        jd(name, unit[name], _punit(name))
        # the unit reports no sigma: the host's is the same-noise estimate, and with equal windows both use
        # the same samples, so |z| should stay far below k
        v, s = est[name]
        z = abs(v - unit[name]) / (np.sqrt(2.0) * s) if s > 0 else (0.0 if v == unit[name] else np.inf)
        jd(f"agree.{name}", float(z), "")
    if stability is not None:
        jd("tilt.stability", stability, "deg")
    if rec.fixture is not None and "accel.G.0.0" in est:
        gc = _try(notes, "case-frame gravity matrix", case_gravity, rec)
        if gc is not None:
            for i in range(3):
                for j in range(3):
                    out.parameters.append(Parameter(f"accel.G_case.{i}.{j}", "host", float(gc.G[i, j]),
                                                    float(gc.sigma[i, j]), ""))
    _verify(rec, st, jd, notes)
    _health(rec, st, static, jd)
    return out


def _verify(rec: UnitRecording, st: _Stream, jd: _Judge, notes: list[str]) -> None:
    names = st.s.dtype.names or ()  # structured whenever there are samples (analyze_unit stops without)
    have_cal = all(f in names for f in ("ax", "ay", "az", "gx", "gy", "roll", "pitch"))
    turn_errs: list[float] = []
    for w in rec.windows:
        if w.kind not in ("verify_pose", "verify_turn"):
            continue
        m = st.select(w.first_tick, w.last_tick)
        if not have_cal or m.sum() < 2:
            notes.append(f"verify {w.name}: no calibrated samples in ticks {w.first_tick}..{w.last_tick}")
            continue
        s = st.s[m]
        if w.kind == "verify_pose" and w.pose is not None:
            r = _true_rotation(rec, w.pose)
            a = np.array([s["ax"].mean(), s["ay"].mean(), s["az"].mean()], dtype=float)
            exp = calib.expected_roll_pitch(r)
            rr = np.radians(s["roll"].astype(float))  # circular mean: -z up reads roll near ±180
            roll = np.degrees(np.arctan2(np.sin(rr).mean(), np.cos(rr).mean()))
            base = f"verify.{w.name}"
            jd(f"{base}.roll_err", float((roll - exp[0] + 180.0) % 360.0 - 180.0), "deg", "verify.roll_err")
            jd(f"{base}.pitch_err", float(s["pitch"].mean() - exp[1]), "deg", "verify.pitch_err")
            jd(f"{base}.norm_err", float((np.linalg.norm(a) - 1.0) * 1e3), "mg", "verify.norm_err")
            err = np.linalg.norm(a - calib.gravity_in_sensor(r)) * 1e3
            jd(f"{base}.vector_err", float(err), "mg", "verify.vector_err")
        elif w.kind == "verify_turn" and w.axis in AXES2 and w.degrees is not None:
            theta = calib.integrate_rate(st.t[m], s[f"g{w.axis}"].astype(float))
            turn_errs.append(float(theta - w.degrees))
            jd(f"verify.{w.name}.turn_err", turn_errs[-1], "deg", "verify.turn.err")
    if turn_errs:
        jd("verify.turn.err", max(turn_errs, key=abs), "deg")


def noise_behind_rejections(rec: UnitRecording, windows: list[Window], limits: dict[str, Limit]):
    """The noise measurement that fails in every one of the captures the firmware rejected as moved, or None.

    The firmware's check compares quarter means (and 50 ms gyro blocks), and a sensor ten times too noisy can
    trip it though the plate is still: then the noise, not a knock, is the reason to report. A knock (or the
    fixture's ring after a move) disturbs one capture, not each retry."""
    st = _Stream(rec)
    failed: MeasuredValue | None = None
    for w in windows:
        if int(st.select(w.first_tick, w.last_tick).sum()) <= 10:
            return None  # a window of a few samples (a result read back from STATUS has none) proves nothing
        cap = st.capture(w)
        found = [judge("noise.accel", float(calib.noise_density(cap.accel, cap.t, TICK_HZ).max() * 1e6),
                       "ug/sqrtHz", *_bounds(limits, "noise.accel")),
                 judge("noise.gyro", float(calib.noise_density(cap.gyro, cap.t, TICK_HZ).max()),
                       "deg/s/sqrtHz", *_bounds(limits, "noise.gyro"))]
        failed = next((m for m in found if m.outcome != Outcome.PASS and m.high is not None), None)
        if failed is None:
            return None
    return failed


def _bounds(limits: dict[str, Limit], name: str) -> tuple[float | None, float | None]:
    lim = limits.get(name)
    return (None, None) if lim is None else (lim.low, lim.high)


def _health(rec: UnitRecording, st: _Stream, static: dict, jd: _Judge) -> None:
    caps = [c for c in static.values() if c.t.size > 10]
    if caps:
        # the stream picks records out of the unit's 500 Hz ticks without averaging (protocol section 7),
        # so at any stream rate the noise keeps the 500 Hz bandwidth
        na = np.median([calib.noise_density(c.accel, c.t, TICK_HZ) for c in caps], axis=0)
        ng = np.median([calib.noise_density(c.gyro, c.t, TICK_HZ) for c in caps], axis=0)
        jd("noise.accel", float(na.max() * 1e6), "ug/sqrtHz")
        jd("noise.gyro", float(ng.max()), "deg/s/sqrtHz")
    link = rec.link or {}
    frames, errs = int(link.get("frames") or 0), int(link.get("crc_errors") or 0)
    jd("link.frame_error_rate", errs / (frames + errs) if frames + errs else float("nan"), "1")
    expected = int(link.get("expected") or 0)
    if expected:
        jd("link.sample_loss", int(link.get("gaps") or 0) / expected, "1")
    jd("temperature", float("nan") if st.temp_open else float(st.temp_c.mean()), "degC")
    if rec.stored_cal is not None:
        want = rec.written_cal or rec.unit_cal  # a case-frame run stores what the host wrote
        same = all(k in rec.stored_cal and np.array_equal(np.asarray(rec.stored_cal[k], dtype=np.float32),
                                                                  np.asarray(v, dtype=np.float32))
                   for k, v in want.items())
        jd("readback.match", 1.0 if same else 0.0, "")
