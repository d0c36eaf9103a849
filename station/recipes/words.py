"""Plain words for everything the station can report against a unit or a bay: every measurement of
measurements.REQUIRED_MEASUREMENTS and every failure code, each a short reason (with the measured numbers
filled in) and what to do. The one catalog the operator screen, the line screen, the CLI and the exports use.

Imports nothing of ours (the records store's exports use it too).
tests/recipes/test_words.py scans the source for every code the station emits and fails on one without words."""

from __future__ import annotations

import fnmatch
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from station.recipes.catalog import ALSO_REPORTED

RETEST = "retest once; if it fails again, scrap the unit"
TECH = "call a technician"


@dataclass(frozen=True)
class Words:
    reason: str  # may name {pose}; a measurement's numbers are appended: ": 3025 µg/√Hz, limit 600"
    action: str
    percent: bool = False  # a fraction shown as a percentage (sample loss)


@dataclass(frozen=True)
class Plain:
    reason: str
    action: str

    def line(self) -> str:
        return f"{self.reason} — {self.action}"

    def to_dict(self) -> dict:
        return {"plain": self.reason, "action": self.action}


# ---- measurements: keys are measurements.REQUIRED_MEASUREMENTS' names or patterns covering them ------------
MEASUREMENT_WORDS: dict[str, Words] = {
    "gyro.bias.*": Words("Gyroscope offset too large", RETEST),
    "gyro.scale.*": Words("Gyroscope scale out of range", RETEST),
    "accel.bias.*": Words("Accelerometer offset too large", RETEST),
    "accel.scale.*": Words("Accelerometer scale out of range", RETEST),
    "accel.tilt": Words("Accelerometer chip sits tilted in the unit",
                        "check the unit sits flat in its slot; retest once, then scrap"),
    "agree.*": Words("The station's and the unit's calibration disagree",
                     "retest once; if several units fail this, call a technician to check the fixture"),
    "verify.*.roll_err": Words("Roll wrong after calibration (pose {pose})",
                               "check the unit is clamped in its slot; retest once, then scrap"),
    "verify.*.pitch_err": Words("Pitch wrong after calibration (pose {pose})",
                                "check the unit is clamped in its slot; retest once, then scrap"),
    "verify.*.norm_err": Words("Gravity reads wrong after calibration (pose {pose})", RETEST),
    "verify.*.vector_err": Words("Gravity direction wrong after calibration (pose {pose})",
                                 "check the unit is clamped in its slot; retest once, then scrap"),
    "verify.*.err": Words("Turn measured wrong after calibration ({pose})", RETEST),
    "noise.accel": Words("Accelerometer too noisy", "check the unit's mounting; retest once, then scrap"),
    "noise.gyro": Words("Gyroscope too noisy", "check the unit's mounting; retest once, then scrap"),
    "tilt.stability": Words("The unit shifted in its slot between the two passes",
                            "clamp the unit firmly; retest once, then scrap"),
    "link.sample_loss": Words("The unit's data stream lost samples",
                              "check the unit's cable and connector, then retest", percent=True),
    "link.frame_error_rate": Words("The unit's connection garbles data",
                                   "check the unit's cable and connector, then retest", percent=True),
    "temperature": Words("Unit temperature out of range",
                         "let the unit reach room temperature, then retest"),
    "readback.match": Words("The unit did not store its calibration (read back differs)", RETEST),
}

# ---- failure codes: exact codes first; `*` entries cover codes built from a device's own names -------------
CODE_WORDS: dict[str, Words] = {
    # the operator or the station ended the run
    "ABORTED": Words("The run was aborted", "unload the plate; retest the units"),
    "STOPPED": Words("The run was stopped before it was complete", "unload the plate; retest the units"),
    "CANCELLED": Words("The run was cancelled", "unload the plate; retest the units"),
    "ESTOP": Words("Emergency stop: the run stopped", "make the fixture safe; a technician resets the bay"),
    "STATION_STOPPED": Words("The station stopped during the run (recorded on restart)", "retest the units"),
    "STEP_CRASH": Words("The station had an internal error", f"{TECH}; retest the units"),
    "PREFLIGHT_REFUSED": Words("The recipe refuses a plate with a unit that failed its checks; nothing moved",
                               "fix or remove that unit, then start the plate again"),
    "NO_UNITS": Words("No unit passed its checks before the run; nothing moved",
                      "check every unit sits in its slot with its cable plugged in"),
    # the unit and its connection
    "PORT_IN_USE": Words("The slot's port is used by another program", f"{TECH}"),
    "PORT_UNAVAILABLE": Words("The slot's port cannot be opened", f"check the slot's cable; else {TECH}"),
    "NO_RESPONSE": Words("The unit does not answer",
                         "check it sits firmly in the slot and its cable is plugged in, then retest"),
    "UNIT_ERROR": Words("The unit reported an error", RETEST),
    "SERIAL_MISMATCH": Words("The unit in this slot is not the one scanned",
                             "check the slot, scan the unit in it again"),
    "LINK_LOST": Words("The unit stopped talking to the station",
                       "check its cable and that it sits firmly in the slot, then retest"),
    "LINK_ERRORS": Words("The connection to the unit is unreliable", "check the cable and connector, then retest"),
    "STREAM_STALLED": Words("The unit stopped sending measurements", "check its cable, then retest"),
    "UNIT_REBOOTED": Words("The unit restarted during the run (power glitch)",
                           "check its power and cable, then retest"),
    # calibration
    "FACE_MISMATCH": Words("The unit saw the wrong side up: mounted the wrong way round?",
                           "mount it the right way round, then retest"),
    "CASE_FRAME": Words("The unit did not take its case-frame calibration", RETEST),
    "CAL_MOVED": Words("The unit moved during its calibration captures",
                       "clamp it firmly, keep the fixture still, retest"),
    "CAL_AMBIGUOUS": Words("The unit could not tell which side was up",
                           f"check it is mounted square in its slot; retest; if several units, {TECH}"),
    "CAL_TURN_NOT_360": Words("The unit measured the calibration turn wrong", RETEST),
    "CAL_OUT_OF_ORDER": Words("The unit lost its place in the calibration", "retest the unit"),
    "CAL_SENSOR_FAULT": Words("The unit's temperature sensor is broken", "scrap the unit"),
    "CAL_SATURATED": Words("The unit's gyroscope saturated during the turn", f"retest; if it repeats, {TECH}"),
    "CAL_*": Words("The unit refused a calibration step", RETEST),
    # the fixture (gimbal) and the bay
    "GIMBAL_LATCHED": Words("The turntable's emergency stop or alarm is latched",
                            "a technician checks the fixture and resets the bay"),
    "GIMBAL_LINK": Words("The station lost contact with the turntable", TECH),
    "GIMBAL_MOVE_TIMEOUT": Words("The turntable did not reach its position in time", TECH),
    "GIMBAL_ESTOP": Words("Emergency stop on the turntable", "make the fixture safe; a technician resets the bay"),
    "GIMBAL_*": Words("The turntable reported a fault", TECH),
    "BAY_FAILED": Words("The bay failed outside a run", TECH),
    "RUN_ERROR": Words("The last plate ended in an error", "unload the plate; a technician resets the bay"),
    "FIXTURE_CHECK_DUE": Words("The fixture's regular check is due", "a technician checks the fixture"),
    "FIXTURE_CHECK_FAILED": Words("The fixture failed its last check", "a technician checks the fixture"),
}

