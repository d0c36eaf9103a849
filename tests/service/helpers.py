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


def store_true_fixture_models(data_dir: Path, bays: list[tuple[int, int]]) -> None:
    """Put each simulated bay's true fixture model (units, seed: its realistic fixture, drawn from the seed) in
    the station's local records store, as a characterisation would have stored it: the service then finds a
    model and does not characterise at its start (~12 s of CPU per bay). For tests whose point is not the
    fixture; the characterisation at a first start is tested on its own (test_service, test_fixture_gate)."""
    from db.store import RecordStore
    from fixtures.bay import BaySettings
    from fixtures.fixture import build_fixture, fixture_id
    from station.fixture_use import from_sim_truth

    data_dir.mkdir(parents=True, exist_ok=True)
    with RecordStore(f"sqlite:///{data_dir / 'records.sqlite'}") as store:
        for units, seed in bays:
            settings = BaySettings(units=units, seed=seed, modbus_port=0)
            model = from_sim_truth(build_fixture(settings).truth()).model
            if store.latest_fixture_model(fixture_id(settings)) is None:  # a restart finds its own
                store.add_fixture_model(fixture_id(settings), model, "tests (the simulated fixture's truth)")


def station_toml(directory: Path, name: str, bays: dict[str, int], speed: float = 6.0, extra: str = "",
                 seed: int = 1, true_models: bool = False) -> Path:
    """`true_models`: the bays' fixtures are known already (store_true_fixture_models)."""
    recipe = fast_recipe(directory)
    if true_models:
        store_true_fixture_models(directory / name, [(units, seed + i) for i, units in enumerate(bays.values())])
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
