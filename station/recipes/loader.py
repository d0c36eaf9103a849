"""Read a recipe file: bytes (hashed as they are), TOML, schema. Every failure becomes one RecipeError."""

from __future__ import annotations

import difflib
import hashlib
import re
import tomllib
from pathlib import Path
from typing import Any

from pydantic import ValidationError
from pydantic_core import ErrorDetails

from .errors import RecipeError, dotted
from .schema import STEP_MODELS, LimitModel, RecipeFile, Strict

# the file's tables that are one model each ([recipe], [motion]...; not limits or steps, a dict and a list)
_SECTIONS: dict[str, type[Strict]] = {
    name: a for name, info in RecipeFile.model_fields.items()
    if isinstance(a := info.annotation, type) and issubclass(a, Strict)
}


def load_recipe(path: str | Path) -> tuple[RecipeFile, str]:
    """The validated recipe and the SHA-256 of the file's bytes."""
    file = str(path)
    try:
        raw = Path(path).read_bytes()
    except OSError as e:
        raise RecipeError(file, "", f"cannot read the file: {e.strerror or e}") from None
    sha = hashlib.sha256(raw).hexdigest()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise RecipeError(file, f"byte {e.start}", "not UTF-8 text (a TOML file must be UTF-8)") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise _toml_error(file, str(e)) from None
    except RecursionError:
        raise RecipeError(file, "", "invalid TOML: nested too deeply") from None
    try:
        return RecipeFile.model_validate(data), sha
    except ValidationError as e:
        # an unknown key first: a typo also shows up as the real key missing, and the typo is the cause
        errs = sorted(e.errors(include_url=False), key=lambda err: err["type"] != "extra_forbidden")
        problems = [_describe(err) for err in errs]
        (field, problem), *more = problems
        raise RecipeError(file, field, problem, more) from None


def _toml_error(file: str, msg: str) -> RecipeError:
    m = re.search(r"\(at line (\d+), column (\d+)\)", msg)
    where = f"line {m.group(1)}, column {m.group(2)}" if m else ""
    problem = msg[: m.start()].strip() if m else msg
    return RecipeError(file, where, f"invalid TOML: {problem}")


def _describe(err: ErrorDetails) -> tuple[str, str]:
    """(dotted field, problem) for one pydantic error, worded for a recipe author."""
    loc = list(err["loc"])
    # a discriminated union puts the step's kind into the path: steps[4].move.outer -> steps[4].outer
    kind: str | None = None
    if len(loc) >= 3 and loc[0] == "steps" and isinstance(loc[1], int) and loc[2] in STEP_MODELS:
        kind = str(loc.pop(2))  # a key of STEP_MODELS, so a str already
    field, kind_err = dotted(loc), err["type"]
    inp, ctx = err.get("input"), err.get("ctx") or {}
    if kind_err == "missing":
        what = "section" if len(loc) == 1 else "field"
        return field, f"required {what} missing"
    if kind_err == "extra_forbidden":
        allowed = _allowed(loc, kind)
        close = difflib.get_close_matches(str(loc[-1]), allowed, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        hint += f"; allowed here: {', '.join(allowed)}" if allowed else ""
        return field, f"unknown key{hint}"
    if kind_err == "union_tag_not_found":
        return f"{field}.kind", f"required field missing (one of {', '.join(STEP_MODELS)})"
    if kind_err == "union_tag_invalid":
        return f"{field}.kind", f"must be one of {', '.join(STEP_MODELS)}, got {ctx.get('tag')!r}"
    if kind_err == "value_error":
        return field, err["msg"].removeprefix("Value error, ")
    if kind_err in ("too_short", "too_long") and isinstance(inp, list):
        n = ctx.get("min_length") if kind_err == "too_short" else ctx.get("max_length")
        return (
            field,
            f"must have {'at least' if kind_err == 'too_short' else 'at most'} {n} items, got {_show(inp)}",
        )
    if kind_err == "string_too_short":
        return field, "must not be empty"
    msg = err["msg"]
    return field, f"{msg[0].lower()}{msg[1:]}, got {_show(inp)}"


def _allowed(loc: list[Any], kind: str | None) -> list[str]:
    model: type[Strict] | None = None
    if len(loc) == 1:
        model = RecipeFile
    elif len(loc) == 2 and loc[0] in _SECTIONS:
        model = _SECTIONS[loc[0]]
    elif loc[0] == "steps" and kind is not None:
        model = STEP_MODELS[kind]
    elif loc[0] == "limits" and len(loc) == 3:
        model = LimitModel
    return list(model.model_fields) if model else []


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
