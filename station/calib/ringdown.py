"""An axis' ring-down after a move: how long the plate needs to be still enough for a capture.

The plate on a compliant drive is a damped spring: a stop from a deceleration d (deg/s²) leaves it ringing at
ω = 2π·hz with damping ratio ζ, angle amplitude A = k·d (k = deg_per_dps2, c/ω² for a drive whose compliance
share is c) and rate amplitude A·ω, decaying as exp(−ζωt). A unit's gyro sees the rate; the accelerometer at
a distance r from the axis sees r·A·ω² besides the tilt (docs/simulator.md, "What a ring does to a unit").
A settle lasts until the rate's envelope has fallen to `rate_dps`."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

# The unit rejects a capture as MOVED when a 50 ms block of its gyro mean is 2 deg/s from the capture's mean
# (docs/protocol.md). A settle waits until the ring's rate is a fifth of that: the block means then stay under
# 0.4 deg/s however the ring's phase falls, and the host's own static check (quarters) sees nothing.
UNIT_VIBRATION_DPS = 2.0
SETTLE_RATE_DPS = UNIT_VIBRATION_DPS / 5


@dataclass(frozen=True)
class RingDown:
    hz: float  # natural frequency
    damping: float  # ζ, 0 < ζ < 1
    deg_per_dps2: float  # angle amplitude per deg/s² of deceleration (s²)

    def __post_init__(self) -> None:
        if not (self.hz > 0 and 0 < self.damping < 1 and self.deg_per_dps2 >= 0):
            raise ValueError(f"ring-down needs hz > 0, 0 < damping < 1, deg_per_dps2 >= 0; got {self}")

    @property
    def omega(self) -> float:
        return 2 * math.pi * self.hz

    def amplitude_deg(self, decel: float) -> float:
        return self.deg_per_dps2 * decel

    def rate_dps(self, decel: float) -> float:
        """The envelope of the gyro's rate just after the stop (A·ω²/ω_d of the spring's step response)."""
        return self.amplitude_deg(decel) * self.omega / math.sqrt(1.0 - self.damping**2)

    def settle_s(self, decel: float, rate_dps: float = SETTLE_RATE_DPS) -> float:
        """Seconds after a stop from `decel` until the rate's envelope is below `rate_dps`."""
        r0 = self.rate_dps(decel)
        return 0.0 if r0 <= rate_dps else math.log(r0 / rate_dps) / (self.damping * self.omega)

    def as_dict(self) -> dict:
        return {"hz": self.hz, "damping": self.damping, "deg_per_dps2": self.deg_per_dps2}

    @classmethod
    def from_dict(cls, d: Mapping) -> RingDown:
        stray = set(d) - {"hz", "damping", "deg_per_dps2"}
        if stray:
            raise ValueError(f"ring-down: unknown key(s) {sorted(stray)}; known: damping, deg_per_dps2, hz")
        return cls(float(d["hz"]), float(d["damping"]), float(d["deg_per_dps2"]))

    @classmethod
    def from_compliance(cls, hz: float, damping: float, compliance: float) -> RingDown:
        """From the drive's compliance share c: the load lags c·a/ω² under an acceleration a."""
        return cls(hz, damping, compliance / (2 * math.pi * hz) ** 2)


def settle_after(rings: Mapping[str, RingDown], decel: tuple[float, float],
                 rate_dps: float = SETTLE_RATE_DPS) -> float:
    """The settle after a motion that stopped each axis (outer, inner) from `decel` deg/s² (0: it did not move):
    the longer of the two axes' rings."""
    return max((rings[a].settle_s(d, rate_dps) for a, d in zip(("outer", "inner"), decel, strict=True)
                if d > 0 and a in rings), default=0.0)


BLOCK_S = 0.05  # the unit's vibration blocks (25 samples at 500 Hz)
SETTLE_MARGIN_S = 0.1  # a measured settle's margin: the in-position poll's latency varies by up to 50 ms


def measured_settle(gyro: np.ndarray, rate_hz: float, rate_dps: float = SETTLE_RATE_DPS,
                    tail_s: float = 0.5) -> float:
    """The settle a stop needs, from a unit's gyro (N, axes; deg/s) streamed from the moment the gimbal reported
    in-position: the end of the last 50 ms block whose mean is more than `rate_dps` from the still rate (the mean
    of the last `tail_s`), plus SETTLE_MARGIN_S; SETTLE_MARGIN_S when no block is. Model-free: it measures the
    fixture as the unit's own check sees it."""
    g = np.asarray(gyro, dtype=float)
    n = max(1, round(BLOCK_S * rate_hz))
    tail = max(n, round(tail_s * rate_hz))
    if g.ndim != 2 or len(g) < tail + 2 * n:
        raise ValueError(f"a measured settle needs at least {(tail + 2 * n) / rate_hz:.2f} s of samples")
    still = g[-tail:].mean(axis=0)
    k = (len(g) - tail) // n
    blocks = g[: k * n].reshape(k, n, -1).mean(axis=1)
    loud = np.flatnonzero(np.max(np.abs(blocks - still), axis=1) > rate_dps)
    return (0.0 if loud.size == 0 else (loud[-1] + 1) * n / rate_hz) + SETTLE_MARGIN_S
