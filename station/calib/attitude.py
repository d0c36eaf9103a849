"""Roll/pitch from a gravity vector, and the roll/pitch a pose should produce."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

# Gravity (pointing down) in world axes with z up; the accel convention reads this vector in sensor axes.
GRAVITY_WORLD = np.array([0.0, 0.0, -1.0])


def roll_pitch(a: np.ndarray) -> np.ndarray:
    """(roll, pitch) in deg from gravity in sensor axes; a (3,) -> (2,), a (N,3) -> (N,2).

    roll = atan2(-a_y, -a_z), pitch = atan2(a_x, sqrt(a_y^2 + a_z^2)).
    """
    v = np.asarray(a, dtype=float)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    # "+ 0.0" turns -0.0 into +0.0: exact-zero inputs then give roll = +180 upside down and roll = 0 at
    # pitch +-90 (where roll is undefined), instead of a sign that depends on how a zero was produced.
    roll = np.degrees(np.arctan2(-y + 0.0, -z + 0.0))
    pitch = np.degrees(np.arctan2(x, np.hypot(y, z)))
    return np.stack([roll, pitch], axis=-1)


def gravity_in_sensor(rotation: Rotation) -> np.ndarray:
    """R^T (0,0,-1) for R sensor->world: what an ideal accel reads at that pose (g)."""
    return rotation.inv().apply(GRAVITY_WORLD)


def expected_roll_pitch(rotation: Rotation) -> np.ndarray:
    """(roll, pitch) in deg an ideal sensor reports at pose R (sensor->world)."""
    return roll_pitch(gravity_in_sensor(rotation))


def wrap_deg(x: np.ndarray | float) -> np.ndarray:
    """Wrap angle differences into [-180, 180) so a roll error near +-180 deg is small, not ~360."""
    return (np.asarray(x, dtype=float) + 180.0) % 360.0 - 180.0
