"""Whatever is in the file, compiling it either works or raises RecipeError: never anything else."""

from __future__ import annotations

import tempfile
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from station.recipes import RecipeError, compile_recipe, predict

from .helpers import standard_text

LINES = standard_text().splitlines(keepends=True)
_DIR = tempfile.TemporaryDirectory(prefix="recipe-fuzz-")


def attempt(data: bytes) -> None:
    path = Path(_DIR.name) / "fuzz.toml"
    path.write_bytes(data)
    try:
        plan, _ = compile_recipe(path)
    except RecipeError as e:
        assert str(e).startswith(f"{path}: ")
    else:
        assert predict(plan).total >= 0


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=2000))
def test_garbage_bytes(data):
    attempt(data)


toml_ish = st.lists(
    st.sampled_from([*'[]{}="., -+0123456789eaxyz_#*', "kind", "steps", "turn"]), max_size=30
).map("".join)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_mutated_standard_recipe(data):
    """Delete, duplicate or overwrite a few lines of the real recipe: deep, mostly-valid inputs."""
    lines = list(LINES)
    for _ in range(data.draw(st.integers(1, 3))):
        i = data.draw(st.integers(0, len(lines) - 1))
        op = data.draw(st.sampled_from(["delete", "duplicate", "replace", "number"]))
        if op == "delete":
            del lines[i]
        elif op == "duplicate":
            lines.insert(i, lines[i])
        elif op == "replace":
            lines[i] = data.draw(toml_ish) + "\n"
        elif "=" in lines[i]:
            key = lines[i].split("=", 1)[0]
            value = data.draw(
                st.one_of(
                    st.floats(allow_nan=False, allow_infinity=False).map(repr),
                    st.integers(-(10**6), 10**6).map(str),
                    st.sampled_from(['"+z"', '"x"', "true", "[1, 2]", '"turn"']),
                )
            )
            lines[i] = f"{key}= {value}\n"
    attempt("".join(lines).encode())
