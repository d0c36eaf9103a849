"""The `station` command as a user runs it: a subprocess, its exit code and its JSON."""

import asyncio
import json
import sys
from pathlib import Path

from fixtures.bay import BaySettings, SimBay
from tests.station.plate import STANDARD

STATION = str(Path(sys.executable).with_name("station"))


async def station(*args: str, timeout: float = 240) -> tuple[int, str, str]:
    proc = await asyncio.create_subprocess_exec(STATION, *args, stdout=asyncio.subprocess.PIPE,
                                                stderr=asyncio.subprocess.PIPE)
    try:
        out, err = await asyncio.wait_for(proc.communicate(), timeout)
    except TimeoutError:
        proc.kill()
        await proc.wait()
        raise
    return proc.returncode, out.decode(), err.decode()


async def test_run_sim_json_passes_and_a_defect_fails(tmp_path):
    rc, out, err = await station("run", "--recipe", str(STANDARD), "--sim", "2", "--speed", "20", "--seed", "4",
                                 "--defect", "2=gyro-scale", "--json", "--data-dir", str(tmp_path))
    assert rc == 1, err
    res = json.loads(out)
    (good, bad) = res["units"]
    assert good["outcome"] == "PASS" and bad["outcome"] == "FAIL" and bad["failure_code"] == "gyro.scale.x"
    assert Path(res["mcap"]).exists() and res["cycle_time_s"] > 60
    assert len(res["stored"]) == 2
    rc, out, _ = await station("records", "--data-dir", str(tmp_path), "show", good["serial"], "--json")
    assert rc == 0 and good["serial"] in out
    rc, out, _ = await station("records", "--data-dir", str(tmp_path), "verify")
    assert rc == 0
    rc, out, _ = await station("analyze", res["mcap"], "--json")
    assert rc == 0, out
    # the default fixture is realistic (sim-4, drawn from --seed 4) and had no model: characterised first, stored
    assert "fixture sim-4 has no model" in err and "characterised in" in err and "stored as v1" in err
    assert good["notes"][0] == "fixture model v1 from records store (sim-4)"
    rc, out, _ = await station("fixture", "show", "--fixture-id", "sim-4", "--data-dir", str(tmp_path), "--json")
    assert rc == 0, out
    # the next run on the same fixture takes the stored model; it does not characterise again
    rc, out, err = await station("run", "--recipe", str(STANDARD), "--sim", "1", "--speed", "20", "--seed", "4",
                                 "--json", "--data-dir", str(tmp_path))
    assert rc == 0, err
    assert "characteris" not in err and json.loads(out)["units"][0]["notes"][0].startswith("fixture model v1 ")


async def test_a_hardware_bay_with_no_fixture_model_is_refused_before_anything_moves(tmp_path):
    # nothing listens on the gimbal's port: the refusal comes before any connection is tried
    rc, _, err = await station("run", "--recipe", str(STANDARD), "--gimbal", "tcp://127.0.0.1:9", "--unit",
                               "/dev/null", "--fixture-id", "FX-7", "--data-dir", str(tmp_path), timeout=60)
    assert rc == 2, err
    line = err.strip().splitlines()[-1]
    assert "fixture FX-7 has no fixture model" in line and "station fixture characterise" in line, err


async def test_the_ideal_fixture_needs_no_model(tmp_path):
    rc, out, err = await station("run", "--recipe", str(STANDARD), "--sim", "1", "--speed", "20", "--ideal-fixture",
                                 "--json", "--data-dir", str(tmp_path))
    assert rc == 0, err
    assert "characteris" not in err
    assert json.loads(out)["units"][0]["notes"][0].startswith("no fixture model: calibrated in the case frame")


async def test_recipe_check_and_a_broken_recipe(tmp_path):
    rc, out, _ = await station("recipe", "check", str(STANDARD))
    assert rc == 0 and "lower bound" in out
    bad = tmp_path / "bad.toml"
    bad.write_text(STANDARD.read_text().replace('turn_velocity = 120.0', 'turn_velocity = 400.0'))
    rc, out, err = await station("run", "--recipe", str(bad), "--sim", "1")
    assert rc == 2 and "bad.toml" in err and "turn_velocity" in err


