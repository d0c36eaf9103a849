"""The measurements the engine reports, each with the unit it reports in. A recipe must give a limit for every
one its plan will produce, so nothing is ever reported without a pass/fail; the engine imports these names
instead of spelling them again. `*` in a name stands for a verify step's `name`."""

from __future__ import annotations

import fnmatch
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Literal

from station.engine.plan import Calibrate, Limit, Plan, ReadBack, Step, VerifyPose, VerifyTurn

When = Literal["always", "calibration", "verify_pose", "verify_turn", "read_back"]


@dataclass(frozen=True)
class Measurement:
    unit: str
    meaning: str
    when: When  # which plan content makes the engine produce it


_CAL_PARAMS: dict[str, tuple[str, str]] = {
    "gyro.bias.x": ("deg/s", "gyro bias, x (roll)"),
    "gyro.bias.y": ("deg/s", "gyro bias, y (pitch)"),
    "gyro.scale.x": ("1", "gyro scale, x (the turn's integral / 360°)"),
    "gyro.scale.y": ("1", "gyro scale, y"),
    **{f"accel.bias.{a}": ("g", f"accelerometer bias, {a}") for a in "xyz"},
    **{f"accel.scale.{a}": ("1", f"accelerometer scale, {a}") for a in "xyz"},
    "accel.tilt": ("deg", "rotation angle of the gravity matrix' orthogonal part (chip tilt)"),
}

REQUIRED_MEASUREMENTS: Mapping[str, Measurement] = {
    **{name: Measurement(unit, f"the unit's {m}", "calibration") for name, (unit, m) in _CAL_PARAMS.items()},
    **{
        f"agree.{name}": Measurement("z", f"(host − unit) / σ_combined for {name}", "calibration")
        for name in _CAL_PARAMS
    },
    "verify.*.roll_err": Measurement("deg", "calibrated roll − the pose's roll", "verify_pose"),
    "verify.*.pitch_err": Measurement("deg", "calibrated pitch − the pose's pitch", "verify_pose"),
    "verify.*.norm_err": Measurement("mg", "|calibrated accel| − 1 g", "verify_pose"),
    "verify.*.err": Measurement("deg", "integrated calibrated rate − the turn's angle", "verify_turn"),
    "noise.accel": Measurement("ug/sqrtHz", "accelerometer noise density, worst axis", "always"),
    "noise.gyro": Measurement("deg/s/sqrtHz", "gyro noise density, worst axis", "always"),
    "verify.*.vector_err": Measurement("mg", "calibrated accel − the pose's gravity vector, magnitude", "verify_pose"),
    "tilt.stability": Measurement("deg", "rotation between the gravity directions of the two six-face passes",
                                  "calibration"),
    "link.sample_loss": Measurement("1", "samples missing from the stream / samples expected", "always"),
    "link.frame_error_rate": Measurement(
        "1", "bad frames / frames received over the run (0.001 = 0.1 %)", "always"
    ),
    "temperature": Measurement("degC", "the unit's temperature sensor, mean over the run", "always"),
    "readback.match": Measurement(
        "1", "1 when the stored calibration reads back as written, else 0", "read_back"
    ),
}


def expected_measurements(steps: Iterable[Step], calibrates: bool) -> dict[str, Measurement]:
    """Concrete names (verify patterns filled in with the steps' names) the engine will report for a plan."""
    steps = list(steps)
    names = {
        VerifyPose: [s.name for s in steps if isinstance(s, VerifyPose)],
        VerifyTurn: [s.name for s in steps if isinstance(s, VerifyTurn)],
    }
    produced = {
        "always": True,
        "calibration": calibrates,
        "read_back": any(isinstance(s, ReadBack) for s in steps),
    }
    out: dict[str, Measurement] = {}
    for name, m in REQUIRED_MEASUREMENTS.items():
        if produced.get(m.when, False):
            out[name] = m
        elif m.when in ("verify_pose", "verify_turn"):
            for v in names[VerifyPose if m.when == "verify_pose" else VerifyTurn]:
                out[name.replace("*", v)] = m
    return out


def resolve_limits(
    given: Mapping[str, Limit], expected: Mapping[str, Measurement]
) -> tuple[dict[str, Limit], list[tuple[str, str]], list[str]]:
    """Expand `*` keys over the expected names (an exact key wins over a pattern).

    Returns (limits by concrete name, errors as (field, problem), warnings)."""
    errors: list[tuple[str, str]] = []
    warnings: list[str] = []
    out: dict[str, Limit] = {}
    patterns = {k: v for k, v in given.items() if "*" in k}
    for key, lim in given.items():
        if "*" not in key:
            if key not in expected:
                warnings.append(f"limits.{key}: no step of this recipe produces this measurement")
            out[key] = lim
    for key in patterns:
        if not fnmatch.filter(expected, key):
            errors.append((f"limits.{key}", "pattern matches no measurement this recipe produces"))
    for name, m in expected.items():
        if name not in out:
            hits = [k for k in patterns if fnmatch.fnmatchcase(name, k)]
            if len(hits) > 1:
                errors.append((f"limits.{hits[1]}", f"{name} is matched by both {hits[0]!r} and {hits[1]!r}"))
                continue
            if not hits:
                errors.append(
                    (f"limits.{name}", f"missing: the engine reports {name} ({m.meaning}, {m.unit})")
                )
                continue
            out[name] = patterns[hits[0]]
        key = name if name in given else next(k for k in patterns if fnmatch.fnmatchcase(name, k))
        if out[name].unit != m.unit:
            errors.append((f"limits.{key}.unit", f"{name} is reported in {m.unit!r}, got {out[name].unit!r}"))
    return out, errors, warnings


def plan_measurements(plan: Plan) -> dict[str, Measurement]:
    """What the engine should report for this plan (names and units)."""
    return expected_measurements(plan.steps, any(isinstance(s, Calibrate) for s in plan.steps))
