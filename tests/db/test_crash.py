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
BATCH = 20


def _one_crash(zygote: subprocess.Popen, first: int, rng: random.Random) -> list[uuid.UUID]:
    """Fork a fresh writer, let it acknowledge a random number of runs, SIGKILL it at a random moment."""
    zygote.stdin.write(f"{first} {BATCH}\n")
    zygote.stdin.flush()
    head = zygote.stdout.readline().split()
    assert head[0] == "pid", head
    pid = int(head[1])
    acked: list[uuid.UUID] = []
    target = rng.randint(0, BATCH - 1)
    killed = False
    while True:
        if len(acked) >= target and not killed:
            time.sleep(rng.uniform(0, 0.004))  # land inside a transaction, a commit or an fsync, at random
            os.kill(pid, signal.SIGKILL)
            killed = True
        line = zygote.stdout.readline().strip()
        if line.startswith("exit") or not line:
            return acked
        acked.append(uuid.UUID(line))  # printed after the commit returned: acknowledged, even if read late


def test_sigkill_at_random_points_loses_no_acknowledged_run(empty_db_url):
    db_url = empty_db_url  # from empty: the first writers may be killed while migrating
    seed = random.randrange(1 << 30)
    rng = random.Random(seed)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    zygote = subprocess.Popen(
        [sys.executable, "-m", "tests.db.crash_writer", "--zygote", db_url],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        env=env,
    )
    acked: list[uuid.UUID] = []
    try:
        for k in range(20):
            acked += _one_crash(zygote, k * BATCH, rng)
    finally:
        zygote.stdin.close()
        zygote.wait(timeout=30)
    store = RecordStore(db_url)
    try:
        with store.engine.connect() as conn:
            present = set(conn.execute(sa.select(runs.c.run_id)).scalars())
        missing = [a for a in acked if a not in present]
        assert not missing, f"seed {seed}: {len(missing)} acknowledged run(s) lost"
        res = store.verify()
        assert res.ok, f"seed {seed}: {res.problem}"
        assert res.runs == len(present) >= len(acked) > 0
        if store.dialect == "sqlite":
            con = sqlite3.connect(store.url.database)
            try:
                assert con.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
            finally:
                con.close()
    finally:
        store.close()
