"""Characterising a fixture: the FixtureModel's parameters by weighted least squares over a reference unit's
captures, each with its uncertainty, and what gravity cannot tell apart said so. See docs/calibration-math.md
("Characterising the fixture") for the model, the reversals and the observability argument.

A reference unit in slot s, re-seated by `seat_deg` about its own z, reads gravity in its own calibrated axes:

    a = (R_plate(o, i) · M_s · Rz(seat) · C_u)ᵀ · (0, 0, −1)

C_u is the reference unit's own residual tilt against its case (it is a nuisance parameter here, estimated
too). Three gauge choices remove what no capture can see (docs): the base's tilt about the outer axis is part
of the outer offset (level_x ≡ 0); the slots' mean mounting about the plate's y is the plate's datum (the inner
offset carries it); the first reference unit's yaw about its own z is the slots' yaw datum.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from .fixture import GRAVITY_WORLD, FixtureModel, matrix_rotvec, rot, rotvec_matrix
from .model import Estimate

FIXTURE_PARAMS = ("level_x", "level_y", "outer_offset", "inner_offset", "nonorth")
_FD_DEG = 1e-4  # finite-difference step, deg: the model is smooth, float rounding is far below
_NULL_REL = 1e-6  # singular values below this share of the largest: a direction the data cannot see
_LOADING = 0.05  # a parameter this much in such a direction is not separately observable
STRUCTURAL = {
    "level_x": "a tilt of the base about the outer axis is the outer encoder's zero: outer_offset carries both",
}


@dataclass(frozen=True, eq=False)
class RefCapture:
    """One static capture of a reference unit: its mean calibrated accel (g) and that mean's 1-sigma."""

    slot: int
    outer: float  # commanded (encoder) angles, deg
    inner: float
    accel: np.ndarray
    sigma: np.ndarray | float
    seat_deg: float = 0.0  # the unit re-seated this far about its own z in the slot (0 or 180)
    unit: str = "ref"


@dataclass(frozen=True, eq=False)
class FixtureFit:
    model: FixtureModel  # the estimate (unobservable parameters at the minimum-norm value; see below)
    parameters: Mapping[str, Estimate]  # deg; "outer_offset", "mount.3.x", "ref.REF1.y", ...
    unobservable: Mapping[str, str]  # parameter -> why the captures cannot fix it (never a silent value)
    ref_tilt_deg: Mapping[str, tuple[float, float, float]]  # each reference unit's own tilt C_u, rotvec
    chi2: float
    dof: int
    residual_rms_deg: float
    covariance: np.ndarray = field(repr=False)  # over `free_names`, deg²
    free_names: tuple[str, ...] = ()


class _Layout:
    """The free parameters and how they expand into the full set (5 fixture, 3 per slot, 3 per unit)."""

    def __init__(self, slots: Sequence[int], units: Sequence[str]) -> None:
        self.slots, self.units = list(slots), list(units)
        self.full = [*FIXTURE_PARAMS, *(f"mount.{s}.{a}" for s in self.slots for a in "xyz"),
                     *(f"ref.{u}.{a}" for u in self.units for a in "xyz")]
        fixed = {"level_x", f"ref.{self.units[0]}.z", f"mount.{self.slots[-1]}.y"}
        self.free = [n for n in self.full if n not in fixed]
        e = np.zeros((len(self.full), len(self.free)))
        for j, n in enumerate(self.free):
            e[self.full.index(n), j] = 1.0
        # the last slot's y mounting is minus the others': the slots' mean about y is zero (the datum)
        last = self.full.index(f"mount.{self.slots[-1]}.y")
        for s in self.slots[:-1]:
            e[last, self.free.index(f"mount.{s}.y")] = -1.0
        self.expand = e

    def split(self, full: np.ndarray) -> tuple[FixtureModel, dict[str, np.ndarray]]:
        v = dict(zip(self.full, full, strict=True))
        model = FixtureModel(level_x_deg=v["level_x"], level_y_deg=v["level_y"], outer_offset_deg=v["outer_offset"],
                             inner_offset_deg=v["inner_offset"], nonorth_deg=v["nonorth"],
                             mounts_deg={s: tuple(v[f"mount.{s}.{a}"] for a in "xyz") for s in self.slots})
        refs = {u: np.array([v[f"ref.{u}.{a}"] for a in "xyz"]) for u in self.units}
        return model, refs


def predict(model: FixtureModel, refs: Mapping[str, np.ndarray], caps: Sequence[RefCapture]) -> np.ndarray:
    """Gravity each capture's reference unit should read, (N,3)."""
    return _Poses(caps).predict(model, refs)


class _Poses:
    """The captures' poses as arrays, so that one model evaluation is a few vectorised products."""

    def __init__(self, caps: Sequence[RefCapture]) -> None:
        self.outer = np.array([c.outer for c in caps], dtype=float)
        self.inner = np.array([c.inner for c in caps], dtype=float)
        self.seat = rot("z", np.array([c.seat_deg for c in caps], dtype=float))
        self.slots, self.slot_idx = np.unique([c.slot for c in caps], return_inverse=True)
        self.units, self.unit_idx = np.unique([c.unit for c in caps], return_inverse=True)

    def predict(self, model: FixtureModel, refs: Mapping[str, np.ndarray]) -> np.ndarray:
        mounts = np.array([model.mount(int(s)) for s in self.slots])[self.slot_idx]
        chips = np.array([rotvec_matrix(refs[str(u)]) for u in self.units])[self.unit_idx]
        r = model.plate_rotation(self.outer, self.inner) @ mounts @ self.seat @ chips
        return np.swapaxes(r, -1, -2) @ GRAVITY_WORLD


