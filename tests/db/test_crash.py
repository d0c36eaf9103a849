"""A writer killed with SIGKILL at 20 random points never loses an acknowledged run, nor breaks the store."""

from __future__ import annotations

import os
import random
import signal
import sqlite3
import subprocess
import sys
import time
import uuid
from pathlib import Path

import sqlalchemy as sa

from db.schema import runs
from db.store import RecordStore

ROOT = Path(__file__).resolve().parents[2]
BATCH = 40


def _one_crash(url: str, first: int, rng: random.Random) -> list[uuid.UUID]:
    """Start a writer, let it acknowledge a random number of runs, kill it at a random moment after that."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.db.crash_writer", url, str(first), str(BATCH)],
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        env=env,
    )
    acked: list[uuid.UUID] = []
    target = rng.randint(0, BATCH - 1)
    try:
        while len(acked) < target:
            line = proc.stdout.readline()
            if not line:
                break
            acked.append(uuid.UUID(line.strip()))
        time.sleep(rng.uniform(0, 0.004))  # land inside a transaction, a commit or an fsync, at random
        proc.send_signal(signal.SIGKILL)
        rest, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    # Anything printed before the kill was acknowledged too, even if we had not read it yet.
    acked += [uuid.UUID(x) for x in rest.split() if len(x) == 36]
    return acked


def test_sigkill_at_random_points_loses_no_acknowledged_run(db_url):
    seed = random.randrange(1 << 30)
    rng = random.Random(seed)
    acked: list[uuid.UUID] = []
    for k in range(20):
        acked += _one_crash(db_url, k * BATCH, rng)
    store = RecordStore(db_url)
    try:
        with store.engine.connect() as conn:
            present = set(conn.execute(sa.select(runs.c.run_id)).scalars())
        missing = [a for a in acked if a not in present]
        assert not missing, f"seed {seed}: {len(missing)} acknowledged run(s) lost"
        res = store.verify()
        assert res.ok, f"seed {seed}: {res.problem}"
        assert res.runs == len(present) >= len(acked)
        if store.dialect == "sqlite":
            con = sqlite3.connect(store.url.database)
            try:
                assert con.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
            finally:
                con.close()
    finally:
        store.close()
