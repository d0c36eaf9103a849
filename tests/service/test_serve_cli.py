"""`station serve` as a process: SIGTERM lets the cycle in hand finish, a second SIGTERM aborts it safely."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
import sqlalchemy as sa

from db.schema import runs
from db.store import RecordStore
from tests.service.helpers import ROOT, station_toml

pytestmark = pytest.mark.timeout(300)


def serve(tmp_path, name: str):
    serials = [f"NTS{name[-1].upper()}00000{i}" for i in (1, 2)]
    (tmp_path / "q.csv").write_text("\n".join(serials) + "\n")
    cfg = station_toml(tmp_path, name, {"bay-1": 2}, true_models=True, extra=f'[queue]\nfile = "{tmp_path}/q.csv"')
    log = open(tmp_path / "serve.log", "wb")  # noqa: SIM115 - the child's output, closed below
    p = subprocess.Popen([sys.executable, "-m", "station.cli", "serve", "--config", str(cfg)], cwd=ROOT,
                         stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    journal = tmp_path / name / "inflight" / "bay-1.inflight.json"
    deadline = time.monotonic() + 60
    try:
        while not journal.exists():  # the plate has started
            assert p.poll() is None and time.monotonic() < deadline, (tmp_path / "serve.log").read_text()
            time.sleep(0.1)
        time.sleep(3.0)  # well into the cycle
    except BaseException:
        kill(p, log)  # never leave a station behind, whatever failed
        raise
    return p, log, serials


def kill(p: subprocess.Popen, log) -> None:
    if p.poll() is None:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
    log.close()


def outcomes(tmp_path, name) -> dict[str, str]:
    store = RecordStore(f"sqlite:///{tmp_path / name / 'records.sqlite'}")
    with store.engine.connect() as conn:
        rows = dict(conn.execute(sa.select(runs.c.serial, runs.c.outcome)).all())
    store.close()
    return rows


def test_sigterm_finishes_the_cycle_in_hand_then_exits(tmp_path):
    p, log, serials = serve(tmp_path, "st-t")
    try:
        p.send_signal(signal.SIGTERM)
        assert p.wait(120) == 0
    finally:
        kill(p, log)
    text = (tmp_path / "serve.log").read_text()
    assert "shutting down after the cycles in hand" in text
    got = outcomes(tmp_path, "st-t")
    assert sorted(got) == serials and set(got.values()) <= {"PASS", "FAIL"}, got  # finished, not aborted


def test_a_second_sigterm_aborts_the_cycle_cleanly(tmp_path):
    p, log, serials = serve(tmp_path, "st-u")
    try:
        p.send_signal(signal.SIGTERM)
        time.sleep(0.5)
        p.send_signal(signal.SIGTERM)
        assert p.wait(60) == 0
    finally:
        kill(p, log)
    got = outcomes(tmp_path, "st-u")
    assert got == {s: "ABORTED" for s in serials}, got
    assert not (tmp_path / "st-u" / "inflight" / "bay-1.inflight.json").exists()  # recorded, not interrupted
