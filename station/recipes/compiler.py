"""Compile a recipe file into a Plan: load and validate it (loader), sequence its steps (sequence), then
resolve a limit for every measurement the plan will produce (measurements)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from station.engine.plan import Limit, Plan
from station.motion_limits import DEFAULT_GIMBAL_LIMITS, GimbalLimits

from .errors import RecipeError
from .loader import load_recipe
from .measurements import expected_measurements, resolve_limits
from .motion import NoRoute
from .optimise import optimise_steps
from .predict import optimiser_cost
from .schema import AnyStep, RecipeFile
from .sequence import MANUAL_ORDER, Sequencer

__all__ = ["CAPTURE_SECONDS", "MANUAL_ORDER", "compile_recipe"]

CAPTURE_SECONDS = 2.0  # the unit's own capture: 1000 samples in 2 s


def compile_recipe(path: str | Path, gimbal: GimbalLimits = DEFAULT_GIMBAL_LIMITS) -> tuple[Plan, list[str]]:
    """The plan of the recipe at `path` and warnings (things that run but are probably not meant).
    With `[motion] optimise` (the default) the plan is the motion optimiser's, for a `gimbal` with these limits."""
    rf, sha = load_recipe(path)
    c = _sequence(str(path), rf, rf.steps)  # the recipe as written: its errors name its own steps
    if rf.motion.optimise:
        try:
            steps = optimise_steps(rf, optimiser_cost(gimbal))
        except NoRoute as e:
            c.warnings.append(f"motion: not optimised ({e}); the steps run as written")
        else:
            try:
                c = _sequence(str(path), rf, steps)
            except RecipeError as e:  # the optimiser broke a rule the recipe kept: a bug, never run it
                raise RuntimeError(f"the motion optimiser produced an invalid plan for {path}: {e}") from e
    given = {k: Limit(v.low, v.high, v.unit) for k, v in rf.limits.items()}
    limits, errors, warnings = resolve_limits(given, expected_measurements(c.out, c.cal > 0))
    if errors:
        (field, problem), *more = errors
        raise RecipeError(str(path), field, problem, more)
    plan = Plan(
        recipe_name=rf.recipe.name,
        recipe_version=rf.recipe.version,
        recipe_sha256=sha,
        steps=tuple(c.out),
        limits=limits,
        stream_rate_hz=rf.stream.rate_hz,
        capture_seconds=CAPTURE_SECONDS,
        max_attempts=rf.recipe.max_attempts,
        settings={
            "product": rf.recipe.product,
            "description": rf.recipe.description,
            "agreement_k": rf.checks.agreement_k,
            "command_timeout_s": rf.checks.command_timeout_s,
            "motion_optimise": rf.motion.optimise,
            "mirror_poses": rf.motion.mirror_poses,  # the bound (predict.least_motion) uses the same poses
            "on_preflight_failure": rf.plate.on_preflight_failure,
            "calibration_frame": rf.calibration.frame,
        },
    )
    return plan, c.warnings + warnings


def _sequence(file: str, rf: RecipeFile, steps: Sequence[AnyStep]) -> Sequencer:
    c = Sequencer(file, rf)
    for i, step in enumerate(steps):
        c.step(i, step)
    c.finish()
    return c
