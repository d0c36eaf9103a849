"""Verification of a calibration against known poses and known turn angles."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .attitude import expected_roll_pitch, gravity_in_sensor, roll_pitch, wrap_deg
from .gyro import GYRO_AXES, integrate_rate
from .model import StaticCapture, Turn
from .procedure import Calibration


@dataclass(frozen=True)
class PoseError:
    roll_err_deg: float  # measured - expected, wrapped to [-180, 180)
    pitch_err_deg: float
    norm_err_mg: float  # |a| - 1 g
    vector_err_mg: float  # |a - R^T (0,0,-1)|


@dataclass(frozen=True)
class TurnError:
    axis: str
    measured_deg: float  # integral of the calibrated rate about the axis
    error_deg: float  # measured - true (signed: a turn the wrong way round is a large error)


def verify_static(capture: StaticCapture, pose: Rotation, cal: Calibration) -> PoseError:
    """Errors of the calibrated mean accel of a static capture taken at a known pose (R sensor->world)."""
    a = cal.calibrate_accel(capture.accel).mean(axis=0)
    rp = roll_pitch(a)
    exp = expected_roll_pitch(pose)
    return PoseError(
        roll_err_deg=float(wrap_deg(rp[0] - exp[0])),
        pitch_err_deg=float(rp[1] - exp[1]),
        norm_err_mg=float((np.linalg.norm(a) - 1.0) * 1e3),
        vector_err_mg=float(np.linalg.norm(a - gravity_in_sensor(pose)) * 1e3),
    )


def verify_turn(turn: Turn, true_angle_deg: float, cal: Calibration) -> TurnError:
    """Integrated calibrated rate about the turn's axis (given, or the larger |integral|) minus the truth."""
    theta = integrate_rate(turn.t, cal.calibrate_gyro(turn.gyro))
    k = GYRO_AXES.index(turn.axis) if turn.axis is not None else int(np.argmax(np.abs(theta)))
    return TurnError(
        axis=GYRO_AXES[k], measured_deg=float(theta[k]), error_deg=float(theta[k] - true_angle_deg)
    )
