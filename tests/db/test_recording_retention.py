"""Recordings retention (station/recording/retention.py) with real files and the real records store, SQLite and
PostgreSQL: the oldest go first, by age and by total size; records stay; each removal is audited with the file's
name, size and SHA-256 in the hash chain, and logged beside the recordings for the dashboard."""

from __future__ import annotations

import hashlib
import json
import os
import time

import sqlalchemy as sa

from db.schema import audit_events, runs
from station.recording.retention import (
    ACTION,
    BUSY_S,
    REMOVED_LOG,
    RetentionPolicy,
    apply_retention,
    disk_use,
    removed_entry,
)
from tests.db.helpers import make_record

MB = 1_000_000
NOW = time.time()


def _files(tmp_path, ages_days: list[float], size: int = MB) -> list:
    """Recordings of `size` bytes (distinct content each), modified `ages_days` ago."""
    runs_dir = tmp_path / "runs"
    runs_dir.mkdir()
    out = []
    for i, age in enumerate(ages_days):
        p = runs_dir / f"20261201T0000{i:02d}_bay-A_{i:08x}.mcap"
        p.write_bytes(os.urandom(size))
        t = NOW - age * 86400
        os.utime(p, (t, t))
        out.append(p)
    return out


def _removals(store) -> list[dict]:
    with store.engine.connect() as conn:
        rows = conn.execute(sa.select(audit_events).where(audit_events.c.action == ACTION)
                            .order_by(audit_events.c.seq)).mappings().all()
    return [dict(r) for r in rows]


def test_retention_removes_by_age_oldest_first_and_audits_each(store, tmp_path):
    files = _files(tmp_path, [40, 31, 10, 1])
    digests = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in files}
    for i, p in enumerate(files):  # the runs that point at them stay
        store.write_run(make_record(serial=f"NTA00000{i}", mcap_path=str(p)))
    done = apply_retention(tmp_path / "runs", RetentionPolicy(max_age_days=30), store, "st-1:retention", now=NOW)
    assert [d["file"] for d in done] == [files[0].name, files[1].name]
    assert [p.exists() for p in files] == [False, False, True, True]
    events = _removals(store)
    assert [e["target_id"] for e in events] == [files[0].name, files[1].name]
    for e in events:
        before = json.loads(e["before"])
        assert e["actor"] == "st-1:retention" and e["target_table"] == "recordings"
        assert before["size"] == MB and before["sha256"] == digests[e["target_id"]] and before["reason"] == "age"
    with store.engine.connect() as conn:
        assert conn.execute(sa.select(sa.func.count()).select_from(runs)).scalar_one() == 4  # records stay
    assert store.verify().ok  # the removals joined the hash chain
    logged = removed_entry(files[0])
    assert logged["sha256"] == digests[files[0].name] and logged["audit_event_id"] == str(events[0]["event_id"])
    assert removed_entry(files[2]) is None
    # applied again: nothing more is due
    assert apply_retention(tmp_path / "runs", RetentionPolicy(max_age_days=30), store, "x", now=NOW) == []


def test_retention_by_total_size_removes_the_oldest_until_under_the_cap(store, tmp_path):
    files = _files(tmp_path, [5, 4, 3, 2, 1])  # 5 MB
    assert disk_use(tmp_path / "runs")["bytes"] == 5 * MB
    done = apply_retention(tmp_path / "runs", RetentionPolicy(max_total_mb=2.5), store, "st-1:retention", now=NOW)
    assert [d["file"] for d in done] == [p.name for p in files[:3]] and {d["reason"] for d in done} == {"size"}
    use = disk_use(tmp_path / "runs", RetentionPolicy(max_total_mb=2.5))
    assert use["bytes"] == 2 * MB and use["files"] == 2 and use["max_total_mb"] == 2.5
    assert len(_removals(store)) == 3
    assert len((tmp_path / "runs" / REMOVED_LOG).read_text().splitlines()) == 3


def test_retention_keeps_a_running_plates_file_and_one_being_written(store, tmp_path):
    old, running, fresh = _files(tmp_path, [100, 100, BUSY_S / 2 / 86400])
    keep = {running.stem.rsplit("_", 1)[1]}  # the in-flight journal's run uid prefix
    done = apply_retention(tmp_path / "runs", RetentionPolicy(max_age_days=1e-9, max_total_mb=0.001), store, "st",
                           keep=keep, now=NOW)
    assert [d["file"] for d in done] == [old.name]
    assert running.exists() and fresh.exists()


def test_a_removal_that_cannot_be_audited_is_not_made(store, tmp_path):
    (old,) = _files(tmp_path, [100])

    class Broken:
        def record_event(self, *a, **k):
            raise RuntimeError("the records store is read-only")

    assert apply_retention(tmp_path / "runs", RetentionPolicy(max_age_days=1), Broken(), "st", now=NOW) == []
    assert old.exists() and not (tmp_path / "runs" / REMOVED_LOG).exists()
