"""Accelerometer bias/scale from six faces (pass 1) and the gravity matrix from six more (pass 2)."""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np
from scipy.linalg import polar

from .faces import FACE_VECTORS, FACES, detect_face
from .model import AccelBiasScale, Estimate, GravityMatrix, StaticCapture
from .stats import mean_estimate

# Relative finite-difference step (in units of each input's sigma) for the linearised propagation: small
# enough that the quadratic terms vanish, large enough to stay far above float rounding.
_FD_STEP = 1e-3


def _face_means(faces: Mapping[str, StaticCapture], autocorr: bool) -> dict[str, Estimate]:
    missing = set(FACES) - set(faces)
    extra = set(faces) - set(FACES)
    if missing or extra:
        raise ValueError(
            f"need exactly the six faces {FACES}; missing {sorted(missing)}, extra {sorted(extra)}"
        )
    out = {}
    for name in FACES:
        cap = faces[name]
        if cap.face is not None and cap.face != name:
            raise ValueError(f"capture filed under {name} is labelled {cap.face}")
        out[name] = mean_estimate(cap.accel, autocorr=autocorr)[0]
    return out


def _check_detected(means: Mapping[str, np.ndarray], what: str) -> None:
    for name, m in means.items():
        seen = detect_face(m)
        if seen != name:
            raise ValueError(f"{what}: capture filed under {name} reads {np.round(m, 3)} (detected {seen})")


