"""Face names, their nominal gravity vectors, and face detection from a mean accel reading."""

from __future__ import annotations

import numpy as np

# Face = the sensor axis pointing up; the accel reads gravity (down) in sensor axes, so "+z" reads -1 on z.
FACE_VECTORS: dict[str, np.ndarray] = {
    "+x": np.array([-1.0, 0.0, 0.0]),
    "-x": np.array([1.0, 0.0, 0.0]),
    "+y": np.array([0.0, -1.0, 0.0]),
    "-y": np.array([0.0, 1.0, 0.0]),
    "+z": np.array([0.0, 0.0, -1.0]),
    "-z": np.array([0.0, 0.0, 1.0]),
}
for _v in FACE_VECTORS.values():
    _v.setflags(write=False)
FACES: tuple[str, ...] = tuple(FACE_VECTORS)

DOMINANT_MIN_G = 0.8
OTHERS_MAX_G = 0.35


def detect_face(mean_accel: np.ndarray) -> str | None:
    """The face up, if one axis dominates: |m_k| >= 0.8 g and the other two's norm <= 0.35 g; else None."""
    m = np.asarray(mean_accel, dtype=float).reshape(-1)
    if m.shape != (3,) or not np.all(np.isfinite(m)):
        return None
    k = int(np.argmax(np.abs(m)))
    others = np.delete(m, k)
    if abs(m[k]) < DOMINANT_MIN_G or float(np.linalg.norm(others)) > OTHERS_MAX_G:
        return None
    return ("+" if m[k] < 0 else "-") + "xyz"[k]
