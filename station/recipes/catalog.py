"""The measurement catalog: every measurement the engine reports, with the unit it reports in, what it means,
when the engine produces it, and its physical range (a noise density or a magnitude cannot be negative, a
fraction lies in [0, 1]). `*` in a name stands for a verify step's `name`.

Imports nothing of ours: the recipe checker (station.recipes.measurements), the dashboard's analytics (control
limits clamped at the physical bound) and the exports all read it."""

from __future__ import annotations

import fnmatch
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

When = Literal["always", "calibration", "verify_pose", "verify_turn", "read_back"]


@dataclass(frozen=True)
class MeasurementSpec:
    """What a measurement is, the catalog's entry for it (its values are station.results.MeasuredValue)."""

    unit: str
    meaning: str
    when: When  # which plan content makes the engine produce it
    # The values the quantity can physically take (None: unbounded that side). Control limits are clamped to
    # it: mean − 3σ of a noise density may be negative, the noise never is.
    lower: float | None = None
    upper: float | None = None


_CAL_PARAMS: dict[str, tuple[str, str, float | None]] = {
    "gyro.bias.x": ("deg/s", "gyro bias, x (roll)", None),
    "gyro.bias.y": ("deg/s", "gyro bias, y (pitch)", None),
    "gyro.scale.x": ("1", "gyro scale, x (the turn's integral / 360°)", None),
    "gyro.scale.y": ("1", "gyro scale, y", None),
    **{f"accel.bias.{a}": ("g", f"accelerometer bias, {a}", None) for a in "xyz"},
    **{f"accel.scale.{a}": ("1", f"accelerometer scale, {a}", None) for a in "xyz"},
    # an angle of rotation, never negative
    "accel.tilt": ("deg", "rotation angle of the gravity matrix' orthogonal part (chip tilt)", 0.0),
}

REQUIRED_MEASUREMENTS: Mapping[str, MeasurementSpec] = {
    **{name: MeasurementSpec(unit, f"the unit's {m}", "calibration", lower=lo)
       for name, (unit, m, lo) in _CAL_PARAMS.items()},
    **{
        f"agree.{name}": MeasurementSpec("z", f"(host − unit) / σ_combined for {name}", "calibration")
        for name in _CAL_PARAMS
    },
    "verify.*.roll_err": MeasurementSpec("deg", "calibrated roll − the pose's roll", "verify_pose"),
    "verify.*.pitch_err": MeasurementSpec("deg", "calibrated pitch − the pose's pitch", "verify_pose"),
    # |a| − 1 g: |a| ≥ 0, so never below −1 g
    "verify.*.norm_err": MeasurementSpec("mg", "|calibrated accel| − 1 g", "verify_pose", lower=-1000.0),
    "verify.*.err": MeasurementSpec("deg", "integrated calibrated rate − the turn's angle", "verify_turn"),
    "noise.accel": MeasurementSpec("ug/sqrtHz", "accelerometer noise density, worst axis", "always", lower=0.0),
    "noise.gyro": MeasurementSpec("deg/s/sqrtHz", "gyro noise density, worst axis", "always", lower=0.0),
    "verify.*.vector_err": MeasurementSpec("mg", "calibrated accel − the pose's gravity vector, magnitude",
                                       "verify_pose", lower=0.0),
    "tilt.stability": MeasurementSpec("deg", "rotation between the gravity directions of the two six-face passes",
                                  "calibration", lower=0.0),
    "link.sample_loss": MeasurementSpec("1", "samples missing from the stream / samples expected", "always",
                                    lower=0.0, upper=1.0),
    "link.frame_error_rate": MeasurementSpec(
        "1", "bad frames / frames received over the run (0.001 = 0.1 %)", "always", lower=0.0, upper=1.0
    ),
    "temperature": MeasurementSpec("degC", "the unit's temperature sensor, mean over the run", "always",
                               lower=-273.15),
    "readback.match": MeasurementSpec(
        "1", "1 when the stored calibration reads back as written, else 0", "read_back", lower=0.0, upper=1.0
    ),
}


# Reported too, but judged against another's limit, so no recipe names them: each verify turn's own error
# (verify.<step>.turn_err) is judged against verify.turn.err's limit.
ALSO_REPORTED: Mapping[str, str] = {"verify.*.turn_err": "verify.*.err"}


def catalog_entry(name: str) -> MeasurementSpec | None:
    """The catalog's entry for a concrete name (verify.level.norm_err), or for a calibration parameter of
    that name; None for a name the catalog does not know (accel.G.0.1)."""
    if name in REQUIRED_MEASUREMENTS:
        return REQUIRED_MEASUREMENTS[name]
    for pattern, same in ALSO_REPORTED.items():
        if fnmatch.fnmatchcase(name, pattern):
            return REQUIRED_MEASUREMENTS[same]
    hits = [k for k in REQUIRED_MEASUREMENTS if "*" in k and fnmatch.fnmatchcase(name, k)]
    return REQUIRED_MEASUREMENTS[hits[0]] if len(hits) == 1 else None
