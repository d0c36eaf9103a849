"""Preflight: a slot whose port is in use or cannot be opened, or whose unit is not the one scanned, is
recorded ERROR with its reason before anything moves; the plate ends at once when no slot is left, or is
refused as a whole when the recipe says so. Ports are exclusive: `station unit` cannot take a running
plate's port. And `station analyze` says so when a recording is truncated or its run ended early."""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import serial
from pyModbusTCP.client import ModbusClient

from db.store import RecordStore
from fixtures.bay import BaySettings, SimBay
from station.cli.analyze import analyze_command
from station.devices.port_lock import PortLock
from station.engine.runner import StationInfo
from station.fixture_use import FixtureUse
from station.recipes.compiler import compile_recipe
from station.recording.reader import read_run
from station.results import Outcome
from station.runs import BayEndpoints, run_plate
from tests.station.plate import STANDARD, at_step, ideal_model_file, run_sim_plate

BIN = Path(sys.executable).parent
STATUS_ENABLED = 1 << 1  # docs/gimbal-registers.md


def outcomes(result):
    return [(s.outcome, s.failure_code) for s in result.report.slots]


def nothing_moved(bay) -> None:
    """No move was ever accepted by either drive, and neither was enabled (the run's first act before a move)."""
    for axis in (bay.gimbal.outer, bay.gimbal.inner):
        assert axis.motion_end == axis.move_start and axis.position() == 0.0
        assert not axis.snapshot().status & STATUS_ENABLED


def steps_run(path) -> list:
    return read_run(path).events("steps")


async def _plate(tmp_path, bay, ports, serials, speed=10, recipe=STANDARD, writer=None):
    plan, _ = compile_recipe(recipe)
    ep = bay.endpoints()
    return await run_plate(plan, BayEndpoints(f"tcp://127.0.0.1:{ep['modbus']['port']}", ports, serials),
                           StationInfo(operator="pytest"), tmp_path, writer, time_scale=speed,
                           fixture=FixtureUse())  # about preflight, not the fixture: the bays are ideal


@pytest.mark.parametrize("how", ["missing", "locked", "flocked"])
async def test_a_port_that_cannot_be_had_ends_the_plate_before_anything_moves(tmp_path, how):
    async with SimBay(BaySettings(units=1, speed=10, modbus_port=0, ideal_fixture=True)) as bay:
        port, serial_no = bay.units[0].port.path, bay.units[0].serial
        held = None
        if how == "missing":
            port = str(tmp_path / "ttyUSB9")
        elif how == "locked":  # another station process has it
            held = PortLock(port)
            held.acquire()
        else:  # another program opened the device exclusively (its flock)
            held = serial.Serial(port, exclusive=True)
        t0 = time.monotonic()
        try:
            result = await _plate(tmp_path, bay, [port], [serial_no])
        finally:
            if held is not None:
                (held.release if how == "locked" else held.close)()
        wall = time.monotonic() - t0
        nothing_moved(bay)
    code = "PORT_UNAVAILABLE" if how == "missing" else "PORT_IN_USE"
    assert outcomes(result) == [(Outcome.ERROR, code)], result.report.slots[0].failure_message
    assert result.report.exit_status == "error" and "NO_UNITS" in result.report.reason
    assert ("in use" in result.report.slots[0].failure_message) == (how != "missing")
    assert wall < 10 and steps_run(result.mcap_path) == []


async def test_a_mismatched_slot_is_recorded_and_the_others_go_on(tmp_path, capsys):
    store = RecordStore(f"sqlite:///{tmp_path}/records.sqlite")
    async with SimBay(BaySettings(units=2, speed=10, seed=2, modbus_port=0, ideal_fixture=True)) as bay:
        ports = [u.port.path for u in bay.units]
        good, other = bay.units[0].serial, bay.units[1].serial
        result = await _plate(tmp_path, bay, ports, [good, "NTA7777777"], writer=store)
    assert outcomes(result) == [(Outcome.PASS, None), (Outcome.ERROR, "SERIAL_MISMATCH")]
    msg = result.report.slots[1].failure_message
    assert "NTA7777777" in msg and other in msg
    stored = {r["serial"]: r for r in (store.unit_status(s).model_dump() for s in (good, other))}
    assert stored[other]["attempts"] == 1 and stored[good]["attempts"] == 1
    store.close()
    # the recording is whole and analyze names the failed slot
    run = read_run(result.mcap_path)
    assert not run.truncated and run.stop["results"][other]["failure_code"] == "SERIAL_MISMATCH"
    assert analyze_command(result.mcap_path, json_out=True) == 0
    units = {u["serial"]: u for u in json.loads(capsys.readouterr().out)["units"]}
    assert units[good]["outcome"] == "PASS" and units[good]["reproduce"]["ok"]
    assert units[other]["recorded_outcome"] == "ERROR" and units[other]["failure_code"] == "SERIAL_MISMATCH"
    assert analyze_command(result.mcap_path) == 0
    assert "SERIAL_MISMATCH" in capsys.readouterr().out


