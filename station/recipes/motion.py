"""The route solver for the gimbal's motion (the limits and a move's time are station.motion_limits'): it
orders a plan's free captures, picks each one's equivalent gimbal angles and its turns' directions so the
gimbal spends the least time moving (used by the optimiser for a plan and by the predictor for its bound).

The solver knows poses and times only; which steps may be reordered is decided by the caller (optimise.py)."""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from station.motion_limits import DEFAULT_GIMBAL_LIMITS, AxisLimits, GimbalLimits

Pose = tuple[float, float]  # (outer, inner) in degrees, R = Rx(outer)·Ry(inner)


def axis_time(distance: float, velocity: float, accel: float, limits: AxisLimits) -> float:
    """As the drive runs a recipe's motion: the engine commands decel = accel, each clamped to the axis'."""
    return limits.move_time(distance, velocity, accel, accel)


# --- the route problem ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Leg:
    """How one step moves: its commanded velocity and acceleration, and the settle after its motion."""

    velocity: float
    accel: float
    settle: float = 0.0


@dataclass(frozen=True)
class Visit:
    """A capture that needs the gimbal at any one of `poses` (equivalent for the capture). The gimbal moves
    there only if it is not already there, so two captures at the same pose share it."""

    poses: tuple[Pose, ...]
    leg: Leg


@dataclass(frozen=True)
class Goto:
    """An explicit move to exactly this pose; always commanded."""

    pose: Pose
    leg: Leg


@dataclass(frozen=True)
class Spin:
    """A turn of one axis by `degrees` from wherever the gimbal is (no move before it). `free`: a full 360°
    turn whose direction the solver picks; successive free turns on one axis alternate. An x turn needs the
    inner axis at a multiple of `inner_step` (180: a roll about ±x; 360: about +x, so the rate's sign is the
    turn's)."""

    axis: str
    degrees: float
    leg: Leg
    free: bool = False
    inner_step: float = 180.0


Item = Visit | Goto | Spin


@dataclass(frozen=True)
class Group:
    """Items to do in any order. `move_first`: the first of them may not be a capture at the pose the gimbal is
    already at (it must move, or turn, first)."""

    items: tuple[Item, ...]
    move_first: bool = False


@dataclass(frozen=True)
class RouteCost:
    """What a route costs. As predicted: each step's own velocity/accel (clamped to the axes), plus its settle
    and the fixed command cost of every move and turn actually commanded. `at_max`: every motion at the
    axes' maxima (turns also at most `turn_velocity_cap`, the gyro's range), nothing else: the lower bound."""

    gimbal: GimbalLimits = DEFAULT_GIMBAL_LIMITS
    move_extra: float = 0.0
    turn_extra: float = 0.0
    at_max: bool = False
    turn_velocity_cap: float = math.inf

    def moves(self, src: np.ndarray, dst: np.ndarray, leg: Leg, always: bool) -> np.ndarray:
        """(len(src), len(dst)) seconds from each pose to each; both axes at once, so the slower one counts."""
        t = np.zeros((len(src), len(dst)))
        for k, lim in enumerate((self.gimbal.outer, self.gimbal.inner)):
            d = dst[None, :, k] - src[:, None, k]
            t = np.maximum(t, lim.move_time(d) if self.at_max else lim.move_time(d, leg.velocity, leg.accel, leg.accel))
        if self.at_max:
            return t
        extra = self.move_extra + leg.settle
        if always:
            return t + extra
        moved = np.any(np.abs(dst[None, :, :] - src[:, None, :]) > 1e-9, axis=2)
        return np.where(moved, t + extra, 0.0)

    def spin(self, item: Spin) -> float:
        lim = self.gimbal.axis(item.axis)
        if self.at_max:
            return lim.move_time(item.degrees, min(lim.max_velocity, self.turn_velocity_cap))
        return axis_time(item.degrees, item.leg.velocity, item.leg.accel, lim) + self.turn_extra + item.leg.settle


@dataclass(frozen=True)
class Route:
    """The solver's answer. `order[s]`: segment s's items in the order to do them (indices into the segment);
    `poses[s][j]`: where item j of segment s ends (a Visit's chosen pose, a turn's end); `degrees[s][j]`: a
    turn's signed angle (None for other items); `seconds`: the route's cost."""

    seconds: float
    order: tuple[tuple[int, ...], ...]
    poses: tuple[tuple[Pose, ...], ...]
    degrees: tuple[tuple[float | None, ...], ...]


class NoRoute(ValueError):
    """No order, pose or direction keeps the gimbal inside its travel (or a turn's axis rule)."""


