"""A week of a line for the quality pages' browser tests, from real runs.

The real station calibrates one simulated plate of 8 units (seed 11; slots 2 and 6 noisy, so they fail
noise.accel, the line's top failure; slot 4 with the gyro-bias defect) into a SQLite store. Those 8 runs are
kept as they are (now, their own serials, their MCAP recording), and their records are written again by the
store's own `write_run` under new serials (NTW…), 4 units an hour drawn at random from the 8, over the 7 days
before: the quality page gets what a week looks like (168 hourly buckets, hundreds of points on a control
chart, many of them out of limits). Only the copies' times, serials and run ids differ from what the station
wrote; their recording is the plate's, which has no unit of their serial (their run pages have no plots, the
originals' do). About 25 s of CPU, once per session."""

from __future__ import annotations

import asyncio
import random
import uuid
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest

from db.models import RunRecord
from db.store import RecordStore
from tests.station.plate import run_sim_plate
from tests.web.live import live_dashboard

NOISY_SLOTS = (2, 6)
BIAS_SLOT = 4
UNITS = 8
PER_HOUR = 4
HOURS = 7 * 24


class _Keeping:
    """The station's records writer, keeping each record it writes (to be written again at other times)."""

    def __init__(self, store: RecordStore):
        self.store, self.records = store, []

    def __getattr__(self, name):
        return getattr(self.store, name)

    def write_run(self, record: RunRecord):
        self.records.append(record)
        return self.store.write_run(record)


@dataclass
class WeekData:
    root: Path
    db_file: Path
    originals: list[RunRecord]  # the station's own 8 runs, in slot order
    copies: int

    def original(self, slot: int) -> RunRecord:
        return next(r for r in self.originals if r.slot == slot)


def _copy(rec: RunRecord, serial: str, at: datetime) -> RunRecord:
    took = rec.ended_at - rec.started_at
    return rec.model_copy(update={"run_id": uuid.uuid4(), "serial": serial, "attempt": None,
                                  "started_at": at, "ended_at": at + took})


def _make(root: Path) -> WeekData:
    db_file = root / "records.sqlite"
    store = RecordStore(f"sqlite:///{db_file}")
    try:
        keep = _Keeping(store)
        defects = {str(s): "noisy" for s in NOISY_SLOTS} | {str(BIAS_SLOT): "gyro-bias"}
        (root / "plate").mkdir()
        asyncio.run(run_sim_plate(root / "plate", units=UNITS, speed=10, seed=11, defects=defects, writer=keep,
                                  ideal_fixture=True))
        originals = sorted(keep.records, key=lambda r: r.slot)
        start = originals[0].started_at - timedelta(hours=HOURS)
        n, pick = 0, random.Random(11)  # the plate's units in a random order, as a line's mix would come
        for h in range(HOURS):
            for k in range(PER_HOUR):
                rec = pick.choice(originals)
                n += 1
                store.write_run(_copy(rec, f"NTW{n:07d}", start + timedelta(hours=h, minutes=k * 12)))
    finally:
        store.close()
    return WeekData(root, db_file, originals, n)


_MADE: list[WeekData] = []


def _as_planned(data: WeekData) -> dict[int, tuple]:
    """{slot: (outcome, failure code)} of the plate, or {} when it is what the tests expect of it."""
    outcomes = {r.slot: (r.outcome, r.failure_code) for r in data.originals}
    planned = {s: ("FAIL", "noise.accel") for s in NOISY_SLOTS} | {BIAS_SLOT: ("FAIL", "gyro.bias.x")}
    planned |= {s: ("PASS", None) for s in range(1, UNITS + 1) if s not in planned}
    return {} if outcomes == planned else outcomes


@pytest.fixture(scope="session")
def week_data(tmp_path_factory) -> WeekData:
    if not _MADE:
        # A machine loaded by other test runs sometimes disturbs a simulated link (LINK_ERRORS before the
        # defect's own code), as in records_data: made again, at most twice, and then must be as planned.
        for _ in range(3):
            data = _make(tmp_path_factory.mktemp("week-data"))
            if not _as_planned(data):
                break
        assert not _as_planned(data), _as_planned(data)
        _MADE.append(data)
    return _MADE[0]


@pytest.fixture
def week_dashboard(week_data, tmp_path):
    """(base URL, app, store) of a live dashboard over a private copy of the week's records."""
    import shutil

    copy = tmp_path / "records.sqlite"
    shutil.copyfile(week_data.db_file, copy)
    store = RecordStore(f"sqlite:///{copy}")
    try:
        with live_dashboard(store, recordings_roots=[week_data.root]) as (base, app):
            yield base, app, store
    finally:
        store.close()


def now() -> datetime:
    return datetime.now(UTC)