def bias_scale_from_means(means: Mapping[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """bias_k = (m_up[k] + m_down[k]) / 2, scale_k = (m_down[k] - m_up[k]) / 2, up = "+k" (reads -1)."""
    bias, scale = np.empty(3), np.empty(3)
    for k, ax in enumerate("xyz"):
        up, down = means["+" + ax][k], means["-" + ax][k]
        bias[k] = (up + down) / 2.0
        scale[k] = (down - up) / 2.0
    return bias, scale


def estimate_accel_bias_scale(
    faces: Mapping[str, StaticCapture], check_faces: bool = True, autocorr: bool = True
) -> AccelBiasScale:
    """Pass 1. sigma of bias_k and scale_k = sqrt(s_up^2 + s_down^2) / 2 from the two face-mean sigmas.

    The small bias/scale covariance (s_down^2 - s_up^2) / 4 is dropped (it is ~0 with equal noise on faces).
    """
    means = _face_means(faces, autocorr)
    if check_faces:
        _check_detected({f: e.value for f, e in means.items()}, "pass 1")
    bias, scale = bias_scale_from_means({f: e.value for f, e in means.items()})
    sig = np.array(
        [np.hypot(means["+" + a].sigma[k], means["-" + a].sigma[k]) / 2 for k, a in enumerate("xyz")]
    )
    if np.any(scale <= 0):
        raise ValueError(f"non-positive accel scale {scale}: faces swapped?")
    return AccelBiasScale(bias=Estimate(bias, sig), scale=Estimate(scale, sig), face_means=means)


def fit_gravity_matrix(corrected_means: np.ndarray, nominal: np.ndarray) -> np.ndarray:
    """G = (sum g_f m'_f^T)(sum m'_f m'_f^T)^-1: least squares G m'_f ~ g_f. Rows are faces."""
    a = nominal.T @ corrected_means
    b = corrected_means.T @ corrected_means
    return np.linalg.solve(b.T, a.T).T  # a @ inv(b) without forming the inverse


def polar_tilt(G: np.ndarray) -> tuple[np.ndarray, float, float]:
    """(U, tilt angle deg of U, ||G - U||_F) with G = U P the polar decomposition."""
    u, _ = polar(G)
    if np.linalg.det(u) <= 0:
        raise ValueError("gravity matrix has an improper orthogonal factor (mirrored faces?)")
    return u, rotation_angle_deg(u), float(np.linalg.norm(G - u))


def rotation_angle_deg(u: np.ndarray) -> float:
    """Angle of a rotation matrix, atan2(sin, cos) form: arccos((tr - 1) / 2) loses half the digits near 0,
    which would ruin the finite-difference derivative of a ~2 deg tilt."""
    sin_axis = np.array([u[2, 1] - u[1, 2], u[0, 2] - u[2, 0], u[1, 0] - u[0, 1]]) / 2.0
    return float(np.degrees(np.arctan2(np.linalg.norm(sin_axis), (np.trace(u) - 1.0) / 2.0)))


def _linear_sigma(f: Callable[[np.ndarray], np.ndarray], x: np.ndarray, sx: np.ndarray) -> np.ndarray:
    """sqrt(diag(J diag(sx^2) J^T)) with J by central differences; inputs assumed independent."""
    var = np.zeros_like(f(x))
    for i in np.flatnonzero(sx > 0):
        h = sx[i] * _FD_STEP
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        var += ((f(xp) - f(xm)) / (2 * h) * sx[i]) ** 2
    return np.sqrt(var)


def estimate_gravity_matrix(
    faces: Mapping[str, StaticCapture],
    bias_scale: AccelBiasScale,
    check_faces: bool = True,
    autocorr: bool = True,
    targets: Mapping[str, np.ndarray] | None = None,
) -> GravityMatrix:
    """Pass 2: fit G to the bias/scale-corrected face means, G·a_bs,f ≈ g_f: g_f the nominal face vectors, or
    `targets` (the true gravity in the case at each face's capture, from a fixture model: the case frame).

    Uncertainty is linearised: the 24 inputs (pass-1 bias and scale, 6 pass-2 raw face means x 3 axes) are
    treated as independent with their stated sigmas, and pushed through G, tilt and non-orthogonality by a
    finite-difference Jacobian. Tilt sigma is unreliable when the tilt is not >> its sigma (|angle| has a
    cusp at 0).
    """
    raw = _face_means(faces, autocorr)
    if targets is None:
        targets = FACE_VECTORS
    elif set(targets) != set(FACES):
        raise ValueError(f"need a target for each of the six faces {FACES}, got {sorted(targets)}")
    nominal = np.array([np.asarray(targets[f], dtype=float) for f in FACES])
    m_raw = np.array([raw[f].value for f in FACES])
    s_raw = np.array([raw[f].sigma for f in FACES])

    def outputs(x: np.ndarray) -> np.ndarray:
        b, s, m = x[:3], x[3:6], x[6:].reshape(6, 3)
        g = fit_gravity_matrix((m - b) / s, nominal)
        _, tilt, nonorth = polar_tilt(g)
        return np.concatenate([g.ravel(), [tilt, nonorth]])

    x0 = np.concatenate([bias_scale.bias.value, bias_scale.scale.value, m_raw.ravel()])
    sx = np.concatenate([bias_scale.bias.sigma, bias_scale.scale.sigma, s_raw.ravel()])
    corrected = (m_raw - bias_scale.bias.value) / bias_scale.scale.value
    if check_faces:
        _check_detected(dict(zip(FACES, corrected, strict=True)), "pass 2")
    g = fit_gravity_matrix(corrected, nominal)
    u, tilt, nonorth = polar_tilt(g)
    sig = _linear_sigma(outputs, x0, sx)
    resid = corrected @ g.T - nominal
    corrected_sigma = s_raw / bias_scale.scale.value  # pass-2 noise only, for display
    return GravityMatrix(
        G=g,
        sigma=sig[:9].reshape(3, 3),
        tilt_deg=Estimate(np.asarray(tilt), sig[9]),
        non_orthogonality=Estimate(np.asarray(nonorth), sig[10]),
        rotation=u,
        residual_rms_g=float(np.sqrt(np.mean(np.sum(resid**2, axis=1)))),
        face_means={f: Estimate(corrected[i], corrected_sigma[i]) for i, f in enumerate(FACES)},
    )


def apply_accel(a: np.ndarray, bias: np.ndarray, scale: np.ndarray, G: np.ndarray) -> np.ndarray:
    """Calibrated accel G (a - bias) / scale, for (3,) or (N,3)."""
    a_bs = (np.asarray(a, dtype=float) - np.asarray(bias, dtype=float)) / np.asarray(scale, dtype=float)
    return a_bs @ np.asarray(G, dtype=float).T
