"""Gyro bias (static mean) and gyro scale (integral over a 360 deg turn)."""

from __future__ import annotations

import numpy as np

from .model import GYRO_AXES, Estimate, GyroBias, GyroScale, StaticCapture, Turn
from .stats import mean_estimate

FULL_TURN_DEG = 360.0


def estimate_gyro_bias(capture: StaticCapture, autocorr: bool = True) -> GyroBias:
    """b_g = mean gyro over a static capture; sigma = std/sqrt(N), AR(1)-inflated if autocorr."""
    est, std, infl = mean_estimate(capture.gyro, autocorr=autocorr)
    return GyroBias(bias=est, noise_std=std, inflation=infl, n=int(capture.t.size))


def trapezoid_weights(t: np.ndarray) -> np.ndarray:
    """w such that w @ x is the trapezoidal integral of x over t (also gives the noise variance sum w^2)."""
    dt = np.diff(np.asarray(t, dtype=float))
    w = np.zeros(dt.size + 1)
    w[:-1] += dt / 2.0
    w[1:] += dt / 2.0
    return w


def integrate_rate(t: np.ndarray, rate: np.ndarray) -> np.ndarray:
    """Trapezoidal integral of a (N,) or (N,k) rate over timestamps t."""
    return trapezoid_weights(t) @ np.asarray(rate, dtype=float)


def estimate_gyro_scale(
    turn: Turn,
    bias: GyroBias,
    scale_range: tuple[float, float] = (0.5, 1.5),
    max_cross_ratio: float = 0.5,
) -> GyroScale:
    """scale = |theta_axis| / 360 with theta = trapezoid integral of (gyro - b_g), axis = larger |theta|.

    sigma_theta^2 = (sigma_w * infl)^2 * sum(w_i^2)  [random walk, ~ (sigma dt)^2 N]
                  + (sigma_b * T)^2                  [bias error integrated over the window duration T]
    Raises ValueError for a turn that is not a plausible single turn (scale outside scale_range, the other
    axis above max_cross_ratio of the turn axis, or not the axis the caller expected), so that garbage is
    rejected rather than stored.
    """
    w = trapezoid_weights(turn.t)
    theta = w @ (turn.gyro - bias.bias.value)
    k = int(np.argmax(np.abs(theta)))
    axis = GYRO_AXES[k]
    if turn.axis is not None and turn.axis != axis:
        raise ValueError(f"turn expected about {turn.axis}, but the larger integral is about {axis}: {theta}")
    scale = abs(theta[k]) / FULL_TURN_DEG
    if not scale_range[0] <= scale <= scale_range[1]:
        raise ValueError(f"turn about {axis} integrates to {theta[k]:.1f} deg, not a ~360 deg turn")
    if abs(theta[1 - k]) > max_cross_ratio * abs(theta[k]):
        raise ValueError(f"ambiguous turn: integrals {theta} deg on both axes")
    duration = float(turn.t[-1] - turn.t[0])
    walk = bias.noise_std[k] * bias.inflation[k] * np.sqrt(np.sum(w**2))
    drift = bias.bias.sigma[k] * duration
    sigma_theta = float(np.hypot(walk, drift))
    return GyroScale(
        axis=axis,
        scale=Estimate(np.asarray(scale), np.asarray(sigma_theta / FULL_TURN_DEG)),
        theta_deg=theta,
        duration_s=duration,
    )


def apply_gyro(w: np.ndarray, bias: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Calibrated rate (gyro - b_g) / s_g, for (2,) or (N,2)."""
    return (np.asarray(w, dtype=float) - np.asarray(bias, dtype=float)) / np.asarray(scale, dtype=float)
