"""Motion-time math for the gimbal (our own, not the fixture's): rest-to-rest trapezoids with equal
acceleration and deceleration, which is what the driver commands (decel = accel)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class AxisLimits:
    max_velocity: float = 180.0  # deg/s; the drive clamps anything faster to this
    max_accel: float = 360.0  # deg/s²


@dataclass(frozen=True)
class MotionProfile:
    """What the bay's gimbal can do; the default is the NT drive pair (and the simulator's default)."""

    outer: AxisLimits = field(default_factory=AxisLimits)
    inner: AxisLimits = field(default_factory=AxisLimits)

    def axis(self, name: str) -> AxisLimits:
        return self.outer if name in ("outer", "x") else self.inner


DEFAULT_PROFILE = MotionProfile()


def trapezoid_time(distance: float, velocity: float, accel: float) -> float:
    """Seconds for a rest-to-rest move of |distance| degrees: cruise at `velocity` if it is reached,
    else a triangle that peaks at sqrt(d·a)."""
    d = abs(distance)
    if d == 0:
        return 0.0
    if d >= velocity * velocity / accel:  # accelerating and braking together cover v²/a
        return d / velocity + velocity / accel
    return 2.0 * math.sqrt(d / accel)


def axis_time(distance: float, velocity: float, accel: float, limits: AxisLimits) -> float:
    """As the drive would run it: the requested velocity and accel, clamped to the axis' maxima."""
    return trapezoid_time(distance, min(velocity, limits.max_velocity), min(accel, limits.max_accel))
