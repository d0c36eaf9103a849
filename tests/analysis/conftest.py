import asyncio

import pytest

from tests.analysis.simrun import run_station

# unit 1 good, unit 2 shifts in its slot between the face passes, unit 3 ten times the noise
DEFECTS = {"2": "loose-mount", "3": "noisy"}


@pytest.fixture(scope="session")
def sim_run():
    """One simulated run of three units, shared by the analysis and recorder tests (about 80 simulated s)."""
    return asyncio.run(run_station(units=3, speed=20, seed=21, defects=DEFECTS))
