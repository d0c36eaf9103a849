"""No module of ours over 400 lines (issue 14): a module that long has more than one job; split it along its seam
(docs/code-map.md says which module does what)."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("station", "db", "web", "fixtures")
MAX_LINES = 400


def line_counts() -> dict[str, int]:
    counts = {}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            with path.open("rb") as f:
                counts[path.relative_to(ROOT).as_posix()] = sum(1 for _ in f)  # what `wc -l` counts
    return counts


def test_modules_are_at_most_400_lines():
    counts = line_counts()
    assert len(counts) > 100, "the packages' modules were not found"
    over = {p: n for p, n in counts.items() if n > MAX_LINES}
    assert not over, f"modules over {MAX_LINES} lines (split them along a seam): {over}"