def characterise(caps: Sequence[RefCapture], iterations: int = 12) -> FixtureFit:
    """Gauss-Newton on the captures' gravity directions, weighted by their sigmas."""
    if len(caps) < 4:
        raise ValueError(f"need captures at several poses to characterise a fixture, got {len(caps)}")
    lay = _Layout(sorted({c.slot for c in caps}), sorted({c.unit for c in caps}))
    a = np.array([np.asarray(c.accel, dtype=float) for c in caps])
    norm = np.linalg.norm(a, axis=1, keepdims=True)
    sig = np.array([np.broadcast_to(np.asarray(c.sigma, dtype=float), (3,)) for c in caps]) / norm
    meas = a / norm  # directions: a reference unit's small scale error is not the fixture's
    poses = _Poses(caps)

    def resid(p: np.ndarray) -> np.ndarray:
        model, refs = lay.split(lay.expand @ p)
        return ((meas - poses.predict(model, refs)) / sig).ravel()

    p = np.zeros(len(lay.free))
    for _ in range(iterations):
        r0 = resid(p)
        jac = np.stack([(resid(p + d) - resid(p - d)) / (2 * _FD_DEG)
                        for d in np.eye(len(p)) * _FD_DEG], axis=1)
        # normal equations by eigen-decomposition: the same subspaces as an SVD of the Jacobian (threaded
        # LAPACK SVDs of a tall matrix crawl on a loaded machine), singular values squared
        ev, v = np.linalg.eigh(jac.T @ jac)
        s, vt = np.sqrt(np.clip(ev[::-1], 0.0, None)), v[:, ::-1].T
        keep = s > _NULL_REL * s[0]
        step = -(vt[keep].T @ ((vt[keep] @ (jac.T @ r0)) / s[keep] ** 2))
        p = p + step
        if np.max(np.abs(step)) < 1e-8:
            break
    r = resid(p)
    cov = (vt[keep].T / s[keep] ** 2) @ vt[keep]
    unseen: dict[str, str] = {}
    for v in vt[~keep]:  # directions in which the captures cannot move the model
        members = [lay.free[j] for j in np.flatnonzero(np.abs(v) > _LOADING)]
        for n in members:
            others = ", ".join(m for m in members if m != n) or "nothing else"
            unseen[n] = f"these captures cannot tell it from {others}"
    full = lay.expand @ p
    full_cov = lay.expand @ cov @ lay.expand.T
    unobservable = dict(STRUCTURAL)
    unobservable[f"ref.{lay.units[0]}.z"] = "the first reference unit's yaw in its case is the slots' yaw datum"
    params: dict[str, Estimate] = {}
    for k, n in enumerate(lay.full):
        deps = [lay.free[j] for j in np.flatnonzero(lay.expand[k])]
        if n in unobservable:
            continue
        if not deps:  # a single slot: its y mounting is the datum itself
            unobservable[n] = "the slots' mean mounting about the plate's y is the inner offset's datum"
        elif any(d in unseen for d in deps):
            unobservable[n] = unseen.get(n) or "follows from " + ", ".join(d for d in deps if d in unseen)
        else:
            params[n] = Estimate(np.asarray(float(full[k])), np.asarray(float(np.sqrt(max(full_cov[k, k], 0.0)))))
    model, refs = lay.split(full)
    dof = max(int(r.size - keep.sum() - len(caps)), 1)  # each capture's radial residual carries no information
    ang = np.degrees(np.linalg.norm((r.reshape(-1, 3) * sig), axis=1))
    return FixtureFit(model=model, parameters=params, unobservable=unobservable,
                      ref_tilt_deg={u: (float(v[0]), float(v[1]), float(v[2])) for u, v in refs.items()},
                      chi2=float(r @ r), dof=dof, residual_rms_deg=float(np.sqrt(np.mean(ang**2))),
                      covariance=cov, free_names=tuple(lay.free))


def in_gauge(model: FixtureModel, ref_tilt_deg: Mapping[str, np.ndarray]
             ) -> tuple[FixtureModel, dict[str, np.ndarray]]:
    """The same physical fixture (and reference units) in the characterisation's gauge: every capture reads
    the same, but level_x is folded into the outer offset, the slots' mean y mounting into the inner offset,
    and the first reference unit's yaw into the mountings. To compare a true model with a fit."""
    units = sorted(ref_tilt_deg)
    # Ry(ly)·Rx(lx)·Rx(o + δo) = Ry(ly)·Rx(o + δo + lx): exact
    outer = model.outer_offset_deg + model.level_x_deg
    mounts = {s: model.mount(s) for s in sorted(model.mounts_deg)}
    # M·C = (M·Rz(η))·(Rz(−η)·C), and Rz(η) commutes with the seat's Rz: η zeroes the first unit's yaw;
    # Ry(i + δi)·M = Ry(i + δi − ε)·(Ry(ε)·M): ε zeroes the mean y of the mountings' rotation vectors
    chips = {u: rotvec_matrix(ref_tilt_deg[u]) for u in units}
    eta = 0.0
    for _ in range(6):
        eta += matrix_rotvec(rot("z", -eta) @ chips[units[0]])[2]
    eps = 0.0
    for _ in range(6):
        eps -= np.mean([matrix_rotvec(rot("y", eps) @ m @ rot("z", eta))[1] for m in mounts.values()])
    new_mounts = {s: tuple(matrix_rotvec(rot("y", eps) @ m @ rot("z", eta))) for s, m in mounts.items()}
    new_refs = {u: matrix_rotvec(rot("z", -eta) @ c) for u, c in chips.items()}
    return FixtureModel(0.0, model.level_y_deg, outer, model.inner_offset_deg - eps, model.nonorth_deg,
                        new_mounts), new_refs