def equivalent_poses(pose: Pose, travel: float, mirror: bool = True) -> tuple[Pose, ...]:
    """Every pose within ±travel at which a sensor on the plate reads the same gravity vector as at `pose`.

    Always: the same rotation, each axis shifted by whole turns (the cable wrap is the only difference).
    With `mirror`, also the poses that differ from it by a rotation about the vertical, which gravity cannot
    see: (180 − outer, inner + 180); and with the outer axis at ±90° the inner axis is vertical, so any inner
    angle will do (multiples of 90 are offered). Sorted, so the choice among equals is deterministic."""
    o, i = pose
    bases = [(o, i)]
    if mirror:
        bases.append((180.0 - o, i + 180.0))
        if abs(math.cos(math.radians(o))) < 1e-9:
            bases += [(o, 90.0 * k) for k in range(4)]
    out: set[Pose] = set()
    for bo, bi in bases:
        for oo in _shifts(bo, travel):
            for ii in _shifts(bi, travel):
                out.add((round(oo, 9) + 0.0, round(ii, 9) + 0.0))
    return tuple(sorted(out, key=lambda p: (abs(p[0]) + abs(p[1]), p)))


def _shifts(angle: float, travel: float) -> list[float]:
    base = math.remainder(angle, 360.0)
    return [base + 360.0 * k for k in range(-3, 4) if abs(base + 360.0 * k) <= travel + 1e-9]


def solve(segments: Sequence[Sequence[Item] | Group], cost: RouteCost, start: Pose = (0.0, 0.0),
          travel: float | None = None, alternate: bool = True) -> Route:
    """The cheapest route: segments in their order, each segment's items in any order (one item: fixed).

    Exact: a dynamic programme over (items done, pose), Held-Karp style, with every candidate pose. With
    `alternate`, each axis' free turns alternate in direction (both starting directions are tried); without,
    each free turn's direction is free on its own (a relaxation, for a bound). `travel`: ± degrees either axis
    may reach (default: the cost's gimbal's)."""
    if travel is None:
        travel = cost.gimbal.travel
    groups = [s if isinstance(s, Group) else Group(tuple(s)) for s in segments]
    axes = sorted({it.axis for g in groups for it in g.items if isinstance(it, Spin) and it.free})
    best: _Solved | None = None
    starts = itertools.product((1.0, -1.0), repeat=len(axes)) if alternate else [()]
    for first in starts:
        solved = _Solver(groups, cost, start, travel, dict(zip(axes, first, strict=True)) if alternate else None)
        r = solved.run()
        if r is not None and (best is None or r.seconds < best.seconds - 1e-9):
            best = r
    if best is None:
        raise NoRoute("no route keeps the gimbal within its travel limits")
    return best.route


@dataclass
class _Solved:
    seconds: float
    route: Route


