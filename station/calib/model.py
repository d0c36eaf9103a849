"""Inputs and results of the calibration math.

All containers are frozen and hold read-only copies of their arrays, so a result handed to the rest of the
station cannot be altered behind the estimator's back. ``eq=False`` because element-wise array equality has
no single truth value.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

AXIS_NAMES = ("x", "y", "z")
GYRO_AXES = ("x", "y")


def _readonly(x: object, ndim: int | None = None, cols: int | None = None, name: str = "") -> np.ndarray:
    # Copy, so a caller mutating its own buffer later does not change a stored capture or result.
    a = np.array(x, dtype=float)
    if ndim is not None and a.ndim != ndim:
        raise ValueError(f"{name}: expected {ndim}-d array, got shape {a.shape}")
    if cols is not None and a.shape[-1] != cols:
        raise ValueError(f"{name}: expected {cols} columns, got shape {a.shape}")
    a.setflags(write=False)
    return a


def _frozen_mapping(m: Mapping) -> Mapping:
    return MappingProxyType(dict(m))


def _check_time(t: np.ndarray, n: int) -> None:
    if t.shape != (n,):
        raise ValueError(f"timestamps: expected shape ({n},), got {t.shape}")
    if n < 2 or not np.all(np.diff(t) > 0):
        raise ValueError("timestamps: need at least 2 samples, strictly increasing")


@dataclass(frozen=True, eq=False)
class Estimate:
    """A value (scalar or array) with its 1-sigma standard uncertainty, same shape."""

    value: np.ndarray
    sigma: np.ndarray

    def __post_init__(self) -> None:
        v = _readonly(self.value, name="value")
        s = _readonly(self.sigma, name="sigma")
        if v.shape != s.shape:
            raise ValueError(f"value shape {v.shape} != sigma shape {s.shape}")
        if np.any(s < 0) or np.any(~np.isfinite(s)):
            raise ValueError("sigma must be finite and non-negative")
        object.__setattr__(self, "value", v)
        object.__setattr__(self, "sigma", s)


@dataclass(frozen=True, eq=False)
class StaticCapture:
    """A capture at rest: t (N,) s, accel (N,3) g, gyro (N,2) deg/s; face = axis up, if known."""

    t: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray
    face: str | None = None

    def __post_init__(self) -> None:
        accel = _readonly(self.accel, 2, 3, "accel")
        gyro = _readonly(self.gyro, 2, 2, "gyro")
        t = _readonly(self.t, 1, name="t")
        _check_time(t, accel.shape[0])
        if gyro.shape[0] != accel.shape[0]:
            raise ValueError("accel and gyro must have the same sample count")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "accel", accel)
        object.__setattr__(self, "gyro", gyro)


@dataclass(frozen=True, eq=False)
class Turn:
    """Gyro stream over a ~360 deg turn between two rests; axis = expected axis ("x"/"y"), if known."""

    t: np.ndarray
    gyro: np.ndarray
    axis: str | None = None

    def __post_init__(self) -> None:
        gyro = _readonly(self.gyro, 2, 2, "gyro")
        t = _readonly(self.t, 1, name="t")
        _check_time(t, gyro.shape[0])
        if self.axis not in (None, *GYRO_AXES):
            raise ValueError(f"turn axis must be 'x', 'y' or None, got {self.axis!r}")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "gyro", gyro)


@dataclass(frozen=True, eq=False)
class StaticCheck:
    """Outcome of the quarter-window static-ness test (see stats.is_static)."""

    static: bool
    max_z: float  # largest |quarter mean - whole mean| in units of its white-noise sigma
    max_deviation: float  # that deviation in sensor units (g or deg/s)
    worst: str  # which channel/quarter produced max_z, for the operator


@dataclass(frozen=True, eq=False)
class GyroBias:
    bias: Estimate  # (2,) deg/s
    noise_std: np.ndarray  # (2,) per-sample std, deg/s
    inflation: np.ndarray  # (2,) sqrt(N/N_eff) applied to white-noise sigmas (1 = white)
    n: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "noise_std", _readonly(self.noise_std, 1, 2, "noise_std"))
        object.__setattr__(self, "inflation", _readonly(self.inflation, 1, 2, "inflation"))


@dataclass(frozen=True, eq=False)
class GyroScale:
    axis: str  # "x" or "y": the axis with the larger |integral|
    scale: Estimate  # scalar, |theta_axis| / 360
    theta_deg: np.ndarray  # (2,) bias-removed integrals over the turn window, both axes
    duration_s: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "theta_deg", _readonly(self.theta_deg, 1, 2, "theta_deg"))


@dataclass(frozen=True, eq=False)
class AccelBiasScale:
    bias: Estimate  # (3,) g
    scale: Estimate  # (3,) dimensionless
    face_means: Mapping[str, Estimate] = field(default_factory=dict)  # pass-1 raw means, per face

    def __post_init__(self) -> None:
        object.__setattr__(self, "face_means", _frozen_mapping(self.face_means))


@dataclass(frozen=True, eq=False)
class GravityMatrix:
    G: np.ndarray  # (3,3), calibrated = G @ a_bs
    sigma: np.ndarray  # (3,3) element-wise 1-sigma
    tilt_deg: Estimate  # rotation angle of the orthogonal polar factor U
    non_orthogonality: Estimate  # Frobenius norm ||G - U||
    rotation: np.ndarray  # (3,3) U, orthogonal polar factor
    residual_rms_g: float  # rms of |G m'_f - g_f| over the six faces (fit quality)
    face_means: Mapping[str, Estimate] = field(default_factory=dict)  # pass-2 bias/scale-corrected means

    def __post_init__(self) -> None:
        object.__setattr__(self, "G", _readonly(self.G, 2, 3, "G"))
        object.__setattr__(self, "sigma", _readonly(self.sigma, 2, 3, "sigma"))
        object.__setattr__(self, "rotation", _readonly(self.rotation, 2, 3, "rotation"))
        object.__setattr__(self, "face_means", _frozen_mapping(self.face_means))
