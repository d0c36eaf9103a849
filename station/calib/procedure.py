"""The whole procedure at once: gyro bias, two turns, 6 + 6 faces -> every parameter with its sigma."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from .accel import apply_accel, estimate_accel_bias_scale, estimate_gravity_matrix
from .faces import detect_face
from .gyro import apply_gyro, estimate_gyro_bias, estimate_gyro_scale
from .model import (
    GYRO_AXES,
    Estimate,
    GravityMatrix,
    GyroScale,
    StaticCapture,
    StaticCheck,
    Turn,
    _frozen_mapping,
)
from .stats import is_static


@dataclass(frozen=True, eq=False)
class Calibration:
    """All user-calibratable parameters, plus the per-capture diagnostics they were derived from."""

    gyro_bias: Estimate  # (2,) deg/s
    gyro_scale: Estimate  # (2,) x, y
    accel_bias: Estimate  # (3,) g
    accel_scale: Estimate  # (3,)
    gravity: GravityMatrix
    turns: Mapping[str, GyroScale] = field(default_factory=dict)  # by axis
    static_checks: Mapping[str, StaticCheck] = field(default_factory=dict)  # "gyro_bias", "start", "p1:+z"...
    notes: tuple[str, ...] = ()  # anomalies found but not fatal (moved capture, start not +z up)

    def __post_init__(self) -> None:
        object.__setattr__(self, "turns", _frozen_mapping(self.turns))
        object.__setattr__(self, "static_checks", _frozen_mapping(self.static_checks))

    def calibrate_accel(self, a: np.ndarray) -> np.ndarray:
        return apply_accel(a, self.accel_bias.value, self.accel_scale.value, self.gravity.G)

    def calibrate_gyro(self, w: np.ndarray) -> np.ndarray:
        return apply_gyro(w, self.gyro_bias.value, self.gyro_scale.value)


def estimate_all(
    gyro_bias_capture: StaticCapture,
    start_capture: StaticCapture | None,
    turns: Sequence[Turn],
    faces_pass1: Mapping[str, StaticCapture],
    faces_pass2: Mapping[str, StaticCapture],
    autocorr: bool = True,
) -> Calibration:
    """Run every estimator. Turns are assigned to x/y by their integrals; exactly one of each is required.

    Structural problems (missing faces, a turn that is not a turn, two turns about one axis) raise
    ValueError. A capture that fails the static check, or a start capture not +z up, is recorded in
    ``notes`` and ``static_checks`` instead: the host's job is to report what the unit should have rejected.
    """
    notes: list[str] = []
    checks: dict[str, StaticCheck] = {"gyro_bias": is_static(gyro_bias_capture)}
    if start_capture is not None:
        checks["start"] = is_static(start_capture)
        face = detect_face(start_capture.accel.mean(axis=0))
        if face != "+z":
            notes.append(f"start capture is not +z up (detected {face})")
    for tag, faces in (("p1", faces_pass1), ("p2", faces_pass2)):
        for name, cap in faces.items():
            checks[f"{tag}:{name}"] = is_static(cap)
    notes += [
        f"{name} moved: {c.worst} off by {c.max_deviation:.3g} ({c.max_z:.1f} sigma)"
        for name, c in checks.items()
        if not c.static
    ]

    gb = estimate_gyro_bias(gyro_bias_capture, autocorr=autocorr)
    by_axis: dict[str, GyroScale] = {}
    for turn in turns:
        gs = estimate_gyro_scale(turn, gb)
        if gs.axis in by_axis:
            raise ValueError(f"two turns about {gs.axis}")
        by_axis[gs.axis] = gs
    if set(by_axis) != set(GYRO_AXES):
        raise ValueError(f"need one turn about x and one about y, got {sorted(by_axis)}")
    gyro_scale = Estimate(
        np.array([by_axis[a].scale.value for a in GYRO_AXES]),
        np.array([by_axis[a].scale.sigma for a in GYRO_AXES]),
    )
    bs = estimate_accel_bias_scale(faces_pass1, autocorr=autocorr)
    gm = estimate_gravity_matrix(faces_pass2, bs, autocorr=autocorr)
    return Calibration(
        gyro_bias=gb.bias,
        gyro_scale=gyro_scale,
        accel_bias=bs.bias,
        accel_scale=bs.scale,
        gravity=gm,
        turns=by_axis,
        static_checks=checks,
        notes=tuple(notes),
    )