class _Solver:
    def __init__(self, groups: list[Group], cost: RouteCost, start: Pose, travel: float,
                 first: dict[str, float] | None):
        self.segments = [list(g.items) for g in groups]
        self.move_first = [g.move_first for g in groups]
        self.cost, self.travel, self.first = cost, travel, first
        self.index: dict[Pose, int] = {}
        self.poses: list[Pose] = []
        self.start = self._add(start)
        for seg in self.segments:
            for it in seg:
                for p in it.poses if isinstance(it, Visit) else (it.pose,) if isinstance(it, Goto) else ():
                    self._add(p)
        # close the pose set under the turns (a turn from any reachable pose lands on a pose we can index)
        spins = [it for seg in self.segments for it in seg if isinstance(it, Spin)]
        for _ in range(len(spins)):
            before = len(self.poses)
            for it in spins:
                for p in list(self.poses):
                    for d in (it.degrees, -it.degrees) if it.free else (it.degrees,):
                        q = self._turned(p, it.axis, d)
                        if q is not None:
                            self._add(q)
            if len(self.poses) == before or len(self.poses) > 4000:
                break
        self.P = np.array(self.poses, dtype=float)
        self._cache: dict[tuple, np.ndarray] = {}

    def _add(self, p: Pose) -> int:
        key = (round(p[0], 9) + 0.0, round(p[1], 9) + 0.0)
        if key not in self.index:
            self.index[key] = len(self.poses)
            self.poses.append(key)
        return self.index[key]

    def _turned(self, p: Pose, axis: str, degrees: float) -> Pose | None:
        k = 0 if axis == "x" else 1
        q = list(p)
        q[k] += degrees
        if abs(q[k]) > self.travel + 1e-9:
            return None
        return (round(q[0], 9) + 0.0, round(q[1], 9) + 0.0)

    def _matrix(self, leg: Leg, dst: tuple[int, ...], always: bool) -> np.ndarray:
        key = (leg, dst, always)
        if key not in self._cache:
            self._cache[key] = self.cost.moves(self.P, self.P[list(dst)], leg, always)
        return self._cache[key]

    def _sign(self, it: Spin, done_before: int) -> tuple[float, ...]:
        if not it.free:
            return (math.copysign(1.0, it.degrees),)
        if self.first is None:
            return (1.0, -1.0)
        return (self.first[it.axis] * (-1.0) ** done_before,)

    def _step(self, x: np.ndarray, it: Item, turns_before: int, must_move: bool = False):
        """Arriving costs after `it` from costs `x` per pose: (new costs, predecessor per pose, degrees per pose)."""
        n = len(self.poses)
        new, prev = np.full(n, np.inf), np.full(n, -1, dtype=int)
        deg = np.full(n, np.nan)
        if isinstance(it, Visit | Goto):
            dst = tuple(self.index[(round(p[0], 9) + 0.0, round(p[1], 9) + 0.0)] for p in
                        (it.poses if isinstance(it, Visit) else (it.pose,)))
            m = x[:, None] + self._matrix(it.leg, dst, isinstance(it, Goto))
            if must_move:
                m[np.array(dst), np.arange(len(dst))] = np.inf  # staying put is not allowed here
            arg = np.argmin(m, axis=0)
            val = m[arg, np.arange(len(dst))]
            for c, d in enumerate(dst):
                if val[c] < new[d]:
                    new[d], prev[d] = val[c], arg[c]
            return new, prev, deg
        t = self.cost.spin(it)
        for u in np.flatnonzero(np.isfinite(x)):
            p = self.poses[u]
            if it.axis == "x" and abs(math.remainder(p[1], it.inner_step)) > 1e-9:
                continue  # not a roll about the sensor's x (or about -x, for a verified turn)
            for s in self._sign(it, turns_before):
                q = self._turned(p, it.axis, s * abs(it.degrees))
                if q is None:
                    continue
                v = self.index[q]
                if x[u] + t < new[v]:
                    new[v], prev[v], deg[v] = x[u] + t, u, s * abs(it.degrees)
        return new, prev, deg

    def run(self) -> _Solved | None:
        x = np.full(len(self.poses), np.inf)
        x[self.start] = 0.0
        turns_done: dict[str, int] = {}
        tables = []  # per segment: {mask: (item, prev, deg)} for the back-track
        for seg, move_first in zip(self.segments, self.move_first, strict=True):
            n = len(seg)
            dp: dict[int, np.ndarray] = {0: x}
            back: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}
            for mask in sorted(range(1 << n), key=lambda m: bin(m).count("1")):
                if mask not in dp or not np.isfinite(dp[mask]).any():
                    continue
                for j in range(n):
                    if mask >> j & 1:
                        continue
                    it = seg[j]
                    before = 0
                    if isinstance(it, Spin) and it.free:
                        done = (seg[k] for k in range(n) if mask >> k & 1)
                        before = turns_done.get(it.axis, 0) + sum(
                            1 for o in done if isinstance(o, Spin) and o.free and o.axis == it.axis)
                    new, prev, deg = self._step(dp[mask], it, before, move_first and mask == 0)
                    nm = mask | 1 << j
                    if nm not in dp:
                        dp[nm] = np.full(len(self.poses), np.inf)
                        back[nm] = (np.full(len(self.poses), -1, dtype=int), np.full(len(self.poses), -1, dtype=int),
                                    np.full(len(self.poses), np.nan), np.zeros(0))
                    better = new < dp[nm]
                    dp[nm] = np.where(better, new, dp[nm])
                    items, prevs, degs, _ = back[nm]
                    items[better], prevs[better], degs[better] = j, prev[better], deg[better]
            full = (1 << n) - 1
            x = dp.get(full, np.full(len(self.poses), np.inf))
            tables.append(back)
            for it in seg:
                if isinstance(it, Spin) and it.free:
                    turns_done[it.axis] = turns_done.get(it.axis, 0) + 1
        if not np.isfinite(x).any():
            return None
        u = int(np.argmin(x))
        total = float(x[u])
        order: list[tuple[int, ...]] = []
        poses: list[tuple[Pose, ...]] = []
        degrees: list[tuple[float | None, ...]] = []
        for seg, back in zip(reversed(self.segments), reversed(tables), strict=True):
            mask, seq = (1 << len(seg)) - 1, []
            ends: dict[int, Pose] = {}  # every item of the segment is done once, so each gets one
            turned: list[float | None] = [None] * len(seg)
            while mask:
                items, prevs, dg, _ = back[mask]
                j = int(items[u])
                seq.append(j)
                ends[j] = self.poses[u]
                if isinstance(seg[j], Spin):
                    turned[j] = float(dg[u])
                u, mask = int(prevs[u]), mask & ~(1 << j)
            order.append(tuple(reversed(seq)))
            poses.append(tuple(ends[j] for j in range(len(seg))))
            degrees.append(tuple(turned))
        route = Route(total, tuple(reversed(order)), tuple(reversed(poses)), tuple(reversed(degrees)))
        return _Solved(total, route)
