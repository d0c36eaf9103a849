"""No exit loses the attempt: `station run` killed with SIGKILL, or stopped with two Ctrl-Cs, against a separate
`station-sim` process (so its units outlive the station), with the units' state read from the units."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import sqlalchemy as sa

from db.schema import runs
from db.store import RecordStore
from station.devices.unit import UnitDriver, UnitError
from station.protocol.messages import StatusFlag
from station.service.journal import Journal, JournalBusy
from tests.service.helpers import station_toml
from tests.station.faultkit import Sim, group, kill_group, wait_for
from tests.station.plate import STANDARD

pytestmark = pytest.mark.timeout(240)
BIN = Path(sys.executable).parent
SPEED = "10"


@pytest.fixture
def sim():
    s = Sim(2, SPEED, transport="pty")
    yield s
    s.stop()


def station_run(data: Path, *args: str, speed: str = SPEED) -> subprocess.Popen:
    err = open(data.parent / f"{data.name}.stderr", "wb")  # noqa: SIM115 - the child's stderr, read after
    out = open(data.parent / f"{data.name}.stdout", "wb")  # noqa: SIM115
    p = subprocess.Popen([str(BIN / "station"), "run", "--recipe", str(STANDARD), "--speed", speed,
                          "--data-dir", str(data), *args], stdout=out, stderr=err, start_new_session=True)
    err.close()
    out.close()
    return p


def journal_entry(data: Path) -> dict | None:
    try:
        return json.loads((data / "inflight" / "bay-1.inflight.json").read_text())
    except (OSError, ValueError):
        return None


def calibrating(data: Path) -> bool:
    """The first step (a calibration) has begun: the journal names every unit it identified."""
    e = journal_entry(data)
    return bool(e and e.get("run_uid") and all(e.get("serials") or [None]))


def unit_flags(port: str) -> StatusFlag:
    async def ask() -> StatusFlag:
        drv = UnitDriver(port, timeout_s=1.0, retries=1)
        await drv.open()
        try:
            for _ in range(50):  # a unit left streaming has a backlog, with a dead process's answers in it
                try:
                    return StatusFlag((await drv.status()).flags)
                except UnitError:
                    await asyncio.sleep(0.1)
            raise AssertionError(f"{port} never answered STATUS")
        finally:
            await drv.close()

    return asyncio.run(ask())


def outcomes(data: Path) -> dict[str, tuple[str, str | None]]:
    store = RecordStore(f"sqlite:///{data / 'records.sqlite'}")
    try:
        with store.engine.connect() as conn:
            rows = conn.execute(sa.select(runs.c.serial, runs.c.outcome, runs.c.mcap_path)).all()
    finally:
        store.close()
    return {r.serial: (r.outcome, r.mcap_path) for r in rows}


def kill_mid_calibration(sim: Sim, data: Path) -> str:
    """`station run` SIGKILLed during its first calibration; asserts its children exit by themselves and
    that it left changed RAM, a journal and no record. Its run's uid."""
    p = station_run(data, *sim.args())
    try:
        wait_for(lambda: calibrating(data), 90, "the first calibration step", p)
        run_uid = journal_entry(data)["run_uid"]
        workers = wait_for(lambda: [c for c in group(p.pid) if "spawn_main" in c[1]], 60, "the analysis worker", p)
        time.sleep(2.0)  # well into the calibration: the units' RAM has changed
        os.kill(p.pid, signal.SIGKILL)  # the station only, as the OOM killer or a power cut would
        p.wait(10)
        # the worker (and the multiprocessing helper) notice the station's death by themselves
        wait_for(lambda: not group(p.pid), 30, f"the orphans of {workers} to exit")
    finally:
        kill_group(p)
    before = [unit_flags(port) for port in sim.ports]
    assert any(StatusFlag.RAM_DIRTY in f for f in before), before  # else this test proves nothing
    assert journal_entry(data) is not None and outcomes(data) == {}  # a partial recording and no record
    return run_uid


def test_a_killed_run_is_recorded_and_its_units_rebooted_at_the_next_start(sim, tmp_path):
    data = tmp_path / "data"
    run_uid = kill_mid_calibration(sim, data)
    # the next start: a serial it refuses ends it right after its recovery, so what the units show is recovery's
    again = station_run(data, *sim.args(), "--serial", "bad serial!")
    try:
        assert again.wait(90) == 2
    finally:
        kill_group(again)
    err = (tmp_path / "data.stderr").read_text()
    assert "Traceback" not in err, err
    assert err.count("rebooted to its stored calibration") == 2 and "2 unit(s) recorded INTERRUPTED" in err, err
    got = outcomes(data)
    assert {s: o for s, (o, _) in got.items()} == {s: "INTERRUPTED" for s in sim.serials}
    mcaps = {m for _, m in got.values()}
    assert len(mcaps) == 1 and run_uid[:8] in mcaps.pop()
    assert journal_entry(data) is None
    after = [unit_flags(port) for port in sim.ports]
    assert not any(f & (StatusFlag.RAM_DIRTY | StatusFlag.STREAMING) for f in after), after


