"""Noise statistics: means with uncertainty, noise density, static-ness, temperature compensation."""

from __future__ import annotations

import numpy as np

from .model import AXIS_NAMES, GYRO_AXES, Estimate, StaticCapture, StaticCheck

# Lag-1 autocorrelation is clipped here: above it the AR(1) effective-N model is meaningless (the capture is
# a drift, not noise) and the inflation would explode.
_RHO_MAX = 0.99


def temperature_compensate(
    values: np.ndarray, temp_c: float | np.ndarray, coeff: np.ndarray, t_ref: float = 25.0
) -> np.ndarray:
    """values - coeff * (temp - t_ref); temp scalar or per-sample (N,), coeff per axis (k,)."""
    v = np.asarray(values, dtype=float)
    temp = np.asarray(temp_c, dtype=float)
    dtemp = temp - t_ref
    if v.ndim == 2 and dtemp.ndim == 1:
        dtemp = dtemp[:, None]  # per-sample temperature broadcast over the axes
    return v - np.asarray(coeff, dtype=float) * dtemp


def sample_rate(t: np.ndarray) -> float:
    """Mean sample rate (Hz) from the timestamps, robust to a jittery clock."""
    t = np.asarray(t, dtype=float)
    if t.size < 2 or t[-1] <= t[0]:
        raise ValueError("need at least two increasing timestamps")
    return (t.size - 1) / (t[-1] - t[0])


def ar1_inflation(values: np.ndarray) -> np.ndarray:
    """Per-column sqrt(N / N_eff) from the lag-1 autocorrelation, N_eff = N (1 - rho) / (1 + rho).

    rho is clipped to [0, 0.99]: negative rho would *shrink* the sigma below the white-noise value, which we
    never want to claim from a 1000-sample estimate of rho.
    """
    x = np.asarray(values, dtype=float)
    x = x - x.mean(axis=0)
    den = np.sum(x * x, axis=0)
    num = np.sum(x[1:] * x[:-1], axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        rho = np.where(den > 0, num / den, 0.0)
    rho = np.clip(rho, 0.0, _RHO_MAX)
    return np.sqrt((1.0 + rho) / (1.0 - rho))


def mean_estimate(values: np.ndarray, autocorr: bool = True) -> tuple[Estimate, np.ndarray, np.ndarray]:
    """Column means with sigma = std / sqrt(N) (x AR(1) inflation if autocorr). Returns (mean, std, infl)."""
    x = np.asarray(values, dtype=float)
    n = x.shape[0]
    if n < 2:
        raise ValueError("need at least two samples for a mean with uncertainty")
    std = x.std(axis=0, ddof=1)
    infl = ar1_inflation(x) if autocorr else np.ones(x.shape[1:])
    return Estimate(x.mean(axis=0), std / np.sqrt(n) * infl), std, infl


def noise_density(values: np.ndarray, t: np.ndarray, source_rate_hz: float | None = None) -> np.ndarray:
    """White-noise density per column, units/sqrt(Hz): std / sqrt(fs / 2) (one-sided PSD, band 0..fs/2).

    `source_rate_hz`: the rate the values were sampled at before being picked out (decimated without
    averaging), which sets their noise bandwidth; by default the rate of `t`.
    Only meaningful on a static capture; the mean is removed, a linear drift is not.
    """
    x = np.asarray(values, dtype=float)
    fs = source_rate_hz if source_rate_hz is not None else sample_rate(t)
    return x.std(axis=0, ddof=1) / np.sqrt(fs / 2.0)


def _quarter_check(
    x: np.ndarray, labels: tuple[str, ...], prefix: str, k: float, floor: float
) -> tuple[float, float, str, bool]:
    n = x.shape[0]
    whole = x.mean(axis=0)
    quarters = np.array_split(x, 4, axis=0)
    # Pooled within-quarter std: a step or drift between quarters does not inflate the noise estimate that
    # the deviations are judged against (it would if we used the whole-capture std).
    resid = np.concatenate([q - q.mean(axis=0) for q in quarters], axis=0)
    std = np.sqrt(np.sum(resid**2, axis=0) / max(n - 4, 1))
    dev = np.array([q.mean(axis=0) - whole for q in quarters])  # (4, m)
    # var(quarter mean - whole mean) = sigma^2 (1/n_q - 1/N) for white noise (the quarter is in the whole).
    nq = np.array([q.shape[0] for q in quarters], dtype=float)[:, None]
    sd = std * np.sqrt(np.maximum(1.0 / nq - 1.0 / n, 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        z = np.where(sd > 0, np.abs(dev) / sd, np.where(dev != 0, np.inf, 0.0))
    moved = (z > k) & (np.abs(dev) > floor)
    # Report a moving entry if there is one, else the largest z, so the operator sees what decided.
    qi, j = np.unravel_index(int(np.argmax(np.where(moved, z, -1.0) if moved.any() else z)), z.shape)
    return float(z[qi, j]), float(dev[qi, j]), f"{prefix}[{labels[j]}] quarter {qi + 1}", bool(moved.any())


def is_static(
    capture: StaticCapture, k: float = 5.0, accel_floor_g: float = 5e-4, gyro_floor_dps: float = 0.05
) -> StaticCheck:
    """Quarter-window test: the capture moved if any quarter's mean leaves the whole mean by more than k white
    noise sigmas *and* by more than the absolute floor (the floor keeps correlated but harmless noise on a
    real unit from failing captures).
    """
    if capture.t.size < 8:
        raise ValueError("static check needs at least 8 samples (two per quarter)")
    a = _quarter_check(capture.accel, AXIS_NAMES, "accel", k, accel_floor_g)
    g = _quarter_check(capture.gyro, GYRO_AXES, "gyro", k, gyro_floor_dps)
    moved = a[3] or g[3]
    pick = max((c for c in (a, g) if c[3] == moved), key=lambda c: c[0])
    return StaticCheck(static=not moved, max_z=pick[0], max_deviation=pick[1], worst=pick[2])
