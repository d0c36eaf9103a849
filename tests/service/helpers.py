"""Station-service helpers: a fast recipe (100 Hz stream), config files, waiting for conditions."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
STANDARD = ROOT / "recipes" / "nt-ars-standard.toml"


def fast_recipe(directory: Path) -> Path:
    """The standard recipe streaming at 100 Hz: a fifth of the frames, so tests can run the fixture fast."""
    text = STANDARD.read_text()
    assert "rate_hz = 500" in text
    path = directory / "nt-ars-fast.toml"
    path.write_text(text.replace("rate_hz = 500", "rate_hz = 100"))
    return path


def station_toml(directory: Path, name: str, bays: dict[str, int], speed: float = 6.0, extra: str = "",
                 seed: int = 1) -> Path:
    recipe = fast_recipe(directory)
    lines = ["[station]", f'name = "{name}"', f'data_dir = "{directory / name}"', f'recipe = "{recipe}"',
             f"speed = {speed}", "shutdown_grace_s = 120", extra]
    for i, (bay, units) in enumerate(bays.items()):
        lines += ["[[bay]]", f'name = "{bay}"', f"sim = {{ units = {units}, seed = {seed + i} }}"]
    path = directory / f"{name}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


async def wait_for(cond, timeout: float, what: str, period: float = 0.1):
    deadline = time.monotonic() + timeout
    while True:
        value = cond()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
        await asyncio.sleep(period)


def wait_until(cond, timeout: float, what: str, period: float = 0.1, check=None):
    """The blocking twin of `wait_for`, for tests that drive the system from a plain thread. `check()` runs
    before each look (e.g. to fail at once when a process under test has died)."""
    deadline = time.monotonic() + timeout
    while True:
        if check is not None:
            check()
        value = cond()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(period)
