"""The measurements a plan makes the engine report (names and units from the catalog, station.recipes.catalog).
A recipe must give a limit for every one its plan will produce, so nothing is ever reported without a
pass/fail; the engine imports these names instead of spelling them again. `*` in a name stands for a verify
step's `name`."""

from __future__ import annotations

import fnmatch
from collections.abc import Iterable, Mapping

from station.engine.plan import Calibrate, Limit, Plan, ReadBack, Step, VerifyPose, VerifyTurn
from station.recipes.catalog import REQUIRED_MEASUREMENTS, MeasurementSpec, When

__all__ = ["REQUIRED_MEASUREMENTS", "MeasurementSpec", "When", "expected_measurements", "plan_measurements",
           "resolve_limits"]


def expected_measurements(steps: Iterable[Step], calibrates: bool) -> dict[str, MeasurementSpec]:
    """Concrete names (verify patterns filled in with the steps' names) the engine will report for a plan."""
    steps = list(steps)
    names = {
        VerifyPose: [s.name for s in steps if isinstance(s, VerifyPose)],
        VerifyTurn: [s.name for s in steps if isinstance(s, VerifyTurn)],
    }
    produced = {
        "always": True,
        "calibration": calibrates,
        "read_back": any(isinstance(s, ReadBack) for s in steps),
    }
    out: dict[str, MeasurementSpec] = {}
    for name, m in REQUIRED_MEASUREMENTS.items():
        if produced.get(m.when, False):
            out[name] = m
        elif m.when in ("verify_pose", "verify_turn"):
            for v in names[VerifyPose if m.when == "verify_pose" else VerifyTurn]:
                out[name.replace("*", v)] = m
    return out


def resolve_limits(
    given: Mapping[str, Limit], expected: Mapping[str, MeasurementSpec]
) -> tuple[dict[str, Limit], list[tuple[str, str]], list[str]]:
    """Expand `*` keys over the expected names (an exact key wins over a pattern).

    Returns (limits by concrete name, errors as (field, problem), warnings)."""
    errors: list[tuple[str, str]] = []
    warnings: list[str] = []
    out: dict[str, Limit] = {}
    patterns = {k: v for k, v in given.items() if "*" in k}
    for key, lim in given.items():
        if "*" not in key:
            if key not in expected:
                warnings.append(f"limits.{key}: no step of this recipe produces this measurement")
            out[key] = lim
    for key in patterns:
        if not fnmatch.filter(expected, key):
            errors.append((f"limits.{key}", "pattern matches no measurement this recipe produces"))
    for name, m in expected.items():
        if name not in out:
            hits = [k for k in patterns if fnmatch.fnmatchcase(name, k)]
            if len(hits) > 1:
                errors.append((f"limits.{hits[1]}", f"{name} is matched by both {hits[0]!r} and {hits[1]!r}"))
                continue
            if not hits:
                errors.append(
                    (f"limits.{name}", f"missing: the engine reports {name} ({m.meaning}, {m.unit})")
                )
                continue
            out[name] = patterns[hits[0]]
        key = name if name in given else next(k for k in patterns if fnmatch.fnmatchcase(name, k))
        if out[name].unit != m.unit:
            errors.append((f"limits.{key}.unit", f"{name} is reported in {m.unit!r}, got {out[name].unit!r}"))
    return out, errors, warnings


def plan_measurements(plan: Plan) -> dict[str, MeasurementSpec]:
    """What the engine should report for this plan (names and units)."""
    return expected_measurements(plan.steps, any(isinstance(s, Calibrate) for s in plan.steps))
