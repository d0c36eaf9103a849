"""One error type for every way a recipe can be wrong, so callers (CLI, engine, tests) catch one thing and
an operator reads one line that names the file, the field and the problem."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any


class RecipeError(Exception):
    """`file: field: problem`; `more` holds further (field, problem) pairs found in the same pass."""

    def __init__(self, file: str, field: str, problem: str, more: Sequence[tuple[str, str]] = ()) -> None:
        super().__init__(file, field, problem)
        self.file = str(file)
        self.field = field
        self.problem = problem
        self.more = tuple(more)

    def __str__(self) -> str:
        text = f"{self.file}: {self.field}: {self.problem}" if self.field else f"{self.file}: {self.problem}"
        if self.more:
            text += f" (and {len(self.more)} more: {', '.join(f for f, _ in self.more[:3])})"
        return text

    def as_dict(self) -> dict[str, Any]:
        return {
            "file": self.file,
            "field": self.field,
            "problem": self.problem,
            "more": [{"field": f, "problem": p} for f, p in self.more],
        }


def dotted(loc: Sequence[str | int]) -> str:
    """('steps', 4, 'outer') -> 'steps[4].outer'."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out
