"""A small forward model of an NT-ARS unit for the calibration-math tests (independent of station.calib).

raw accel = s_a * (M @ g_sensor) + b_a + noise, with M = R_tilt @ (I + C) (chip tilt and cross-axis coupling)
raw gyro  = s_g * omega + b_g + noise
By the firmware's definitions the expected results are then: accel bias = b_a, accel scale = s_a * diag(M),
G = M^-1 @ diag(diag(M)) (so that G (raw - b) / scale = g exactly), gyro bias = b_g, gyro scale = s_g.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from station.calib import StaticCapture, Turn

FS = 500.0
N = 1000
ACCEL_ND = 300e-6  # g/sqrt(Hz)
GYRO_ND = 0.01  # deg/s/sqrt(Hz)

# Two-axis gimbal poses (outer about x, inner about the rotated y) that put each face up, deg.
GIMBAL = {"+z": (0, 0), "-z": (180, 0), "+y": (90, 0), "-y": (-90, 0), "+x": (0, -90), "-x": (0, 90)}


def white_sigma(nd: float, fs: float = FS) -> float:
    return nd * np.sqrt(fs / 2.0)


def gimbal(outer_deg: float, inner_deg: float) -> Rotation:
    return Rotation.from_euler("x", outer_deg, degrees=True) * Rotation.from_euler(
        "y", inner_deg, degrees=True
    )


def face_pose(face: str) -> Rotation:
    return gimbal(*GIMBAL[face])


def gravity_sensor(pose: Rotation) -> np.ndarray:
    return pose.inv().apply([0.0, 0.0, -1.0])


def _cross(c: float) -> np.ndarray:
    return np.eye(3) + c * np.array([[0, 1.0, -0.6], [0.8, 0, 1.0], [-1.0, 0.4, 0]])


@dataclass(frozen=True)
class Unit:
    accel_bias: np.ndarray = field(default_factory=lambda: np.array([0.012, -0.020, 0.035]))
    accel_scale: np.ndarray = field(default_factory=lambda: np.array([1.021, 0.985, 1.008]))
    tilt: Rotation = field(
        default_factory=lambda: Rotation.from_rotvec(np.radians(2.0) * np.array([0.6, 0.8, 0]))
    )
    cross: float = 0.005
    gyro_bias: np.ndarray = field(default_factory=lambda: np.array([0.35, -0.22]))
    gyro_scale: np.ndarray = field(default_factory=lambda: np.array([1.013, 0.992]))
    accel_nd: float = ACCEL_ND
    gyro_nd: float = GYRO_ND

    @property
    def M(self) -> np.ndarray:
        return self.tilt.as_matrix() @ _cross(self.cross)

    @property
    def scale_def(self) -> np.ndarray:
        return self.accel_scale * np.diag(self.M)

    @property
    def G_def(self) -> np.ndarray:
        return np.linalg.inv(self.M) @ np.diag(np.diag(self.M))

    def raw_accel(self, g: np.ndarray) -> np.ndarray:
        return self.accel_scale * (np.atleast_2d(g) @ self.M.T) + self.accel_bias

    def static(
        self, rng: np.random.Generator, pose: Rotation, n: int = N, fs: float = FS, face: str | None = None
    ) -> StaticCapture:
        t = np.arange(n) / fs
        a = self.raw_accel(gravity_sensor(pose)) + rng.normal(0, white_sigma(self.accel_nd, fs), (n, 3))
        w = self.gyro_bias + rng.normal(0, white_sigma(self.gyro_nd, fs), (n, 2))
        return StaticCapture(t, np.broadcast_to(a, (n, 3)), w, face)

    def face(self, rng: np.random.Generator, face: str, **kw) -> StaticCapture:
        return self.static(rng, face_pose(face), face=face, **kw)

    def faces(self, rng: np.random.Generator, **kw) -> dict[str, StaticCapture]:
        return {f: self.face(rng, f, **kw) for f in GIMBAL}

    def turn(
        self,
        rng: np.random.Generator,
        axis: str,
        angle: float = 360.0,
        rate: float = 90.0,
        acc: float = 180.0,
        rest: float = 0.5,
        fs: float = FS,
        label: bool = True,
    ) -> Turn:
        """Trapezoid rate profile about one axis between two rests; angle sign = direction."""
        t_ramp = rate / acc
        t_cruise = (abs(angle) - rate * t_ramp) / rate
        t_end = 2 * rest + 2 * t_ramp + t_cruise
        t = np.arange(round(t_end * fs) + 1) / fs
        knots_t = [0, rest, rest + t_ramp, rest + t_ramp + t_cruise, rest + 2 * t_ramp + t_cruise, t_end]
        omega = np.sign(angle) * np.interp(t, knots_t, [0, 0, rate, rate, 0, 0])
        k = "xy".index(axis)
        w = np.zeros((t.size, 2))
        w[:, k] = omega
        w = self.gyro_scale * w + self.gyro_bias + rng.normal(0, white_sigma(self.gyro_nd, fs), w.shape)
        return Turn(t, w, axis if label else None)

    def procedure(self, rng: np.random.Generator) -> dict:
        return {
            "gyro_bias_capture": self.face(rng, "+z"),
            "start_capture": self.face(rng, "+z"),
            "turns": [self.turn(rng, "x"), self.turn(rng, "y", angle=-360.0)],
            "faces_pass1": self.faces(rng),
            "faces_pass2": self.faces(rng),
        }


def random_poses(rng: np.random.Generator, n: int) -> list[Rotation]:
    return list(Rotation.random(n, random_state=rng))
