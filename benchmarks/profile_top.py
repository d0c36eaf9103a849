"""The top lines of a py-spy raw profile (`py-spy record -f raw`): the functions with the most samples,
by own time (the innermost frame) and by total time (anywhere on the stack).

    .venv/bin/python -m benchmarks.profile_top /tmp/prof/sim.txt [--top 15]
"""

from __future__ import annotations

import argparse
import re
from collections import Counter
from pathlib import Path

_LINE = re.compile(r"^(.*) (\d+)$")
_FRAME = re.compile(r"^(.*) \((.*?)(?::\d+)?\)$")  # "func (file:line)" -> func, file


def _name(frame: str) -> str:
    m = _FRAME.match(frame)
    if not m:
        return frame
    path = m.group(2)
    for marker in ("site-packages/", "lib/python3.11/"):
        if marker in path:
            path = path.split(marker, 1)[1]
    return f"{m.group(1)} ({path})"


def top(path: Path, n: int = 15) -> str:
    own, total, samples = Counter(), Counter(), 0
    for line in path.read_text().splitlines():
        m = _LINE.match(line)
        if not m:
            continue
        count = int(m.group(2))
        frames = [_name(f) for f in m.group(1).split(";") if not f.startswith(("process ", "thread "))]
        if not frames:
            continue
        samples += count
        own[frames[-1]] += count
        for f in set(frames):
            total[f] += count
    rows = [f"{samples} samples", f"{'own %':>6} {'total %':>7}  function"]
    for f, c in own.most_common(n):
        rows.append(f"{100 * c / samples:6.1f} {100 * total[f] / samples:7.1f}  {f}")
    rows.append(f"{'':>6} {'total %':>7}  (by total)")
    for f, c in total.most_common(n):
        rows.append(f"{'':>6} {100 * c / samples:7.1f}  {f}")
    return "\n".join(rows)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("profile", type=Path)
    p.add_argument("--top", type=int, default=15)
    a = p.parse_args()
    print(top(a.profile, a.top))


if __name__ == "__main__":
    main()