@pytest.fixture
def slow_sim():
    """At speed 2 the cleanup after an abort (the units restored, the gimbal parked) takes seconds of wall time,
    so the second Ctrl-C lands inside it however loaded the host is; at speed 10 it could come too late."""
    s = Sim(2, "2", transport="pty")
    yield s
    s.stop()


def test_a_second_ctrl_c_hurries_but_records_every_unit_without_a_traceback(slow_sim, tmp_path):
    sim, data = slow_sim, tmp_path / "data"
    p = station_run(data, *sim.args(), "--json", speed="2")
    try:
        wait_for(lambda: calibrating(data), 90, "the first calibration step", p)
        time.sleep(0.5)
        os.killpg(p.pid, signal.SIGINT)  # a terminal's Ctrl-C reaches the whole group, the worker too
        wait_for(lambda: "aborting" in (tmp_path / "data.stderr").read_text() or None, 30, "the abort", p)
        os.killpg(p.pid, signal.SIGINT)
        rc = p.wait(60)
        wait_for(lambda: not group(p.pid) or None, 30, "the station's children to exit")
    finally:
        kill_group(p)
    err = (tmp_path / "data.stderr").read_text()
    assert rc == 1, err
    assert "Traceback" not in err and "hurrying" in err, err
    res = json.loads((tmp_path / "data.stdout").read_text())
    assert [u["outcome"] for u in res["units"]] == ["ABORTED", "ABORTED"], res["units"]
    assert {s: o for s, (o, _) in outcomes(data).items()} == {s: "ABORTED" for s in sim.serials}
    assert journal_entry(data) is None  # recorded and restored: nothing left for the next start
    after = [unit_flags(port) for port in sim.ports]
    assert not any(f & (StatusFlag.RAM_DIRTY | StatusFlag.STREAMING) for f in after), after


def test_station_serve_records_a_killed_station_run_and_reboots_its_units(sim, tmp_path):
    data = tmp_path / "st"
    run_uid = kill_mid_calibration(sim, data)
    # the same data directory under the service, with a hardware bay on the simulator and no work to do
    cfg = station_toml(tmp_path, "st", {}, extra="\n".join(
        ["[[bay]]", 'name = "bay-9"', f'gimbal = "{sim.gimbal}"', f"units = {json.dumps(sim.ports)}"]))
    log = open(tmp_path / "serve.log", "wb")  # noqa: SIM115 - the child's output, closed below
    p = subprocess.Popen([str(BIN / "station"), "serve", "--config", str(cfg)], stdout=log,
                         stderr=subprocess.STDOUT, start_new_session=True)
    try:
        got = wait_for(lambda: len(outcomes(data)) == 2 and outcomes(data), 90, "the INTERRUPTED records", p)
        p.send_signal(signal.SIGTERM)
        assert p.wait(60) == 0
    finally:
        kill_group(p)
        log.close()
    text = (tmp_path / "serve.log").read_text()
    assert "Traceback" not in text and text.count("rebooted to its stored calibration") == 2, text
    assert {s: o for s, (o, _) in got.items()} == {s: "INTERRUPTED" for s in sim.serials}
    assert all(run_uid[:8] in m for _, m in got.values())
    assert journal_entry(data) is None
    after = [unit_flags(port) for port in sim.ports]
    assert not any(f & (StatusFlag.RAM_DIRTY | StatusFlag.STREAMING) for f in after), after


HOLDER = """
import sys
from pathlib import Path
from station.service.journal import Journal
Journal(Path(sys.argv[1])).begin("bay-1", {"bay": "bay-1", "serials": ["NTA1"]})
print("begun", flush=True)
sys.stdin.read()  # hold the plate until the test kills us
"""


def test_a_live_runs_journal_is_left_alone_and_a_dead_ones_is_taken(tmp_path):
    live = subprocess.Popen([sys.executable, "-c", HOLDER, str(tmp_path)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, start_new_session=True)
    try:
        assert live.stdout.readline() == b"begun\n"
        other = Journal(tmp_path)
        assert other.leftovers() == []  # another process's plate in hand
        with pytest.raises(JournalBusy, match=f"pid {live.pid}"):
            other.begin("bay-1", {"bay": "bay-1", "serials": ["NTA2"]})
        os.kill(live.pid, signal.SIGKILL)
        live.wait(10)
        (entry,) = other.leftovers()
        assert entry["serials"] == ["NTA1"] and entry["pid"] == live.pid
        other.end("bay-1")
        assert Journal(tmp_path).leftovers() == []
    finally:
        kill_group(live)
        live.stdin.close()
        live.stdout.close()
