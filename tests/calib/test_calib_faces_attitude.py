"""Face detection and roll/pitch formulas against hand-written tables."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from station.calib import FACE_VECTORS, detect_face, expected_roll_pitch, gravity_in_sensor, roll_pitch

from .synth import GIMBAL, gimbal


@pytest.mark.parametrize(
    ("mean", "face"),
    [
        ((0, 0, -1), "+z"),
        ((0, 0, 1), "-z"),
        ((0, -1, 0), "+y"),
        ((0, 1, 0), "-y"),
        ((-1, 0, 0), "+x"),
        ((1, 0, 0), "-x"),
        ((0.02, -0.03, -0.98), "+z"),  # small bias and tilt
        ((0.2, 0.2, -0.9), "+z"),  # others' norm 0.28 <= 0.35
        ((0, 0, -0.8), "+z"),  # exactly at the dominant threshold
        ((0, 0.35, -0.9), "+z"),  # exactly at the others threshold
        ((0, 0, -0.79), None),  # too weak
        ((0.3, 0.3, -0.9), None),  # others' norm 0.42 > 0.35
        ((0.7, 0, -0.7), None),  # 45 deg between faces
        ((0.577, 0.577, 0.577), None),  # corner
        ((0, 0, 0), None),  # free fall / dead sensor
        ((np.nan, 0, -1), None),
        ((0, 0, -3.0), "+z"),  # saturated but unambiguous
    ],
)
def test_detect_face_table(mean, face):
    assert detect_face(np.array(mean, dtype=float)) == face


@given(st.lists(st.floats(-0.799, 0.799), min_size=3, max_size=3))
def test_no_face_when_no_axis_dominates(m):
    assert detect_face(np.array(m)) is None


@given(
    st.integers(0, 2),
    st.floats(0.8, 1.5),
    st.sampled_from([-1.0, 1.0]),
    st.floats(0.351, 1.0),
    st.floats(0, 2 * np.pi),
)
def test_no_face_when_others_too_large(k, dominant, sign, others_norm, phi):
    m = np.zeros(3)
    m[k] = sign * dominant
    rest = [i for i in range(3) if i != k]
    m[rest] = others_norm * np.array([np.cos(phi), np.sin(phi)])
    assert detect_face(m) is None


@pytest.mark.parametrize("face", list(GIMBAL))
def test_gimbal_poses_put_the_named_face_up(face):
    # The procedure's gimbal table and our face vectors must agree (checked in code, not by eye).
    g = gravity_in_sensor(gimbal(*GIMBAL[face]))
    np.testing.assert_allclose(g, FACE_VECTORS[face], atol=1e-12)
    assert detect_face(g) == face


@pytest.mark.parametrize(
    ("a", "rp"),
    [
        ((0, 0, -1), (0, 0)),
        ((0, -0.5, -0.8660254), (30, 0)),
        ((0, 0.5, -0.8660254), (-30, 0)),
        ((0.5, 0, -0.8660254), (0, 30)),
        ((-0.5, 0, -0.8660254), (0, -30)),
        ((0, 0, 1), (180, 0)),  # upside down: atan2(-0, -1) = 180
        ((0, -1, 0), (90, 0)),
        ((1, 0, 0), (0, 90)),
    ],
)
def test_roll_pitch_table(a, rp):
    np.testing.assert_allclose(roll_pitch(np.array(a)), rp, atol=1e-5)


def _rx(d):
    return Rotation.from_euler("x", d, degrees=True)


def _ry(d):
    return Rotation.from_euler("y", d, degrees=True)


@pytest.mark.parametrize(
    ("pose", "rp"),
    [
        (Rotation.identity(), (0, 0)),
        (_rx(30), (30, 0)),
        (_rx(-30), (-30, 0)),
        (_ry(30), (0, 30)),
        (_ry(-30), (0, -30)),
        # Euler order: pitch applied after roll in the world frame -> the formulas give both back exactly.
        (_ry(30) * _rx(30), (30, 30)),
        (_ry(-30) * _rx(30), (30, -30)),
        # Gimbal order Rx * Ry: a = (cos30 sin30, -sin30, -cos30 cos30) = (0.4330, -0.5, -0.75):
        # roll = atan2(0.5, 0.75) = 33.690, pitch = asin(0.4330) = 25.659.
        (_rx(30) * _ry(30), (33.690, 25.659)),
    ],
)
def test_expected_roll_pitch_table(pose, rp):
    np.testing.assert_allclose(expected_roll_pitch(pose), rp, atol=2e-3)


def test_roll_pitch_vectorised():
    a = np.array([[0, 0, -1.0], [0.5, 0, -0.8660254]])
    np.testing.assert_allclose(roll_pitch(a), [[0, 0], [0, 30]], atol=1e-5)


def test_the_calibration_math_and_the_wire_codec_name_the_same_faces():
    # station.calib may import nothing of ours, so it keeps its own face table: held to the protocol's here
    from station import calib
    from station.protocol.messages import FACE_GRAVITY, FACES

    assert sorted(calib.FACES) == sorted(FACES) and len(calib.FACES) == len(FACES) == 6
    for face in FACES:
        assert calib.FACE_VECTORS[face].tolist() == list(FACE_GRAVITY[face]), face
