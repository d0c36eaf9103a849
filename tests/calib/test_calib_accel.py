"""Accel bias/scale (pass 1) and gravity matrix (pass 2)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from station.calib import (
    StaticCapture,
    apply_accel,
    estimate_accel_bias_scale,
    estimate_gravity_matrix,
)

from .spread import SEEDS, check_sigma
from .synth import Unit, gravity_sensor, random_poses

UNIT = Unit()


def _calibrate(rng, unit=UNIT):
    bs = estimate_accel_bias_scale(unit.faces(rng))
    return bs, estimate_gravity_matrix(unit.faces(rng), bs)


def test_bias_scale_sigma_matches_spread():
    rng = np.random.default_rng(10)
    est = [estimate_accel_bias_scale(UNIT.faces(rng)) for _ in range(SEEDS)]
    check_sigma([e.bias.value - UNIT.accel_bias for e in est], [e.bias.sigma for e in est])
    check_sigma([e.scale.value - UNIT.scale_def for e in est], [e.scale.sigma for e in est])


def test_gravity_matrix_sigma_matches_spread():
    rng = np.random.default_rng(11)
    gms = [_calibrate(rng)[1] for _ in range(SEEDS)]
    check_sigma([g.G - UNIT.G_def for g in gms], [g.sigma for g in gms])
    true_tilt = np.degrees(Rotation.from_matrix(_polar_u(UNIT.G_def)).magnitude())
    check_sigma([g.tilt_deg.value - true_tilt for g in gms], [g.tilt_deg.sigma for g in gms])


def _polar_u(g):
    u, _, vt = np.linalg.svd(g)
    return u @ vt


def test_gravity_matrix_reports_the_chip_tilt():
    rng = np.random.default_rng(12)
    _, gm = _calibrate(rng, Unit(cross=0.0))
    # The firmware's G undoes the chip tilt, so its rotation angle is the 2 deg tilt.
    assert abs(gm.tilt_deg.value - 2.0) < 4 * gm.tilt_deg.sigma + 1e-3
    assert gm.non_orthogonality.value < 0.002
    _, gm = _calibrate(rng, Unit())
    assert gm.non_orthogonality.value > 0.005  # 0.5 % cross-axis shows as non-orthogonality


def test_tilt_and_cross_axis_fixed_at_arbitrary_poses():
    rng = np.random.default_rng(13)
    bs, gm = _calibrate(rng)
    poses = random_poses(rng, 50)
    g_true = np.array([gravity_sensor(p) for p in poses])
    raw = UNIT.raw_accel(g_true)
    uncalibrated = (raw - bs.bias.value) / bs.scale.value
    calibrated = apply_accel(raw, bs.bias.value, bs.scale.value, gm.G)
    # Without G the 2 deg tilt alone is ~35 mg; with it the noise-free readings are within 1 mg.
    assert np.max(np.linalg.norm(uncalibrated - g_true, axis=1)) > 0.02
    assert np.max(np.linalg.norm(calibrated - g_true, axis=1)) < 1e-3


def test_level_reads_minus_z_after_calibration():
    rng = np.random.default_rng(14)
    bs, gm = _calibrate(rng)
    a = apply_accel(UNIT.face(rng, "+z").accel, bs.bias.value, bs.scale.value, gm.G).mean(axis=0)
    np.testing.assert_allclose(a, [0, 0, -1], atol=1e-3)


def test_ideal_unit_gives_identity():
    rng = np.random.default_rng(15)
    ideal = Unit(
        accel_bias=np.zeros(3), accel_scale=np.ones(3), tilt=Rotation.identity(), cross=0.0, accel_nd=1e-9
    )
    bs, gm = _calibrate(rng, ideal)
    np.testing.assert_allclose(bs.bias.value, 0, atol=1e-9)
    np.testing.assert_allclose(bs.scale.value, 1, atol=1e-9)
    np.testing.assert_allclose(gm.G, np.eye(3), atol=1e-9)
    assert gm.residual_rms_g < 1e-8


def test_missing_or_mislabelled_faces_are_rejected():
    rng = np.random.default_rng(16)
    faces = UNIT.faces(rng)
    with pytest.raises(ValueError, match="missing"):
        estimate_accel_bias_scale({k: v for k, v in faces.items() if k != "-y"})
    swapped = dict(faces)
    swapped["+x"], swapped["-x"] = _relabel(faces["-x"], None), _relabel(faces["+x"], None)
    with pytest.raises(ValueError, match="filed under"):
        estimate_accel_bias_scale(swapped)
    with pytest.raises(ValueError, match="labelled"):
        estimate_accel_bias_scale({**faces, "+z": _relabel(faces["+z"], "-z")})


def _relabel(cap, face):
    return StaticCapture(cap.t, cap.accel, cap.gyro, face)
