"""Recipes: TOML files that compile to a plan (station.engine.plan), checked and timed before anything moves.
See docs/recipes.md.

The names below load on first use (PEP 562), so `station.recipes.words` (plain words, no engine) can be
imported by the records store and the dashboard without pulling in the engine."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

_WHERE = {
    "MANUAL_ORDER": "compiler", "compile_recipe": "compiler", "RecipeError": "errors",
    "REQUIRED_MEASUREMENTS": "measurements", "Measurement": "measurements",
    "expected_measurements": "measurements", "plan_measurements": "measurements",
    "DEFAULT_PROFILE": "motion", "AxisLimits": "motion", "MotionProfile": "motion", "trapezoid_time": "motion",
    "FACE_POSES": "poses", "face_at": "poses", "OVERHEAD_S": "predict", "Prediction": "predict",
    "predict": "predict", "MAX_TURN_VELOCITY_DPS": "schema",
}

__all__ = [
    "DEFAULT_PROFILE",
    "FACE_POSES",
    "MANUAL_ORDER",
    "MAX_TURN_VELOCITY_DPS",
    "OVERHEAD_S",
    "REQUIRED_MEASUREMENTS",
    "AxisLimits",
    "Measurement",
    "MotionProfile",
    "Prediction",
    "RecipeError",
    "compile_recipe",
    "expected_measurements",
    "face_at",
    "plan_measurements",
    "predict",
    "trapezoid_time",
]
assert set(__all__) == set(_WHERE)

if TYPE_CHECKING:
    from .compiler import MANUAL_ORDER, compile_recipe
    from .errors import RecipeError
    from .measurements import REQUIRED_MEASUREMENTS, Measurement, expected_measurements, plan_measurements
    from .motion import DEFAULT_PROFILE, AxisLimits, MotionProfile, trapezoid_time
    from .poses import FACE_POSES, face_at
    from .predict import OVERHEAD_S, Prediction, predict
    from .schema import MAX_TURN_VELOCITY_DPS


def __getattr__(name: str):
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    globals()[name] = value
    return value
