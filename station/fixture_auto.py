"""A case-frame run on an in-process simulated bay whose fixture has no model yet: characterise the simulated
fixture first, exactly as a technician does on hardware (`station fixture characterise`: reference units in
every slot of the plate, both seatings), store the model, and calibrate with it. Against hardware the station
refuses instead (station.fixture_use.FixtureModelMissing): only a person can put reference units in a bay.

The characterisation runs on a simulated bay of its own built from the same settings, so on the same fixture
(fixtures/fixture.py draws it from the settings alone), with reference units in the plate's slots."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import time
from pathlib import Path

from station.fixture_use import FixtureUse

log = logging.getLogger(__name__)

# the simulator's speed for it: an upper bound that never changes a result (docs/simulator.md, "Time"), and at
# the demo's speed of 5 it would take twice as long for nothing
MIN_SPEED = 10.0


async def characterise_sim_fixture(settings, fixture_id: str, store, data_dir: Path, made_by: str,
                                   say=None) -> FixtureUse:
    """Characterise the fixture of a simulated bay (its fixtures.bay.BaySettings) with a reference unit in each
    of its slots; store the model under `fixture_id` when `store` is given. `say(line)` tells the console."""
    from station.fixture_run import characterise_and_store

    s = settings
    speed = max(float(s.speed), MIN_SPEED)
    settings = dataclasses.replace(s, speed=speed, defects={}, serials=None, modbus_port=0, rtu=False)
    slots = list(range(s.units))
    args = argparse.Namespace(sim=s.units, gimbal=None, unit=[], slot=[], fixture_id=fixture_id, bay=fixture_id,
                              technician=made_by, speed=speed, seed=s.seed, fixture_seed=s.fixture_seed,
                              fixture_drift=s.fixture_drift_deg_per_hour, fixture_drift_max=s.fixture_drift_max_deg,
                              json=True, no_records=store is None, data_dir=str(data_dir), db=None, out=None)
    say = say or (lambda line: log.warning("%s", line))
    say(f"fixture {fixture_id} has no model for slot(s) 1..{s.units}: characterising the simulated fixture "
        "first, as `station fixture characterise` does on hardware")
    wall0, cpu0 = time.monotonic(), time.process_time()
    model, path, _, sim_s = await characterise_and_store(args, slots, store, settings)
    stored = f"stored as v{model['version']}" if "version" in model else "not stored (no records)"
    say(f"fixture {fixture_id} characterised in {sim_s:.0f} s simulated ({time.monotonic() - wall0:.0f} s wall, "
        f"{time.process_time() - cpu0:.0f} s CPU), residual RMS {model['residual_rms_deg']:.4f}°; {stored}; "
        f"recording {path}")
    source = f"records store ({fixture_id})" if store is not None else f"characterisation {path}"
    return FixtureUse(model, model.get("version"), source)
