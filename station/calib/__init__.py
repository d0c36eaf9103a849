"""Independent calibration math for NT-ARS units (numpy/scipy only; imports nothing else of the station).

Re-estimates from a recorded, temperature-compensated raw stream what the firmware computes, each value with
its uncertainty from the measured noise. See docs/calibration-math.md.
"""

from .accel import apply_accel, estimate_accel_bias_scale, estimate_gravity_matrix, fit_gravity_matrix
from .attitude import expected_roll_pitch, gravity_in_sensor, roll_pitch
from .compare import agreement
from .faces import FACE_VECTORS, FACES, detect_face
from .gyro import apply_gyro, estimate_gyro_bias, estimate_gyro_scale, integrate_rate
from .model import (
    AccelBiasScale,
    Estimate,
    GravityMatrix,
    GyroBias,
    GyroScale,
    StaticCapture,
    StaticCheck,
    Turn,
)
from .procedure import Calibration, estimate_all
from .stats import is_static, mean_estimate, noise_density, sample_rate, temperature_compensate
from .verify import PoseError, TurnError, verify_static, verify_turn

__all__ = [
    "FACES",
    "FACE_VECTORS",
    "AccelBiasScale",
    "Calibration",
    "Estimate",
    "GravityMatrix",
    "GyroBias",
    "GyroScale",
    "PoseError",
    "StaticCapture",
    "StaticCheck",
    "Turn",
    "TurnError",
    "agreement",
    "apply_accel",
    "apply_gyro",
    "detect_face",
    "estimate_accel_bias_scale",
    "estimate_all",
    "estimate_gravity_matrix",
    "estimate_gyro_bias",
    "estimate_gyro_scale",
    "expected_roll_pitch",
    "fit_gravity_matrix",
    "gravity_in_sensor",
    "integrate_rate",
    "is_static",
    "mean_estimate",
    "noise_density",
    "roll_pitch",
    "sample_rate",
    "temperature_compensate",
    "verify_static",
    "verify_turn",
]
