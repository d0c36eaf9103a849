"""Real records for the records and analytics tests: simulated plates calibrated by the real station into a
SQLite store, once per session (about 15 s), then copied for each test so a test's dispositions stay its own.

Plate 1: 4 units (seed 7), slot 1 with the gyro-bias defect, so NTA0070001 fails on gyro.bias.x; NTA0070002's
own gyro y scale (0.944) is outside [0.95, 1.05], so it fails gyro.scale.y; the other two pass.
Plate 2: the first 2 units again without defect: NTA0070001 passes its retest, NTA0070002 fails again.
"""

from __future__ import annotations

import asyncio
import shutil
import uuid
from dataclasses import dataclass
from pathlib import Path

import pytest

from db.queries import RunFilter, find_runs, load_record
from db.store import RecordStore
from tests.station.plate import run_sim_plate
from tests.web.live import live_dashboard

FAILING = "NTA0070001"  # fails, then passes its retest
FAIL_CODE = "gyro.bias.x"
BAD_UNIT = "NTA0070002"  # fails both attempts
BAD_CODE = "gyro.scale.y"
SERIALS = ("NTA0070001", "NTA0070002", "NTA0070003", "NTA0070004")


@dataclass
class RecordsData:
    root: Path  # the recordings root: every plate's MCAP is under it
    db_file: Path
    runs: list[dict]  # every stored run row, oldest first

    def run_of(self, serial: str, attempt: int) -> dict:
        return next(r for r in self.runs if r["serial"] == serial and r["attempt"] == attempt)

    def run_with_own_recording(self, store: RecordStore, serial: str, attempt: int, new_serial: str):
        """A new run like (serial, attempt) under `new_serial`, whose recording is a copy of that run's in a runs
        directory of its own, for retention to remove: (the stored run, its runs dir, the copy)."""
        src = self.run_of(serial, attempt)
        runs_dir = self.root / f"retention-{uuid.uuid4().hex[:8]}" / "runs"
        runs_dir.mkdir(parents=True)
        copy = runs_dir / Path(src["mcap_path"]).name
        shutil.copyfile(src["mcap_path"], copy)
        return store_copy_of(store, src["run_id"], serial=new_serial, mcap_path=str(copy)), runs_dir, copy


def store_copy_of(store: RecordStore, run_id, **changes):
    """Store a new run like `run_id` but with `changes` (a fresh run_id, the store assigns the attempt)."""
    with store.engine.connect() as conn:
        rec = load_record(conn, uuid.UUID(str(run_id)))
    return store.write_run(rec.model_copy(update={"run_id": uuid.uuid4(), "attempt": None, **changes}))


SPEED = 10  # at 20 a machine loaded by other test runs sometimes starves the links (LINK_ERRORS)


async def _plates(root: Path, store: RecordStore) -> None:
    (root / "plate1").mkdir()
    (root / "plate2").mkdir()
    await run_sim_plate(root / "plate1", units=4, speed=SPEED, seed=7, defects={"1": "gyro-bias"}, writer=store,
                        ideal_fixture=True)
    await run_sim_plate(root / "plate2", units=2, speed=SPEED, seed=7, writer=store, ideal_fixture=True)


def _make(root: Path) -> RecordsData:
    db_file = root / "records.sqlite"
    store = RecordStore(f"sqlite:///{db_file}")
    try:
        asyncio.run(_plates(root, store))
        with store.engine.connect() as conn:
            runs = [dict(r) for r in find_runs(conn, RunFilter())]
    finally:
        store.close()  # the last connection closing checkpoints the WAL, so the file alone is the database
    return RecordsData(root, db_file, runs)


EXPECTED = [(FAILING, 1, "FAIL", FAIL_CODE), (FAILING, 2, "PASS", None), (BAD_UNIT, 1, "FAIL", BAD_CODE),
            (BAD_UNIT, 2, "FAIL", BAD_CODE), ("NTA0070003", 1, "PASS", None), ("NTA0070004", 1, "PASS", None)]


def _outcomes(data: RecordsData) -> list[tuple]:
    return sorted((r["serial"], r["attempt"], r["outcome"], r["failure_code"]) for r in data.runs)


_MADE: list[RecordsData] = []


@pytest.fixture(scope="session")
def records_data(tmp_path_factory) -> RecordsData:
    # Each test module takes this fixture as its own attribute, which pytest treats as a fixture of its own;
    # the data set is made once per session all the same.
    if _MADE:
        return _MADE[0]
    # A machine loaded by other test runs sometimes disturbs a simulated link (LINK_ERRORS, link.sample_loss
    # before the defect's own code): such a data set is made again, at most twice, and then must be as planned.
    for _ in range(3):
        data = _make(tmp_path_factory.mktemp("records-data"))
        if _outcomes(data) == EXPECTED:
            break
    assert _outcomes(data) == EXPECTED, _outcomes(data)
    _MADE.append(data)
    return data


@pytest.fixture
def records_store(records_data, tmp_path):
    copy = tmp_path / "records.sqlite"
    shutil.copyfile(records_data.db_file, copy)
    store = RecordStore(f"sqlite:///{copy}")
    yield store
    store.close()


@pytest.fixture
def records_dashboard(records_data, records_store):
    """(base URL, app, store) of a live dashboard over a private copy of the records."""
    with live_dashboard(records_store, recordings_roots=[records_data.root]) as (base, app):
        yield base, app, records_store


@pytest.fixture
def quinn(records_dashboard):
    """A quality engineer's session on the records dashboard."""
    from tests.web.conftest import session

    with session(records_dashboard[0], "quinn") as c:
        yield c
