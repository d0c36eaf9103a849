"""Faces and poses of the two-axis gimbal, R = Rx(outer)·Ry(inner) (sensor to world, world z up).

The face table is the manual's interpretation; `face_at` computes which face is up from the rotation
itself, so the table is checked by the math (see tests) and a hand-written pose against the face it claims.
The faces themselves, their names and order, are the unit's (station.protocol.messages.FACES, whose index is
the wire value): the table has one pose for each of them, in that order (tests/recipes/test_standard.py)."""

from __future__ import annotations

import math

import numpy as np

# face that is up -> (outer, inner) in degrees
FACE_POSES: dict[str, tuple[float, float]] = {
    "+z": (0.0, 0.0),
    "-z": (180.0, 0.0),
    "+y": (90.0, 0.0),
    "-y": (-90.0, 0.0),
    "+x": (0.0, -90.0),
    "-x": (0.0, 90.0),
}

# A face counts as up when the sensor axis is within this of world up: the unit's own face detector wants
# the axis within ~37° (|a| ≥ 0.8 g); a recipe pose should be a clean face, so we ask for much less.
FACE_TOLERANCE_DEG = 5.0


def rotation(outer: float, inner: float) -> np.ndarray:
    o, i = math.radians(outer), math.radians(inner)
    rx = np.array([[1, 0, 0], [0, math.cos(o), -math.sin(o)], [0, math.sin(o), math.cos(o)]])
    ry = np.array([[math.cos(i), 0, math.sin(i)], [0, 1, 0], [-math.sin(i), 0, math.cos(i)]])
    return rx @ ry


def gravity_in_sensor(outer: float, inner: float) -> np.ndarray:
    """What a perfect accelerometer reads at the pose, in g: level +z up reads (0, 0, -1)."""
    return rotation(outer, inner).T @ np.array([0.0, 0.0, -1.0])


def face_at(outer: float, inner: float) -> str | None:
    """The face that is up at this pose, or None when no sensor axis is within FACE_TOLERANCE_DEG of up."""
    up = -gravity_in_sensor(outer, inner)
    k = int(np.argmax(np.abs(up)))
    if abs(up[k]) < math.cos(math.radians(FACE_TOLERANCE_DEG)):
        return None
    return ("+" if up[k] > 0 else "-") + "xyz"[k]


def is_roll_axis(inner: float) -> bool:
    """An outer-axis turn is a pure roll about the sensor's x only with the inner axis at 0 or 180°."""
    return abs(math.remainder(inner, 180.0)) < 1e-9
