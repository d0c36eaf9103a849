"""The gimbal's motion limits and the time of a rest-to-rest move within them: one model for the recipe's
time prediction and motion optimiser (station.recipes) and for the driver's move timeouts (station.devices).

A leaf (imports nothing of ours), so that neither of those two has to import the other. The defaults are the
NT drive pair's, per axis (docs/gimbal-registers.md, "Motion"); a drive profile's `motion` is an `AxisLimits`
too, so `GimbalLimits(outer=profile.motion, inner=profile.motion)` is that drive's gimbal."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import overload

import numpy as np


@overload
def trapezoid_time(distance: float, velocity: float, accel: float, decel: float | None = None) -> float: ...


@overload
def trapezoid_time(distance: np.ndarray, velocity: float, accel: float, decel: float | None = None) -> np.ndarray: ...


def trapezoid_time(distance, velocity, accel, decel=None):
    """Seconds for a rest-to-rest move of |distance| degrees (a number, or an array of them): speed up at
    `accel`, cruise at `velocity` if it is reached, brake at `decel` (default: `accel`); a triangle that never
    reaches `velocity` when the move is too short.

    Written with the two ramps averaged, (x/accel + x/decel) / 2, so that with decel == accel it is exactly
    the familiar d/v + v/a and 2·sqrt(d/a), bit for bit."""
    dec = accel if decel is None else decel
    d = np.abs(distance)
    ramps = (velocity * velocity / accel + velocity * velocity / dec) / 2  # degrees spent speeding up and braking
    cruise = d / velocity + (velocity / accel + velocity / dec) / 2
    triangle = 2.0 * np.sqrt((d / accel + d / dec) / 2)
    t = np.where(d >= ramps, cruise, triangle)
    return t if isinstance(distance, np.ndarray) else float(t)


@dataclass(frozen=True)
class AxisLimits:
    """What one axis' drive can do, in degrees and seconds. It clamps any commanded velocity, acceleration or
    deceleration to these, and reads 0 as "the maximum"."""

    max_velocity: float = 180.0  # deg/s
    max_accel: float = 360.0  # deg/s²
    max_decel: float = 360.0  # deg/s²; STOP brakes at this rate too

    def clamp(self, velocity: float = 0.0, accel: float = 0.0, decel: float = 0.0) -> tuple[float, float, float]:
        """(velocity, accel, decel) as the drive runs a move commanded with these."""
        return (min(velocity or self.max_velocity, self.max_velocity), min(accel or self.max_accel, self.max_accel),
                min(decel or self.max_decel, self.max_decel))

    @overload
    def move_time(self, distance: float, velocity: float = ..., accel: float = ..., decel: float = ...) -> float: ...

    @overload
    def move_time(self, distance: np.ndarray, velocity: float = ..., accel: float = ...,
                  decel: float = ...) -> np.ndarray: ...

    def move_time(self, distance, velocity=0.0, accel=0.0, decel=0.0):
        """Seconds for a rest-to-rest move of `distance` degrees commanded so (0: at the axis' maximum)."""
        return trapezoid_time(distance, *self.clamp(velocity, accel, decel))


@dataclass(frozen=True)
class GimbalLimits:
    """What the bay's two-axis gimbal can do: each axis' limits and the travel both axes share."""

    outer: AxisLimits = field(default_factory=AxisLimits)
    inner: AxisLimits = field(default_factory=AxisLimits)
    travel: float = 400.0  # ± degrees from zero, either axis: the cable wrap

    def axis(self, name: str) -> AxisLimits:
        return self.outer if name in ("outer", "x") else self.inner


DEFAULT_GIMBAL_LIMITS = GimbalLimits()  # the NT drive pair (and the simulator's default)
