"""Plot data for one unit of a run, from its MCAP recording (what the station really captured, not what the
records say it computed): the accelerometer's mean on each calibration face, the gyro integrated over each
calibration turn and over the verification turn, the verification errors per pose, and a thinned roll/pitch
trace. The file is read with station.recording's reader (the layout of docs/recordings.md), decoding only this
unit's topics; a recording cut short still plots up to its last complete chunk."""

from __future__ import annotations

import io
import threading
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from station.protocol.messages import TICK_HZ
from station.recording.cut import cut_unit
from station.recording.layout import MEASUREMENTS, PLOT, RAW_SCALE, SAMPLES, WINDOWS, unit_stream
from station.recording.reader import read_run

TRACE_POINTS = 1500
CURVE_POINTS = 300
FACE_PHASES = ("face-pass1", "face-pass2")
TURN_PHASES = {"turn-x": "x", "turn-y": "y"}


def _thin(n: int, most: int) -> np.ndarray:
    return np.unique(np.linspace(0, n - 1, min(n, most)).round().astype(int)) if n else np.zeros(0, int)


def _col(cols: dict, key: str) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in cols.get(key, [])], dtype=float)


def _integral(t: np.ndarray, rate: np.ndarray) -> np.ndarray:
    """Cumulative trapezoid integral, starting at 0."""
    if len(t) < 2:
        return np.zeros(len(t))
    return np.concatenate([[0.0], np.cumsum(np.diff(t) * (rate[1:] + rate[:-1]) / 2)])


def _curve(t: np.ndarray, angle: np.ndarray) -> dict:
    keep = _thin(len(t), CURVE_POINTS)
    return {"t": (t[keep] - (t[0] if len(t) else 0)).round(4).tolist(), "angle": angle[keep].round(4).tolist()}


def _num(x) -> float | None:
    return None if x is None or not np.isfinite(x) else float(x)


def unit_plots(path: str | Path, serial: str) -> dict:
    run = read_run(path, unit=serial)
    cols = run.topics.get(unit_stream(serial, SAMPLES), {})
    out: dict = {"serial": serial, "truncated": run.truncated, "error": run.error, "samples": 0,
                 "faces": [], "turns": [], "verify_turns": [], "verify": [], "trace": {"t": [], "roll": [],
                                                                                        "pitch": []}}
    if not cols:
        out["error"] = out["error"] or f"the recording has no samples of unit {serial}"
        return out
    tick = np.array(cols["tick"], dtype=np.int64)
    order = np.argsort(tick, kind="stable")
    tick = tick[order]
    t = tick / TICK_HZ
    acc = np.stack([_col(cols, f"a{a}_raw")[order] * RAW_SCALE[f"a{a}_raw"] for a in "xyz"], axis=-1)
    gyro = np.stack([_col(cols, f"g{a}_raw")[order] * RAW_SCALE[f"g{a}_raw"] for a in "xy"], axis=-1)
    gcal = np.stack([_col(cols, f"g{a}")[order] for a in "xy"], axis=-1)
    out["samples"] = len(tick)

    def sel(first: int, last: int) -> np.ndarray:
        return (tick >= first) & (tick <= last)

    # in the order the unit captured them (the turns' integration ranges depend on the window before)
    windows = sorted(run.events(unit_stream(serial, WINDOWS)), key=lambda w: int(w["first_tick"]))
    prev = None
    for w in windows:
        first, last = int(w["first_tick"]), int(w["last_tick"])
        if w["kind"] == "calibrate":
            m = sel(first, last)
            if w.get("phase") in FACE_PHASES and m.any():
                out["faces"].append({"phase": w["phase"], "face": w.get("face"), "n": int(m.sum()),
                                     "mean_g": [_num(v) for v in np.nanmean(acc[m], axis=0)],
                                     "result": w.get("result")})
            elif w.get("phase") in TURN_PHASES and prev is not None:
                # where the firmware integrates: from the end of the capture before to the start of this one
                m = (tick > int(prev["last_tick"])) & (tick < first)
                pm = sel(int(prev["first_tick"]), int(prev["last_tick"]))
                if m.sum() >= 2:
                    bias = np.nanmean(gyro[pm], axis=0) if pm.any() else np.zeros(2)
                    ax = "xy".index(TURN_PHASES[w["phase"]])
                    raw = _integral(t[m], gyro[m, ax])
                    corrected = _integral(t[m], gyro[m, ax] - bias[ax])
                    out["turns"].append({
                        "phase": w["phase"], "axis": TURN_PHASES[w["phase"]], "n": int(m.sum()),
                        "duration_s": float(t[m][-1] - t[m][0]), "integral_deg": _num(raw[-1]),
                        "bias_dps": _num(bias[ax]), "bias_corrected_deg": _num(corrected[-1]),
                        "curve": _curve(t[m], corrected)})
            prev = w
        elif w["kind"] == "verify_turn":
            m = sel(first, last)
            ax = "xy".index(w.get("axis") or "x")
            if m.sum() >= 2:
                angle = _integral(t[m], np.nan_to_num(gcal[m, ax]))
                out["verify_turns"].append({
                    "name": w.get("name"), "axis": w.get("axis"), "degrees": w.get("degrees"),
                    "integral_deg": _num(angle[-1]), "curve": _curve(t[m], angle)})
    out["verify"] = _verify(run.events(unit_stream(serial, MEASUREMENTS)), windows)
    plot = run.topics.get(unit_stream(serial, PLOT)) or cols
    pt = np.array(plot.get("tick", []), dtype=float) / TICK_HZ
    keep = _thin(len(pt), TRACE_POINTS)
    out["trace"] = {"t": (pt[keep] - (pt[0] if len(pt) else 0)).round(3).tolist(),
                    **{k: [_num(v) for v in _col(plot, k)[keep]] for k in ("roll", "pitch")}}
    return out


