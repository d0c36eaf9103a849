"""Helpers: run the standard recipe on an in-process simulated bay over real ptys and Modbus TCP."""

from __future__ import annotations

import asyncio
import json
import os
import tempfile
from pathlib import Path

from fixtures.bay import BaySettings, SimBay
from station.engine.runner import StationInfo
from station.recipes.compiler import compile_recipe
from station.runs import BayEndpoints, run_plate

ROOT = Path(__file__).resolve().parents[2]
STANDARD = ROOT / "recipes" / "nt-ars-standard.toml"
# A separate simulator (station-sim) is hardware to the station, which calibrates in the case frame only with a
# fixture model. Tests whose point is not the fixture start it with --ideal-fixture and give the station this
# model of it (`--fixture-model`): exact axes, a level base, no mounting correction (the world before models)
IDEAL_MODEL = {"level_x_deg": 0.0, "level_y_deg": 0.0, "outer_offset_deg": 0.0, "inner_offset_deg": 0.0,
               "nonorth_deg": 0.0, "mounts_deg": {str(s): [0.0, 0.0, 0.0] for s in range(8)}}


def ideal_model_file() -> str:
    path = Path(tempfile.gettempdir()) / f"nt-ars-ideal-fixture-model-{os.getpid()}.json"
    if not path.exists():
        path.write_text(json.dumps(IDEAL_MODEL))
    return str(path)


def at_step(index: int, action):
    """An observer that calls `action()` (sync or async) when step `index` begins."""

    def start(bus) -> asyncio.Task:
        sub = bus.subscribe(f"at-step-{index}", maxsize=10000)

        async def watch():
            async for doc in sub:
                if doc.kind == "event_page" and doc.descriptor == "steps" and \
                        doc.data["phase"][0] == "begin" and doc.data["index"][0] == index:
                    res = action()
                    if asyncio.iscoroutine(res):
                        await res

        return asyncio.create_task(watch())

    return start


async def sim_fixture(plan, settings: BaySettings, writer, tmp_path: Path):
    """The product's path to a case-frame run's fixture model on a simulated bay (as `station run --sim`): an
    ideal fixture needs none; else the store's latest for the bay's fixture, or (none yet) the fixture is
    characterised first and the model stored."""
    from station.fixture_auto import characterise_sim_fixture
    from station.fixture_use import FixtureModelMissing, FixtureUse, resolve

    store = getattr(writer, "local", writer)
    try:
        return resolve(plan, settings.fixture_id(), store, FixtureUse() if settings.ideal() else None,
                       range(settings.units))
    except FixtureModelMissing:
        return await characterise_sim_fixture(settings, settings.fixture_id(), store, tmp_path, "pytest")


async def run_sim_plate(tmp_path: Path, units: int, speed: float, seed: int = 1, defects=None, writer=None,
                        observers=None, before=None, recipe: Path = STANDARD, ideal_fixture: bool = False,
                        fixture_seed: int | None = None):
    """Returns (PlateResult, bay); the bay is stopped when this returns, but its objects stay readable.
    `before(bay)` runs once the bay is up, before the run starts (e.g. to seed a unit's NVM).
    The bay's fixture is the realistic one drawn from `fixture_seed` (default: `seed`), characterised first when
    `writer` has no model of it; a test whose point is not the fixture says `ideal_fixture=True`."""
    plan, _ = compile_recipe(recipe)
    settings = BaySettings(units=units, speed=speed, seed=seed, defects=defects or {}, modbus_port=0,
                           fixture_seed=fixture_seed, ideal_fixture=True if ideal_fixture else None)
    fixture = await sim_fixture(plan, settings, writer, tmp_path)
    async with SimBay(settings) as bay:
        if before is not None:
            before(bay)
        ep = bay.endpoints()
        endpoints = BayEndpoints(f"tcp://127.0.0.1:{ep['modbus']['port']}", [u["port"] for u in ep["units"]],
                                 [u["serial"] for u in ep["units"]])
        obs = [o(bay) if callable(o) and getattr(o, "wants_bay", False) else o for o in observers or []]
        info = StationInfo(operator="pytest", fixture_id=bay.fixture_id)
        result = await run_plate(plan, endpoints, info, tmp_path, writer, time_scale=speed, observers=obs,
                                 clock=bay.clock, fixture=fixture)
        return result, bay