async def test_the_refuse_option_ends_the_whole_plate_before_anything_moves_or_changes(tmp_path):
    recipe = tmp_path / "refuse.toml"
    recipe.write_text(STANDARD.read_text() + '\n[plate]\non_preflight_failure = "refuse"\n')
    async with SimBay(BaySettings(units=2, speed=10, modbus_port=0, ideal_fixture=True)) as bay:
        ports = [u.port.path for u in bay.units]
        result = await _plate(tmp_path, bay, ports, [bay.units[0].serial, "NTA7777777"], recipe=recipe)
        nothing_moved(bay)
    assert outcomes(result) == [(Outcome.ERROR, "PREFLIGHT_REFUSED"), (Outcome.ERROR, "SERIAL_MISMATCH")]
    run = read_run(result.mcap_path)
    sent = {f for f, d in zip(run.topics["io"]["frame"], run.topics["io"]["direction"], strict=True) if d == "tx"}
    assert sent == {"IDENTIFY"}  # the good unit was asked who it is, and nothing else: not rebooted, no stream
    assert run.events("steps") == [] and run.stop["exit_status"] == "error"


def _start_sim(tmp_path, units: int = 1, speed: float = 10):
    proc = subprocess.Popen([str(BIN / "station-sim"), "--units", str(units), "--speed", str(speed),
                             "--modbus-port", "0", "--seed", "3", "--ideal-fixture"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE,
                            text=True)
    line = proc.stdout.readline()
    if not line:
        proc.kill()
        raise AssertionError(f"station-sim did not start: {proc.stderr.read()}")
    return proc, json.loads(line)


def _stop(proc) -> None:
    proc.terminate()
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _registers(ep) -> dict[int, list[int]]:
    out = {}
    for unit_id in (ep["modbus"]["outer_unit_id"], ep["modbus"]["inner_unit_id"]):
        c = ModbusClient(host="127.0.0.1", port=ep["modbus"]["port"], unit_id=unit_id, timeout=2.0, auto_open=True)
        out[unit_id] = c.read_holding_registers(0, 24)
        c.close()
    return out


def _env(tmp_path) -> dict:
    env = {**os.environ, "STATION_LOCK_DIR": str(tmp_path / "locks")}
    env.pop("STATION_DB", None)
    return env


def test_a_mismatched_serial_on_a_separate_simulator_moves_nothing(tmp_path):
    sim, ep = _start_sim(tmp_path)
    try:
        before = _registers(ep)
        unit = ep["units"][0]
        t0 = time.monotonic()
        proc = subprocess.run([str(BIN / "station"), "run", "--recipe", str(STANDARD), "--gimbal",
                               f"tcp://127.0.0.1:{ep['modbus']['port']}", "--unit", unit["port"], "--serial",
                               "NTA7777777", "--speed", "10", "--json", "--data-dir", str(tmp_path),
                               "--fixture-model", ideal_model_file()],
                              capture_output=True, text=True, timeout=120, env=_env(tmp_path))
        wall = time.monotonic() - t0
        after = _registers(ep)
    finally:
        _stop(sim)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr
    res = json.loads(proc.stdout)
    assert [(u["outcome"], u["failure_code"]) for u in res["units"]] == [("ERROR", "SERIAL_MISMATCH")]
    assert "NO_UNITS" in res["reason"] and wall < 60  # the standard recipe's motion alone is 3.5 s at speed 10
    for uid, regs in after.items():
        assert regs[:16] == before[uid][:16]  # target, velocity, accel, decel, operation: never written
        assert not regs[16] & STATUS_ENABLED and regs[18:22] == [0, 0, 0, 0]  # not enabled; at 0, commanded 0
    shown = subprocess.run([str(BIN / "station"), "records", "--data-dir", str(tmp_path), "show", unit["serial"],
                            "--json"], capture_output=True, text=True, timeout=120)
    assert [r["failure_code"] for r in json.loads(shown.stdout)["runs"]] == ["SERIAL_MISMATCH"], shown.stderr
    an = subprocess.run([str(BIN / "station"), "analyze", res["mcap"]], capture_output=True, text=True, timeout=120)
    assert an.returncode == 3 and "Traceback" not in an.stdout + an.stderr
    assert "SERIAL_MISMATCH" in an.stdout and "no unit recorded" not in an.stdout


def test_station_unit_cannot_take_the_port_of_a_running_plate(tmp_path, monkeypatch):
    sim, ep = _start_sim(tmp_path, speed=5)
    env = _env(tmp_path)
    monkeypatch.setenv("STATION_LOCK_DIR", env["STATION_LOCK_DIR"])  # this process reads the same lock files
    port = ep["units"][0]["port"]
    try:
        run = subprocess.Popen([str(BIN / "station"), "run", "--recipe", str(STANDARD), "--gimbal",
                                f"tcp://127.0.0.1:{ep['modbus']['port']}", "--unit", port, "--speed", "5",
                                "--json", "--data-dir", str(tmp_path), "--fixture-model", ideal_model_file()],
                               stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True, env=env)
        try:
            lock_file, deadline = PortLock(port).path, time.monotonic() + 60
            # until the run holds its port (read, never locked here: that could take it from the run)
            while not (lock_file.exists() and lock_file.read_text().strip() == str(run.pid)):
                assert time.monotonic() < deadline and run.poll() is None, "the run never took its port"
                time.sleep(0.05)
            info = subprocess.run([str(BIN / "station"), "unit", "info", "--port", port, "--speed", "5"],
                                  capture_output=True, text=True, timeout=60, env=env)
            out, err = run.communicate(timeout=240)
        finally:
            if run.poll() is None:
                run.kill()
                run.wait()
        assert info.returncode == 1 and "in use" in info.stderr and f"pid {run.pid}" in info.stderr, info.stderr
        assert "Traceback" not in info.stderr and len(info.stderr.strip().splitlines()) == 1
        (unit,) = json.loads(out)["units"]
        # a second reader on the line would split its bytes: broken frames, then LINK_LOST. (A loaded machine
        # may still lose a few samples to a starved reader, so link.sample_loss is not the evidence here.)
        assert unit["outcome"] != "ERROR", (unit["failure_code"], unit["failure_message"], err)
        link = {m["name"]: m["value"] for m in unit["measurements"] if m["name"].startswith("link.")}
        assert link["link.frame_error_rate"] == 0.0, link
        assert unit["outcome"] == "PASS" or unit["failure_code"] == "link.sample_loss", unit["failure_message"]
        after = subprocess.run([str(BIN / "station"), "unit", "info", "--port", port, "--speed", "5"],
                               capture_output=True, text=True, timeout=60, env=env)
        assert after.returncode == 0, after.stderr  # the run let go of it
    finally:
        _stop(sim)


async def test_analyze_says_aborted_and_truncated_and_exits_non_zero(tmp_path, capsys):
    holder = {}

    def abort_obs(bay):
        return at_step(12, lambda: holder["engine"].abort("operator pressed abort"))
    abort_obs.wants_bay = True

    import station.runs as runs

    orig = runs.Engine

    class Spy(orig):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            holder["engine"] = self

    runs.Engine = Spy
    try:
        result, _ = await run_sim_plate(tmp_path, units=1, speed=10, observers=[abort_obs], ideal_fixture=True)
    finally:
        runs.Engine = orig
    assert outcomes(result) == [(Outcome.ABORTED, "ABORTED")]
    assert analyze_command(result.mcap_path, json_out=True) == 3
    doc = json.loads(capsys.readouterr().out)
    assert doc["ended_early"].startswith("aborted") and doc["exit_status"] == "abort"
    assert [(u["outcome"], u["recorded_outcome"]) for u in doc["units"]] == [("INCOMPLETE", "ABORTED")]
    assert analyze_command(result.mcap_path) == 3
    text = capsys.readouterr().out
    assert "aborted" in text and "INCOMPLETE (recorded: ABORTED)" in text and "PASS (recorded" not in text
    # the same recording cut in half, as a crash leaves it
    cut = tmp_path / "cut.mcap"
    data = result.mcap_path.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    assert analyze_command(cut, json_out=True) == 3
    doc = json.loads(capsys.readouterr().out)
    assert doc["truncated"] and doc["ended_early"].startswith("truncated")
    assert all(u["outcome"] == "INCOMPLETE" for u in doc["units"])
    assert analyze_command(cut) == 3
    text = capsys.readouterr().out
    assert "truncated" in text and "INCOMPLETE (recorded" in text and "FAIL (recorded" not in text


async def test_runs_on_separate_ports_do_not_lock_each_other(tmp_path):
    """The lock is per port: two drivers in one process on two ports open side by side."""
    from station.devices.unit import UnitDriver, UnitPortInUse

    async with SimBay(BaySettings(units=2, speed=5, modbus_port=0, ideal_fixture=True)) as bay:
        a, b = (UnitDriver(u.port.path, time_scale=5) for u in bay.units)
        async with a, b:
            assert (await a.identify()).serial != (await b.identify()).serial
            with pytest.raises(UnitPortInUse):
                await UnitDriver(bay.units[0].port.path).open()
        again = UnitDriver(bay.units[0].port.path, time_scale=5)  # closed: free again
        async with again:
            assert (await again.identify()).serial == bay.units[0].serial
    await asyncio.sleep(0)
