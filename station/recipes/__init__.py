"""Recipes: TOML files that compile to a plan (station.engine.plan), checked and timed before anything moves.
See docs/recipes.md."""

from .compiler import MANUAL_ORDER, compile_recipe
from .errors import RecipeError
from .measurements import REQUIRED_MEASUREMENTS, MeasurementSpec, expected_measurements, plan_measurements
from .poses import FACE_POSES, face_at
from .predict import OVERHEAD_S, Prediction, predict
from .schema import MAX_TURN_VELOCITY_DPS

__all__ = [
    "FACE_POSES",
    "MANUAL_ORDER",
    "MAX_TURN_VELOCITY_DPS",
    "OVERHEAD_S",
    "REQUIRED_MEASUREMENTS",
    "MeasurementSpec",
    "Prediction",
    "RecipeError",
    "compile_recipe",
    "expected_measurements",
    "face_at",
    "plan_measurements",
    "predict",
]
