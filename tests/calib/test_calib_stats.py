"""Noise density, mean uncertainty under correlated noise, static-ness, temperature compensation."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from station.calib import StaticCapture, is_static, mean_estimate, noise_density, temperature_compensate

from .spread import check_sigma
from .synth import ACCEL_ND, GYRO_ND, Unit, gravity_sensor

UNIT = Unit()


@pytest.mark.parametrize("fs", [500.0, 100.0])
def test_noise_density_recovers_the_model(fs):
    cap = UNIT.face(np.random.default_rng(20), "+z", fs=fs, n=4000)
    nd_a = noise_density(cap.accel, cap.t)
    nd_g = noise_density(cap.gyro, cap.t)
    # The raw accel carries the scale: density in raw units = scale * model density.
    np.testing.assert_allclose(nd_a, ACCEL_ND * UNIT.accel_scale, rtol=0.05)
    np.testing.assert_allclose(nd_g, GYRO_ND, rtol=0.05)


def _ar1(rng, n, rho, sigma):
    e = rng.normal(0, sigma * np.sqrt(1 - rho**2), n)
    x = np.empty(n)
    x[0] = rng.normal(0, sigma)
    for i in range(1, n):
        x[i] = rho * x[i - 1] + e[i]
    return x


def test_autocorrelated_noise_inflates_the_sigma():
    rng = np.random.default_rng(21)
    runs = [_ar1(rng, 1000, 0.8, 1.0)[:, None] for _ in range(200)]
    est = [mean_estimate(x)[0] for x in runs]
    check_sigma([e.value for e in est], [e.sigma for e in est])
    white = [mean_estimate(x, autocorr=False)[0].sigma for x in runs]
    # The white-noise sigma would claim sqrt((1 + 0.8) / (1 - 0.8)) = 3 times too much precision.
    assert 2.5 < np.mean([e.sigma for e in est]) / np.mean(white) < 3.5


def test_white_noise_is_barely_inflated():
    rng = np.random.default_rng(22)
    infl = [mean_estimate(rng.normal(size=(1000, 3)))[2] for _ in range(50)]
    assert np.all(np.array(infl) >= 1.0)
    assert np.mean(infl) < 1.03


def test_clean_captures_are_static():
    rng = np.random.default_rng(23)
    checks = [is_static(UNIT.face(rng, f)) for f in ("+z", "-x") for _ in range(50)]
    assert all(c.static for c in checks), [c for c in checks if not c.static]


def _splice(a: StaticCapture, b: StaticCapture, at: int) -> StaticCapture:
    return StaticCapture(
        a.t, np.vstack([a.accel[:at], b.accel[at:]]), np.vstack([a.gyro[:at], b.gyro[at:]]), a.face
    )


def test_a_bump_mid_capture_is_flagged():
    rng = np.random.default_rng(24)
    level = UNIT.face(rng, "+z")
    bumped = UNIT.static(rng, Rotation.from_euler("x", 0.5, degrees=True))
    check = is_static(_splice(level, bumped, 600))
    assert not check.static
    assert check.worst.startswith("accel[y]")


def test_a_slow_drift_is_flagged():
    rng = np.random.default_rng(25)
    cap = UNIT.face(rng, "+z")
    ang = np.linspace(0, np.radians(0.3), cap.t.size)  # creeping 0.3 deg tilt about y over 2 s
    g = np.array([gravity_sensor(Rotation.from_rotvec([0, a, 0])) for a in ang])
    accel = cap.accel - UNIT.raw_accel(g[0]) + UNIT.raw_accel(g)
    # The gyro's 0.15 deg/s rate is within its noise floor here; the accel must catch the creep on its own.
    assert not is_static(StaticCapture(cap.t, accel, cap.gyro, "+z")).static


def test_a_rotation_seen_only_by_the_gyro_is_flagged():
    rng = np.random.default_rng(26)
    cap = UNIT.face(rng, "+z")
    gyro = cap.gyro.copy()
    gyro[500:, 0] += 0.3  # e.g. the start of a slow roll, before the accel shows it
    check = is_static(StaticCapture(cap.t, cap.accel, gyro, "+z"))
    assert not check.static
    assert check.worst.startswith("gyro[x]")


def test_tiny_offsets_below_the_floor_pass():
    rng = np.random.default_rng(27)
    quiet = Unit(accel_nd=1e-7, gyro_nd=1e-6)
    cap = quiet.face(rng, "+z")
    accel = cap.accel.copy()
    accel[500:, 0] += 1e-4  # 0.1 mg step: many sigmas of this quiet noise, but below the 0.5 mg floor
    assert is_static(StaticCapture(cap.t, accel, cap.gyro)).static


def test_temperature_compensate():
    v = np.ones((4, 3))
    coeff = np.array([1e-3, -2e-3, 0.0])
    np.testing.assert_allclose(
        temperature_compensate(v, 35.0, coeff), np.broadcast_to(1 - coeff * 10, v.shape)
    )
    temp = np.array([25.0, 30.0, 20.0, 25.0])
    out = temperature_compensate(v, temp, coeff)
    np.testing.assert_allclose(out[1], 1 - coeff * 5)
    np.testing.assert_allclose(out[2], 1 + coeff * 5)
    np.testing.assert_allclose(temperature_compensate(v, 40.0, coeff, t_ref=40.0), v)