async def test_a_malformed_scanned_serial_is_refused_before_anything_moves(tmp_path):
    rc, _, err = await station("run", "--recipe", str(STANDARD), "--sim", "1", "--serial", "bad serial!",
                               "--data-dir", str(tmp_path))
    assert rc == 2 and "bad serial!" in err and "pattern" in err


async def test_bad_arguments_are_refused_clearly(tmp_path):
    rc, _, err = await station("run", "--recipe", str(STANDARD), "--sim", "1", "--defect", "1=exploding")
    assert rc == 2 and "exploding" in err
    rc, _, err = await station("run", "--recipe", str(STANDARD), "--sim", "9")
    assert rc == 2 and "1 to 8" in err


async def test_unit_bench_commands_on_a_simulated_unit():
    async with SimBay(BaySettings(units=1, speed=5)) as bay:
        port = bay.units[0].port.path
        rc, out, err = await station("unit", "info", "--port", port, "--speed", "5", timeout=60)
        assert rc == 0, err
        assert json.loads(out)["serial"] == bay.units[0].serial
        rc, out, _ = await station("unit", "stream", "--port", port, "--speed", "5", "--seconds", "2", "--json")
        assert rc == 0 and json.loads(out[out.index("{"):])["samples"] > 50
        rc, out, _ = await station("unit", "cal-get", "--port", port, "--speed", "5")
        assert rc == 0 and "gyro_bias" in out
        rc, out, _ = await station("unit", "info", "--port", "/dev/nonexistent-tty")
        assert rc == 1


def test_a_reader_that_goes_away_ends_the_command_quietly():
    """`station recipe check --json … | head -0`: the reader closes first; no traceback, the shell's SIGPIPE code."""
    import subprocess

    p = subprocess.Popen([STATION, "recipe", "check", str(STANDARD), "--json"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE)
    p.stdout.close()
    err = p.stderr.read().decode()
    assert p.wait(timeout=60) == 141, err
    assert "Traceback" not in err and "Exception ignored" not in err, err


def test_the_command_in_process_leaves_sigpipe_alone(capsys):
    """The station serves HTTP and Modbus TCP in its process: SIGPIPE's default would let a peer that hangs up
    kill it, and it once killed the test run that called `main()` in-process."""
    import signal

    from station.cli import main

    before = signal.getsignal(signal.SIGPIPE)
    assert main(["recipe", "check", str(STANDARD)]) == 0
    assert signal.getsignal(signal.SIGPIPE) == before
    assert capsys.readouterr().out


def test_a_named_command_builds_only_its_own_parser():
    """`station records ...` and `station users ...` import sqlalchemy and fastapi to build their parsers; a
    command that needs neither must not pay for them (tests start commands by the hundred). `station --help`
    and an unknown command still see every command."""
    import subprocess

    probe = ("import json, sys; from station.cli import build_parser; p = build_parser(sys.argv[1:]); "
             "heavy = ('fastapi', 'sqlalchemy', 'db.store', 'web.app'); "
             "print(json.dumps([sorted(m for m in heavy if m in sys.modules), "
             "sorted(p._subparsers._group_actions[0].choices)]))")

    def probe_for(*argv):
        out = subprocess.run([sys.executable, "-c", probe, *argv], capture_output=True, text=True, check=True)
        return json.loads(out.stdout)

    core = ["analyze", "recipe", "run", "unit"]
    for command in ("run", "gimbal", "fixture", "serve", "demo", "web"):
        heavy, names = probe_for(command, "--help")
        assert heavy == [], (command, heavy)
        assert names == sorted({*core, command}), (command, names)
    heavy, names = probe_for("records", "verify")
    assert "sqlalchemy" in heavy and names == sorted([*core, "records"])
    everything = sorted([*core, "gimbal", "fixture", "records", "serve", "demo", "web", "users"])
    assert probe_for()[1] == everything
    assert probe_for("no-such-command")[1] == everything
