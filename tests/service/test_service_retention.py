"""`station serve` applies the recordings' retention policy from station.toml at start and then periodically,
auditing each removal in its own records store and reporting the disk use to the dashboard."""

from __future__ import annotations

import json
import os
import time

import pytest
import sqlalchemy as sa

from db.schema import audit_events
from db.store import RecordStore
from station.service.config import load_config
from station.service.service import StationService
from tests.service.helpers import station_toml, wait_for

pytestmark = pytest.mark.timeout(120)
MB = 1_000_000


def _old_recording(runs_dir, i: int, age_s: float = 86400.0):
    p = runs_dir / f"20261101T0000{i:02d}Z_bay-1_{i:08x}.mcap"
    p.write_bytes(os.urandom(MB))
    t = time.time() - age_s + i  # older first
    os.utime(p, (t, t))
    return p


async def test_serve_applies_the_retention_policy_at_start_and_then_every_interval(tmp_path):
    data = tmp_path / "st-r"
    runs_dir = data / "runs"
    runs_dir.mkdir(parents=True)
    files = [_old_recording(runs_dir, i) for i in range(3)]
    path = tmp_path / "station.toml"
    # a hardware bay that never runs a plate here: the service starts without a simulator
    path.write_text(f'[station]\nname = "st-r"\ndata_dir = "{data}"\n'
                    f'recipe = "{station_toml(tmp_path, "x", {}).parent / "nt-ars-fast.toml"}"\n'
                    "[retention]\nmax_total_mb = 1.5\ninterval_s = 1\n"
                    '[[bay]]\nname = "bay-1"\ngimbal = "tcp://127.0.0.1:9"\nunits = ["/dev/null"]\n'
                    "fixture_check = false\n")
    svc = await StationService(load_config(path)).start()
    try:
        # at start: the two oldest go, the newest stays under the cap
        assert [p.exists() for p in files] == [False, False, True]
        late = _old_recording(runs_dir, 9, age_s=3600.0)  # another, newer than the kept one
        await wait_for(lambda: not files[2].exists(), 30, "the next application: the oldest again")
        assert late.exists()
        use = svc.report()["recordings"]
        assert use["max_total_mb"] == 1.5 and use["max_age_days"] is None and use["files"] <= 1
    finally:
        await svc.shutdown(grace_s=0)
    store = RecordStore(f"sqlite:///{data / 'records.sqlite'}")
    try:
        with store.engine.connect() as conn:
            rows = conn.execute(sa.select(audit_events.c.actor, audit_events.c.target_id, audit_events.c.before)
                                .where(audit_events.c.action == "recording.removed")
                                .order_by(audit_events.c.seq)).all()
        assert [r.target_id for r in rows] == [p.name for p in files]
        assert {r.actor for r in rows} == {"st-r:retention"}
        assert all(json.loads(r.before)["reason"] == "size" for r in rows)
        assert store.verify().ok
    finally:
        store.close()
    assert len((runs_dir / "removed.jsonl").read_text().splitlines()) == 3