_UNITS = {"ug/sqrtHz": "µg/√Hz", "deg/s/sqrtHz": "°/s/√Hz", "deg": "°", "deg/s": "°/s", "degC": "°C",
          "z": "σ", "1": ""}


def words_for(code: str) -> Words | None:
    """The entry for a code or measurement name: an exact key, else the most specific pattern."""
    for table in (CODE_WORDS, MEASUREMENT_WORDS):
        if code in table:
            return table[code]
    hits = [k for t in (CODE_WORDS, MEASUREMENT_WORDS) for k in t if "*" in k and fnmatch.fnmatchcase(code, k)]
    if not hits:  # judged against another's limit (a verify turn's own error): that one's words
        alias = next((to for pat, to in ALSO_REPORTED.items() if fnmatch.fnmatchcase(code, pat)), None)
        return words_for(alias) if alias is not None else None
    key = max(hits, key=lambda k: len(k.replace("*", "")))
    return CODE_WORDS.get(key) or MEASUREMENT_WORDS[key]


def fmt_number(v: float) -> str:
    """Three significant digits, never an exponent: 3025.18 → 3025, 0.01234 → 0.0123."""
    if v == 0 or not math.isfinite(v):
        return f"{v:g}"
    digits = math.floor(math.log10(abs(v))) + 1
    s = f"{v:.{max(0, 3 - digits)}f}"
    return s.rstrip("0").rstrip(".") if "." in s else s


def _get(m, key: str):
    return m.get(key) if isinstance(m, Mapping) else getattr(m, key, None)


def _numbers(w: Words, m) -> str:
    value, low, high, unit = (_get(m, k) for k in ("value", "low", "high", "unit"))
    k, unit = (100.0, " %") if w.percent else (1.0, _UNITS.get(unit or "", unit or ""))
    unit = unit if unit in ("", " %", "°", "°C") else f" {unit}"  # 0.2°, 61°C; 600 µg/√Hz, 0.5 °/s

    def q(x):
        return f"{fmt_number(x * k)}{unit}" if x is not None else None

    if low is not None and high is not None and low == high:
        return ""  # a yes/no check (readback.match): the reason says it all
    got = "no value" if value is None or not math.isfinite(value) else q(value)
    if low is None and high is None:
        return f": {got}"
    if low is None:
        limit = f"limit {q(high)}"
    elif high is None:
        limit = f"minimum {q(low)}"
    elif low == -high:
        limit = f"limit ±{q(high)}"
    else:
        limit = f"allowed {q(low)} to {q(high)}"
    return f": {got}, {limit}"


def explain(code: str | None, measurements: Iterable = ()) -> Plain | None:
    """Plain words for a failure code; a measurement's code gets its numbers from `measurements` (objects or
    dicts with name, value, unit, low, high). None for no code; an unknown code says so rather than guess."""
    if not code:
        return None
    w = words_for(code)
    if w is None:
        return Plain(f"Unexpected failure {code}", TECH)
    pose = code.split(".")[1] if code.startswith("verify.") and code.count(".") >= 2 else ""
    reason = w.reason.format(pose=pose)
    m = next((m for m in measurements if _get(m, "name") == code), None)
    if m is not None:
        reason += _numbers(w, m)
    return Plain(reason, w.action)


def explain_dict(code: str | None, measurements: Iterable = ()) -> dict:
    """{"plain", "action"} for a status or an export row ({} for no code)."""
    p = explain(code, measurements)
    return p.to_dict() if p is not None else {}
