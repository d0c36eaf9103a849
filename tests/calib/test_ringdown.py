"""station.calib.ringdown: a settle from a ring-down model and one measured from a unit's gyro."""

import math

import numpy as np
import pytest

from station.calib.ringdown import BLOCK_S, SETTLE_MARGIN_S, SETTLE_RATE_DPS, RingDown, measured_settle


def ring_rate(r: RingDown, decel: float, t: np.ndarray) -> np.ndarray:
    """The spring's step response's rate: what a gyro on the plate reads after a stop from `decel`."""
    wd = r.omega * math.sqrt(1 - r.damping**2)
    return r.amplitude_deg(decel) * r.omega**2 / wd * np.exp(-r.damping * r.omega * t) * np.sin(wd * t)


def test_the_models_settle_is_where_the_rates_envelope_meets_the_limit():
    r = RingDown.from_compliance(6.0, 0.25, 0.9)
    t = np.arange(0, 3.0, 1e-4)
    rate = np.abs(ring_rate(r, 360.0, t))
    s = r.settle_s(360.0)
    assert rate[t >= s].max() <= SETTLE_RATE_DPS < rate[t < s].max()
    assert r.settle_s(1.0) == 0.0  # a ring already below the limit needs no settle
    assert r.settle_s(360.0, rate_dps=0.1) > s


def test_a_measured_settle_finds_the_ring_in_noise():
    r = RingDown.from_compliance(5.0, 0.2, 1.0)
    rng = np.random.default_rng(3)
    t = np.arange(1000) / 500.0
    gyro = np.stack([ring_rate(r, 360.0, t), np.zeros_like(t)], axis=1) + 0.5 + rng.normal(0, 0.16, (1000, 2))
    got = measured_settle(gyro, 500.0)
    want = r.settle_s(360.0)
    assert want - 2 * BLOCK_S <= got - SETTLE_MARGIN_S <= want + BLOCK_S
    assert measured_settle(rng.normal(0, 0.16, (1000, 2)) + 3.0, 500.0) == SETTLE_MARGIN_S  # a still plate
    with pytest.raises(ValueError, match="at least"):
        measured_settle(gyro[:200], 500.0)
