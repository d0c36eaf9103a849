"""No module of ours over 400 lines (issue 14): a module that long has more than one job; split it along its seam.

OVER_LIMIT names the modules still over the limit, each waiting for its split; it must only shrink: a listed
module that is back under the limit fails the test too, so whoever splits one deletes its entry."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("station", "db", "web", "fixtures")
MAX_LINES = 400

# Still over the limit on 2026-12-17, each to be split (issue 14); remove an entry with its split.
OVER_LIMIT = {
    "station/engine/unit_steps.py",
}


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
    over = {p: n for p, n in counts.items() if n > MAX_LINES and p not in OVER_LIMIT}
    assert not over, f"modules over {MAX_LINES} lines (split them along a seam): {over}"


def test_the_over_limit_list_only_shrinks():
    counts = line_counts()
    stale = sorted(p for p in OVER_LIMIT if counts.get(p, 0) <= MAX_LINES)
    assert not stale, f"no longer over {MAX_LINES} lines (or gone): delete from OVER_LIMIT: {stale}"