def _verify(events: list[dict], windows: list[dict]) -> list[dict]:
    """`verify.<pose>.<err>` measurements the station recorded, one row per pose with its gimbal angles."""
    poses = {w["name"]: w.get("pose") for w in windows if w["kind"] == "verify_pose"}
    rows: dict[str, dict] = {}
    for e in events:
        parts = str(e.get("name", "")).split(".")
        if len(parts) != 3 or parts[0] != "verify" or parts[1] not in poses:
            continue
        row = rows.setdefault(parts[1], {"pose": parts[1], "gimbal": poses[parts[1]], "errors": {}})
        row["errors"][parts[2]] = {"value": _num(e.get("value")), "unit": e.get("unit"), "low": e.get("low"),
                                   "high": e.get("high"), "outcome": e.get("outcome")}
    return list(rows.values())


def unit_cut(path: str | Path, serial: str) -> bytes:
    """The unit's own recording cut from its plate's file (station.recording.cut), as the download serves it."""
    out = io.BytesIO()
    cut_unit(path, serial, out)
    return out.getvalue()


class RecordingCache:
    """Recordings do not change once written, so what `make(path, serial)` gives for a few recent ones is kept,
    keyed by the file's resolved path, size and modification time: a file replaced on disk is read again."""

    def __init__(self, make: Callable[[Path, str], Any], size: int = 8) -> None:
        self.make = make
        self.size = size
        self._d: OrderedDict = OrderedDict()
        self._lock = threading.Lock()

    def get(self, path: Path, serial: str) -> Any:
        st = path.stat()
        key = (str(path), st.st_size, st.st_mtime_ns, serial)
        with self._lock:
            if key in self._d:
                self._d.move_to_end(key)
                return self._d[key]
        data = self.make(path, serial)
        with self._lock:
            self._d[key] = data
            while len(self._d) > self.size:
                self._d.popitem(last=False)
        return data
