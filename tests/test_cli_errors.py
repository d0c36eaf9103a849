"""Every command, given bad arguments, as a user runs it: a subprocess that exits non-zero with one or two
lines naming the problem, and never a traceback."""

from __future__ import annotations

import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from tests.station.plate import STANDARD

BIN = Path(sys.executable).parent
STATION, SIM = str(BIN / "station"), str(BIN / "station-sim")
PROGRESS = re.compile(r"\d+/\d+\s+\d+:\d\d:\d\d")  # a progress bar drawn before the error


def closed_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on (bound, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def make_files(tmp: Path) -> None:
    (tmp / "garbage.bin").write_bytes(b"\x00\x01 not a recording, not a recipe \xff" * 10)
    (tmp / "station.toml").write_text("[station\nname = 1\n")
    (tmp / "model.json").write_text('{"level_x_deg": 0.0, "mounts_deg": {"0": [0.0, 0.0, 0.0]}}')  # a fixture model


def cases(tmp: Path, refused: int, busy: int) -> list[tuple[list[str], str]]:
    """(argv, a fragment the error must contain). `busy` is a port something listens on."""
    garbage, bad_cfg = tmp / "garbage.bin", tmp / "station.toml"
    r, typo, gone = str(STANDARD), str(tmp / "no-such-dir"), str(tmp / "missing")
    tty = str(tmp / "no-such-tty")
    run = [STATION, "run", "--recipe", r]
    return [
        # run: recipe, gimbal URL and reachability, units, values
        ([STATION, "run", "--recipe", gone + ".toml", "--sim", "1"], "cannot read the file"),
        ([*run, "--gimbal", "http://10.0.0.5/", "--unit", tty], "gimbal URL must be"),
        ([*run, "--gimbal", f"tcp://127.0.0.1:{refused}", "--unit", tty], "station fixture characterise"),
        ([*run, "--gimbal", f"tcp://127.0.0.1:{refused}", "--unit", tty, "--fixture-model", str(tmp / "model.json")],
         "does not answer"),
        ([*run, "--gimbal", f"tcp://127.0.0.1:{refused}", "--unit", tty, "--fixture-model", str(garbage)],
         "--fixture-model"),
        ([*run, "--gimbal", "tcp://127.0.0.1:99999", "--unit", tty], "out of range"),
        ([*run, "--gimbal", f"rtu://{tmp}/no-such-rs485", "--unit", tty], "no such serial port"),
        ([*run, "--gimbal", f"tcp://127.0.0.1:{refused}"], "needs at least one --unit"),
        ([*run, "--sim", "1", "--speed", "abc"], "invalid float value"),
        ([*run, "--sim", "1", "--speed", "0.5"], "--speed must be >= 1"),
        ([*run, "--sim", "1", "--data-dir", "/proc/no-such-dir"], "/proc/no-such-dir"),
        ([*run, "--sim", "1", "--db", "garbage://x"], "records store"),
        ([*run], "one of the arguments --sim --gimbal is required"),
        # recipe check
        ([STATION, "recipe", "check", str(garbage)], "garbage.bin"),
        # unit bench commands
        ([STATION, "unit", "info", "--port", tty], "no-such-tty"),
        ([STATION, "unit", "info", "--port", f"socket://127.0.0.1:{refused}"], "Connection refused"),
        ([STATION, "unit", "cal-get", "--port", "/dev/null"], "/dev/null"),
        ([STATION, "unit", "info", "--port", tty, "--speed", "0"], "--speed must be > 0"),
        # analyze
        ([STATION, "analyze", gone + ".mcap"], "no such file"),
        ([STATION, "analyze", str(tmp)], "not a file"),
        ([STATION, "analyze", str(garbage)], "not a run recording"),
        # records: a mistyped directory is never a new empty store
        ([STATION, "records", "--data-dir", typo, "verify"], "no records store"),
        ([STATION, "records", "--data-dir", typo, "show", "NTA0010001"], "no records store"),
        ([STATION, "records", "--data-dir", typo, "forward-status"], "no records store"),
        ([STATION, "records", "--db", "garbage://x", "verify"], "cannot open the records store"),
        ([STATION, "records", "--db", f"postgresql://u:p@127.0.0.1:{refused}/x", "verify"], "cannot open"),
        ([STATION, "records", "--data-dir", typo, "--create", "verify", "--expect-head", "junk"], "SEQ:SHA256"),
        ([STATION, "records", "--data-dir", typo, "--create", "export", "--format", "csv", "--out",
          f"{gone}/x.csv"], "No such file or directory"),
        ([STATION, "records", "--data-dir", typo, "export", "--format", "csv", "--since", "yesterday"],
         "--since"),
        # serve, demo, web, users
        ([STATION, "serve", "--config", gone + ".toml"], "no such file"),
        ([STATION, "serve", "--config", str(bad_cfg)], "station.toml"),
        ([STATION, "demo", "--port", "-5"], "port"),
        ([STATION, "demo", "--speed", "0.5"], "--speed must be >= 1"),
        ([STATION, "web", "--db", "garbage://x"], "cannot open the records store"),
        ([STATION, "web", "--db", f"sqlite:///{tmp}/web.sqlite", "--tls-cert", f"{tmp}/c.pem"],
         "tls_cert and tls_key go together"),
        ([STATION, "users", "list", "--db", "garbage://x"], "garbage"),
        ([STATION, "no-such-command"], "invalid choice"),
        # the simulator
        ([SIM, "--units", "99"], "1 to 8"),
        ([SIM, "--modbus-port", "99999"], "--modbus-port"),
        ([SIM, "--modbus-port", str(busy)], "cannot start the bay"),
        ([SIM, "--defect", "1=exploding"], "exploding"),
    ]


IDS = [" ".join(Path(a).name for a in argv[:3]) + f"-{i}" for i, (argv, _) in enumerate(cases(Path("/t"), 1, 2))]


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A scratch directory with the bad files, a refused port and a busy one; the environment for the commands."""
    import os

    tmp = tmp_path_factory.mktemp("cli-errors")
    make_files(tmp)
    (tmp / "cwd").mkdir()  # so that a default ./var lands here, never in the checkout
    env = {**os.environ, "STATION_DATA_DIR": str(tmp / "data"), "STATION_LOCK_DIR": str(tmp / "locks")}
    for k in ("STATION_DB", "STATION_CENTRAL_DB"):
        env.pop(k, None)
    listener = socket.create_server(("127.0.0.1", 0))
    yield tmp, env, cases(tmp, closed_port(), listener.getsockname()[1])
    listener.close()


def _problem_lines(err: str) -> list[str]:
    """stderr without argparse's usage block and progress bars: what the user reads as the error."""
    lines = [ln for ln in err.splitlines() if ln.strip() and not PROGRESS.search(ln)]
    if lines and lines[0].startswith("usage:"):
        lines = [ln for ln in lines if ": error:" in ln]
    return lines


@pytest.mark.parametrize("index", range(len(IDS)), ids=IDS)
def test_a_bad_argument_is_one_or_two_lines_without_a_traceback(world, index):
    tmp, env, todo = world
    argv, fragment = todo[index]
    proc = subprocess.run(argv, cwd=tmp / "cwd", env=env, stdin=subprocess.DEVNULL, capture_output=True,
                          text=True, errors="replace", timeout=120)
    err = proc.stderr
    assert proc.returncode != 0, err
    assert "Traceback" not in proc.stdout + err, err
    assert fragment.lower() in err.lower(), err
    assert 1 <= len(_problem_lines(err)) <= 2, err
