"""The whole procedure, verification at known poses/turns, and host-versus-unit agreement."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from station.calib import Estimate, agreement, estimate_all, verify_static, verify_turn

from .synth import Unit, gimbal, random_poses

UNIT = Unit()


@pytest.fixture(scope="module")
def cal():
    return estimate_all(**UNIT.procedure(np.random.default_rng(30)))


def _within(est: Estimate, truth, k=4.0):
    return np.all(np.abs(est.value - truth) <= k * est.sigma)


def test_estimate_all_recovers_every_parameter(cal):
    assert _within(cal.gyro_bias, UNIT.gyro_bias)
    assert _within(cal.gyro_scale, UNIT.gyro_scale)
    assert _within(cal.accel_bias, UNIT.accel_bias)
    assert _within(cal.accel_scale, UNIT.scale_def)
    assert np.all(np.abs(cal.gravity.G - UNIT.G_def) <= 4 * cal.gravity.sigma)
    assert set(cal.turns) == {"x", "y"}
    assert cal.notes == ()
    assert all(c.static for c in cal.static_checks.values())
    assert len(cal.static_checks) == 14


def test_verification_at_known_poses(cal):
    rng = np.random.default_rng(31)
    poses = [gimbal(30, 0), gimbal(0, -30), gimbal(30, 30), *random_poses(rng, 5)]
    for pose in poses:
        err = verify_static(UNIT.static(rng, pose), pose, cal)
        assert err.vector_err_mg < 1.0
        assert abs(err.norm_err_mg) < 1.0
        # 1 mg of error is ~0.06 deg; roll is ill-defined near pitch +-90, so only check it away from there.
        assert abs(err.pitch_err_deg) < 0.06
        if abs(_pitch(pose)) < 60:
            assert abs(err.roll_err_deg) < 0.12


def _pitch(pose: Rotation) -> float:
    g = pose.inv().apply([0, 0, -1.0])
    return float(np.degrees(np.arcsin(np.clip(g[0], -1, 1))))


def test_uncalibrated_unit_fails_verification(cal):
    rng = np.random.default_rng(32)
    pose = gimbal(20, 10)
    other = Unit(tilt=Rotation.from_euler("z", 3, degrees=True) * UNIT.tilt)
    assert verify_static(other.static(rng, pose), pose, cal).vector_err_mg > 5.0


@pytest.mark.parametrize(("axis", "angle"), [("x", 360.0), ("y", -360.0), ("x", -90.0), ("y", 180.0)])
def test_verification_of_known_turns(cal, axis, angle):
    err = verify_turn(UNIT.turn(np.random.default_rng(33), axis, angle=angle), angle, cal)
    assert err.axis == axis
    assert abs(err.error_deg) < 0.1


def test_moved_capture_is_reported_not_fatal():
    rng = np.random.default_rng(34)
    proc = UNIT.procedure(rng)
    good = proc["faces_pass1"]["+y"]
    tilted = UNIT.static(rng, gimbal(91.0, 0))
    proc["faces_pass1"]["+y"] = type(good)(
        good.t, np.vstack([good.accel[:700], tilted.accel[700:]]), good.gyro, "+y"
    )
    cal = estimate_all(**proc)
    assert not cal.static_checks["p1:+y"].static
    assert any(n.startswith("p1:+y moved") for n in cal.notes)


def test_start_not_level_is_noted():
    rng = np.random.default_rng(35)
    proc = UNIT.procedure(rng)
    proc["start_capture"] = UNIT.face(rng, "-z")
    assert any("start capture" in n for n in estimate_all(**proc).notes)


def test_turns_must_cover_x_and_y():
    rng = np.random.default_rng(36)
    proc = UNIT.procedure(rng)
    with pytest.raises(ValueError, match="two turns about x"):
        estimate_all(**{**proc, "turns": [UNIT.turn(rng, "x"), UNIT.turn(rng, "x")]})
    with pytest.raises(ValueError, match="one turn about x and one about y"):
        estimate_all(**{**proc, "turns": [UNIT.turn(rng, "y")]})


def test_agreement():
    host = Estimate(np.array([1.0, 2.0]), np.array([0.1, 0.1]))
    ok, z = agreement(host, [1.2, 2.0])
    assert ok
    np.testing.assert_allclose(z, [2.0, 0.0])
    ok, z = agreement(host, [1.5, 2.0])
    assert not ok
    ok, z = agreement(host, [1.5, 2.0], unit_sigma=[0.1, 0.1])
    assert ok  # combined sigma 0.141 -> z = 3.5
    np.testing.assert_allclose(z[0], 0.5 / np.hypot(0.1, 0.1))
    ok, z = agreement(Estimate(1.0, 0.0), 1.0)
    assert ok and z == 0.0
    ok, z = agreement(Estimate(1.0, 0.0), 1.0 + 1e-12)
    assert not ok and np.isinf(z)
    with pytest.raises(ValueError):
        agreement(host, [1.0, 2.0, 3.0])


def test_host_agrees_with_a_unit_that_computes_the_same(cal):
    # A unit that ran the same definitions on the same samples reports the same numbers.
    ok, _ = agreement(cal.gyro_scale, cal.gyro_scale.value.copy())
    assert ok
    ok, z = agreement(cal.accel_bias, UNIT.accel_bias)
    assert ok, z
