"""The fixture as a measured instrument: its geometry, the poses it really makes, the commands that compensate
it, and the case-frame gravity matrix that follows. Pure math (numpy/scipy); see docs/calibration-math.md.

Orientation of a unit's case (case axes -> world axes, world z up) at commanded encoder angles (o, i):

    R = L · Rx(o + δo) · Rz(γ) · Ry(i + δi) · M_s          L = Ry(λy) · Rx(λx)

L the base's level error, δo/δi the encoder zero offsets (true angle = encoder + offset), γ the inner axis'
non-orthogonality to the outer (its angle to the outer axis is 90° + γ), M_s slot s's mounting (a rotation
vector in plate axes). The rotations are written out here by hand, independently of the simulator's scipy
implementation, so that the cross-check between the two means something.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np
import numpy.typing as npt

from .accel import estimate_gravity_matrix
from .model import AccelBiasScale, GravityMatrix, StaticCapture
from .ringdown import RingDown, settle_after

GRAVITY_WORLD = np.array([0.0, 0.0, -1.0])


def rot(axis: str, deg: np.ndarray | float) -> np.ndarray:
    """Rotation matrices about x, y or z by `deg` (scalar -> (3,3), (N,) -> (N,3,3))."""
    a = np.radians(np.asarray(deg, dtype=float))
    c, s = np.cos(a), np.sin(a)
    one, zero = np.ones_like(a), np.zeros_like(a)
    rows = {
        "x": [[one, zero, zero], [zero, c, -s], [zero, s, c]],
        "y": [[c, zero, s], [zero, one, zero], [-s, zero, c]],
        "z": [[c, -s, zero], [s, c, zero], [zero, zero, one]],
    }[axis]
    return np.moveaxis(np.array(rows, dtype=float), (0, 1), (-2, -1))


def rotvec_matrix(rotvec_deg: npt.ArrayLike) -> np.ndarray:
    """Rodrigues: rotation vector(s) in deg, (3,) or (N,3), -> (3,3) or (N,3,3)."""
    v = np.radians(np.asarray(rotvec_deg, dtype=float))
    theta = np.linalg.norm(v, axis=-1)[..., None, None]
    k = np.zeros((*v.shape[:-1], 3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    k = k - np.swapaxes(k, -1, -2)
    with np.errstate(invalid="ignore", divide="ignore"):
        a = np.where(theta > 1e-12, np.sin(theta) / theta, 1.0 - theta**2 / 6.0)
        b = np.where(theta > 1e-12, (1.0 - np.cos(theta)) / theta**2, 0.5 - theta**2 / 24.0)
    return np.eye(3) + a * k + b * (k @ k)


def matrix_rotvec(m: np.ndarray) -> np.ndarray:
    """Inverse of rotvec_matrix for one rotation of less than 180°, deg."""
    sin_axis = np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]]) / 2.0
    s = np.linalg.norm(sin_axis)
    angle = np.arctan2(s, (np.trace(m) - 1.0) / 2.0)
    return np.degrees(sin_axis * (angle / s if s > 1e-15 else 1.0))


def _frozen(m: Mapping) -> Mapping:
    return MappingProxyType({int(k): tuple(float(x) for x in v) for k, v in m.items()})


@dataclass(frozen=True, eq=False)
class FixtureModel:
    """A bay's geometry, all angles in degrees. Slots are 0-based, as on the plate."""

    level_x_deg: float = 0.0
    level_y_deg: float = 0.0
    outer_offset_deg: float = 0.0
    inner_offset_deg: float = 0.0
    nonorth_deg: float = 0.0
    mounts_deg: Mapping[int, tuple[float, float, float]] = field(default_factory=dict)  # slot -> rotvec
    # the axes' ring-down after a move ("outer", "inner"), and/or a measured settle that overrides it
    ring: Mapping[str, RingDown] = field(default_factory=dict)
    settle_s: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "mounts_deg", _frozen(self.mounts_deg))
        stray = set(self.ring) - {"outer", "inner"}
        if stray:
            raise ValueError(f"fixture model: ring-down of unknown axis {sorted(stray)}; axes: outer, inner")
        object.__setattr__(self, "ring", MappingProxyType(dict(self.ring)))
        if self.settle_s is not None and not 0 <= self.settle_s <= 30:
            raise ValueError(f"fixture model: settle_s must be within 0..30 s, got {self.settle_s}")

    def settle_after(self, decel: tuple[float, float]) -> float | None:
        """Seconds to wait after a motion that stopped (outer, inner) from `decel` deg/s² (0: that axis did not
        move): the measured settle if the model has one, else its ring-down's; None if it knows neither."""
        if self.settle_s is not None:
            return self.settle_s
        return settle_after(self.ring, decel) if self.ring else None

    def mount(self, slot: int | None) -> np.ndarray:
        """M_s (plate -> case); identity for a slot the model does not know, or None (the plate itself)."""
        return rotvec_matrix(self.mounts_deg.get(slot, (0.0, 0.0, 0.0)) if slot is not None else np.zeros(3))

    def plate_rotation(self, outer_deg, inner_deg) -> np.ndarray:
        """The plate's true orientation at commanded (encoder) angles; (3,3), or (N,3,3) for arrays."""
        level = rot("y", self.level_y_deg) @ rot("x", self.level_x_deg)
        return (level @ rot("x", np.asarray(outer_deg, dtype=float) + self.outer_offset_deg)
                @ rot("z", self.nonorth_deg) @ rot("y", np.asarray(inner_deg, dtype=float) + self.inner_offset_deg))

    def case_rotation(self, slot: int | None, outer_deg, inner_deg) -> np.ndarray:
        return self.plate_rotation(outer_deg, inner_deg) @ self.mount(slot)

    def gravity_case(self, slot: int | None, outer_deg, inner_deg) -> np.ndarray:
        """True gravity in the case axes of `slot` (g), (3,) or (N,3): what a perfect case-frame unit reads."""
        r = self.case_rotation(slot, outer_deg, inner_deg)
        return np.swapaxes(r, -1, -2) @ GRAVITY_WORLD

    def command(self, outer_deg: float, inner_deg: float, slot: int | None = None) -> tuple[float, float]:
        """Encoder angles that put gravity where the ideal gimbal at (outer, inner) would put it, in the
        plate's axes (slot None) or in `slot`'s case axes.

        Two axes set gravity's direction (two degrees of freedom) exactly; what is left is a yaw about the
        vertical, which gravity does not see. Gauss-Newton from the nominal angles less the offsets."""
        want = (rot("x", outer_deg) @ rot("y", inner_deg)).T @ GRAVITY_WORLD
        x = np.array([outer_deg - self.outer_offset_deg - self.level_x_deg, inner_deg - self.inner_offset_deg])
        h = 1e-6
        for _ in range(8):
            g0 = self.gravity_case(slot, *x)
            jac = np.stack([(self.gravity_case(slot, *(x + d)) - self.gravity_case(slot, *(x - d))) / (2 * h)
                            for d in (np.array([h, 0.0]), np.array([0.0, h]))], axis=1)
            # rcond drops the direction two axes do not have (gravity along the inner axis, +-y up)
            step = np.linalg.lstsq(jac, want - g0, rcond=0.05)[0]
            x = x + step
            if np.max(np.abs(step)) < 1e-11:
                break
        return float(x[0]), float(x[1])

    def as_dict(self) -> dict:
        return {"level_x_deg": self.level_x_deg, "level_y_deg": self.level_y_deg,
                "outer_offset_deg": self.outer_offset_deg, "inner_offset_deg": self.inner_offset_deg,
                "nonorth_deg": self.nonorth_deg,
                "mounts_deg": {str(k): list(v) for k, v in sorted(self.mounts_deg.items())},
                **({"ring": {a: r.as_dict() for a, r in self.ring.items()}} if self.ring else {}),
                **({"settle_s": self.settle_s} if self.settle_s is not None else {})}

    @classmethod
    def from_dict(cls, d: Mapping) -> FixtureModel:
        settle = d.get("settle_s")
        return cls(**{k: float(d.get(k, 0.0)) for k in ("level_x_deg", "level_y_deg", "outer_offset_deg",
                                                          "inner_offset_deg", "nonorth_deg")},
                   mounts_deg={int(k): tuple(v) for k, v in dict(d.get("mounts_deg", {})).items()},
                   ring={a: RingDown.from_dict(r) for a, r in dict(d.get("ring") or {}).items()},
                   settle_s=None if settle is None else float(settle))


def case_gravity_targets(model: FixtureModel, slot: int | None, poses: Mapping[str, tuple[float, float]]
                         ) -> dict[str, np.ndarray]:
    """True gravity in the case of `slot` at each face's commanded pose: the pass-2 targets."""
    return {face: model.gravity_case(slot, *pose) for face, pose in poses.items()}


def estimate_case_gravity_matrix(
    faces: Mapping[str, StaticCapture],
    bias_scale: AccelBiasScale,
    targets: Mapping[str, np.ndarray],
    check_faces: bool = True,
    autocorr: bool = True,
) -> GravityMatrix:
    """Pass 2 in the case frame: G with G·a_bs,f ≈ g_f, g_f the *true* gravity in the case at face f's capture
    (from the fixture model) instead of accel.estimate_gravity_matrix's nominal face vectors. Same linearised
    uncertainty (the targets are taken as exact: the model's own uncertainty is the characterisation's)."""
    return estimate_gravity_matrix(faces, bias_scale, check_faces, autocorr, targets)
