"""Noise density of a decimated stream: picking every k-th sample keeps the source's noise bandwidth."""

from __future__ import annotations

import numpy as np

from station.calib.stats import noise_density


def test_decimated_white_noise_keeps_its_density_when_the_source_rate_is_given():
    rng = np.random.default_rng(3)
    density = 100e-6  # g/sqrt(Hz)
    fs = 500.0
    x = rng.normal(0.0, density * np.sqrt(fs / 2), (50_000, 1))
    t = np.arange(len(x)) / fs
    full = noise_density(x, t)[0]
    picked, tp = x[::5], t[::5]  # a 100 Hz stream of the 500 Hz ticks
    assert abs(full / density - 1) < 0.02
    assert abs(noise_density(picked, tp, source_rate_hz=fs)[0] / density - 1) < 0.03
    # without the source rate the estimate assumes a 50 Hz band and is sqrt(5) too high
    assert abs(noise_density(picked, tp)[0] / density - np.sqrt(5)) < 0.1
