"""Gyro bias and scale: recovery of the truth and honesty of the stated sigma."""

import numpy as np
import pytest

from station.calib import (
    GyroBias,
    Turn,
    apply_gyro,
    estimate_gyro_bias,
    estimate_gyro_scale,
    integrate_rate,
)

from .spread import SEEDS, check_sigma
from .synth import Unit

UNIT = Unit()


def test_gyro_bias_sigma_matches_spread():
    rng = np.random.default_rng(1)
    est = [estimate_gyro_bias(UNIT.face(rng, "+z")) for _ in range(SEEDS)]
    err = np.array([e.bias.value - UNIT.gyro_bias for e in est])
    sig = np.array([e.bias.sigma for e in est])
    check_sigma(err, sig)
    # 0.01 deg/s/sqrt(Hz) at 500 Hz -> 0.158 deg/s per sample, / sqrt(1000) for the mean.
    np.testing.assert_allclose(sig.mean(axis=0), 0.01 * np.sqrt(250) / np.sqrt(1000), rtol=0.1)


@pytest.mark.parametrize("axis", ["x", "y"])
def test_gyro_scale_sigma_matches_spread(axis):
    rng = np.random.default_rng(2)
    k = "xy".index(axis)
    err, sig = [], []
    for _ in range(SEEDS):
        gb = estimate_gyro_bias(UNIT.face(rng, "+z"))
        gs = estimate_gyro_scale(UNIT.turn(rng, axis), gb)
        assert gs.axis == axis
        err.append(gs.scale.value - UNIT.gyro_scale[k])
        sig.append(gs.scale.sigma)
    check_sigma(np.array(err), np.array(sig))


@pytest.mark.parametrize("angle", [360.0, -360.0])
@pytest.mark.parametrize("fs", [500.0, 200.0])
def test_gyro_scale_direction_and_rate_independent(angle, fs):
    rng = np.random.default_rng(3)
    gb = estimate_gyro_bias(UNIT.face(rng, "+z", fs=fs, n=600))
    gs = estimate_gyro_scale(UNIT.turn(rng, "y", angle=angle, fs=fs, label=False), gb)
    assert gs.axis == "y"
    assert abs(gs.scale.value - UNIT.gyro_scale[1]) < 4 * gs.scale.sigma
    assert np.sign(gs.theta_deg[1]) == np.sign(angle)


def test_jittered_timestamps_are_used():
    rng = np.random.default_rng(4)
    gb = estimate_gyro_bias(UNIT.face(rng, "+z"))
    turn = UNIT.turn(rng, "x")
    # Resample the same motion on an irregular clock: the integral must follow the timestamps.
    t = np.sort(rng.uniform(turn.t[0], turn.t[-1], turn.t.size))
    t[0], t[-1] = turn.t[0], turn.t[-1]
    gyro = np.column_stack([np.interp(t, turn.t, turn.gyro[:, i]) for i in range(2)])
    gs = estimate_gyro_scale(Turn(t, gyro, "x"), gb)
    assert abs(gs.scale.value - UNIT.gyro_scale[0]) < 1e-3


def test_calibrated_turn_integrates_to_360():
    rng = np.random.default_rng(5)
    gb = estimate_gyro_bias(UNIT.face(rng, "+z"))
    scales = [estimate_gyro_scale(UNIT.turn(rng, a), gb).scale.value for a in "xy"]
    turn = UNIT.turn(rng, "x", angle=-360.0, rate=60.0)
    theta = integrate_rate(turn.t, apply_gyro(turn.gyro, gb.bias.value, np.array(scales)))
    assert abs(theta[0] + 360.0) < 0.1
    assert abs(theta[1]) < 0.1


def test_rejects_wrong_axis_and_non_turns():
    rng = np.random.default_rng(6)
    gb = estimate_gyro_bias(UNIT.face(rng, "+z"))
    with pytest.raises(ValueError, match="expected about y"):
        estimate_gyro_scale(Turn(*_tg(UNIT.turn(rng, "x")), "y"), gb)
    with pytest.raises(ValueError, match="not a ~360"):
        estimate_gyro_scale(UNIT.turn(rng, "x", angle=90.0), gb)
    with pytest.raises(ValueError, match="not a ~360"):
        estimate_gyro_scale(UNIT.turn(rng, "x", angle=720.0), gb)
    x_turn = UNIT.turn(rng, "x")
    mixed = Turn(x_turn.t, x_turn.gyro[:, [0, 0]], None)  # the same turn seen on both axes
    with pytest.raises(ValueError, match="ambiguous"):
        estimate_gyro_scale(mixed, gb)


def _tg(turn):
    return turn.t, turn.gyro


def test_bias_result_is_frozen():
    rng = np.random.default_rng(7)
    gb = estimate_gyro_bias(UNIT.face(rng, "+z"))
    assert isinstance(gb, GyroBias)
    with pytest.raises(ValueError):
        gb.bias.value[0] = 1.0
