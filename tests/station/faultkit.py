"""Fault injection from outside the station, for the fault matrix: a tap on each unit's wire that sees the
station's commands (and can cut the link or slip a REBOOT in), a cuttable Modbus link, and the readings taken
after a run (drive registers over raw Modbus, each unit's RAM and NVM over its own wire, the store's records).

Everything here goes through the wire formats (docs/protocol.md framing, docs/gimbal-registers.md) and the CLI,
not through the station's or the simulator's code."""

from __future__ import annotations

import binascii
import contextlib
import ctypes
import json
import os
import select
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import sqlalchemy as sa

from db.schema import runs
from db.store import RecordStore
from tests.db.tcp_proxy import TcpProxy
from tests.station.plate import ideal_model_file

BIN = Path(sys.executable).parent
SYNC = b"\xa5\x5a"
CALIBRATE, GET_CAL, SAVE, REBOOT = 0x04, 0x06, 0x08, 0x0A  # command frame types on the unit's wire


def frame(ftype: int, seq: int, payload: bytes = b"") -> bytes:
    body = struct.pack("<HBB", len(payload), ftype, seq) + payload
    return SYNC + body + struct.pack("<H", binascii.crc_hqx(body, 0xFFFF))


class Commands:
    """The frame types in a byte stream (the station's commands: small and few, so a plain scan will do)."""

    def __init__(self) -> None:
        self.buf = bytearray()

    def feed(self, data: bytes) -> list[int]:
        self.buf += data
        out = []
        while (i := self.buf.find(SYNC)) >= 0 and len(self.buf) >= i + 6:
            n = int.from_bytes(self.buf[i + 2:i + 4], "little")
            if len(self.buf) < i + 8 + n:
                break
            body = bytes(self.buf[i + 2:i + 6 + n])
            if binascii.crc_hqx(body, 0xFFFF) == int.from_bytes(self.buf[i + 6 + n:i + 8 + n], "little"):
                out.append(body[2])
                del self.buf[:i + 8 + n]
            else:
                del self.buf[:i + 1]
        return out


class UnitTap(TcpProxy):
    """A TCP forwarder between the station and one simulated unit (`socket://`). It logs the station's
    commands; `before(pred, action)` runs `action(tap)` once, in the forwarding thread, before the first
    command for which `pred(log)` holds goes on to the unit. `cut()` pulls the cable for good."""

    def __init__(self, unit_url: str) -> None:
        host, port = unit_url.removeprefix("socket://").rsplit(":", 1)
        self.log: list[tuple[float, int]] = []  # (monotonic time, frame type), station -> unit
        self._hook: tuple[Callable, Callable] | None = None
        super().__init__((host, int(port)), name="unit-tap")
        self.url = f"socket://127.0.0.1:{self.port}"
        self.up()

    def before(self, pred: Callable[[list], bool], action: Callable[[UnitTap], None]) -> None:
        self._hook = (pred, action)

    def count(self, ftype: int) -> int:
        return sum(1 for _, t in self.log if t == ftype)

    def inject(self, data: bytes) -> None:
        """Bytes to the unit as if the station had sent them."""
        with self._lock:
            for s in self._socks[1::2]:
                with contextlib.suppress(OSError):
                    s.sendall(data)

    def cut(self) -> None:
        self.down()

    def _forward(self, client: socket.socket, unit: socket.socket) -> None:
        threading.Thread(target=self._commands, args=(client, unit), daemon=True).start()
        threading.Thread(target=self._pump, args=(unit, client), daemon=True).start()

    def _commands(self, src: socket.socket, dst: socket.socket) -> None:
        parser = Commands()
        try:
            while data := src.recv(4096):
                for t in parser.feed(data):
                    self.log.append((time.monotonic(), t))
                    hook = self._hook
                    if hook and hook[0](self.log):
                        self._hook = None
                        hook[1](self)
                if self._up.is_set():
                    dst.sendall(data)
        except OSError:
            pass
        finally:
            self.close_pair(src, dst)


def _die_with_parent() -> None:
    """In the child: a test run that is killed (a timeout's SIGKILL runs no finalizer) takes its simulator along,
    which its own session would otherwise keep alive."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


class Sim:
    """`station-sim` in its own session, its endpoints from its one JSON line. The fault matrix puts the units on
    TCP sockets (so a tap can sit on each wire); the exit tests keep them on ptys."""

    def __init__(self, units: int, speed: str, seed: int = 1, transport: str = "socket") -> None:
        self.p = subprocess.Popen([str(BIN / "station-sim"), "--units", str(units), "--speed", speed, "--seed",
                                   str(seed), "--transport", transport, "--modbus-port", "0", "--ideal-fixture"],
                                  stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, start_new_session=True,
                                  preexec_fn=_die_with_parent)
        try:
            ready, _, _ = select.select([self.p.stdout], [], [], 60)
            assert ready, "station-sim printed no endpoints in 60 s"
            ep = json.loads(self.p.stdout.readline())
        except BaseException:
            self.stop()
            raise
        self.host, self.port = ep["modbus"]["host"], ep["modbus"]["port"]
        self.gimbal = f"tcp://{self.host}:{self.port}"
        self.ports = [u["port"] for u in ep["units"]]
        self.serials = [u["serial"] for u in ep["units"]]

    def args(self) -> list[str]:
        # about faults, not the fixture: the ideal one, and the station told so (tests/station/plate.py)
        return ["--gimbal", self.gimbal, *[a for port in self.ports for a in ("--unit", port)],
                "--fixture-model", ideal_model_file()]

    def stop(self) -> None:
        if self.p.poll() is None:
            os.killpg(self.p.pid, signal.SIGKILL)
        self.p.wait(10)
        self.p.stdout.close()


def group(pgid: int) -> list[tuple[int, str]]:
    """The live (not zombie) processes of a process group, as (pid, command line)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            fields = stat[stat.rindex(")") + 2:].split()  # after "pid (comm) ": state ppid pgrp ...
            if int(fields[2]) == pgid and fields[0] != "Z":
                out.append((int(d.name), (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()))
        except (OSError, ValueError):
            continue  # it ended while we looked
    return out


def kill_group(p: subprocess.Popen) -> None:
    if p.poll() is None:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(10)
    for pid, _ in group(p.pid):  # never leave a worker behind, whatever failed
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)


def cal_get(port: str, speed: str) -> dict:
    """A unit's RAM ("active") and NVM ("stored") calibration over its own wire, as a technician reads it."""
    last = ""
    for _ in range(5):  # a unit left streaming (or still booting) may miss the first try
        r = subprocess.run([str(BIN / "station"), "unit", "cal-get", "--port", port, "--speed", speed, "--json"],
                           capture_output=True, text=True, timeout=60)
        if r.returncode == 0:
            return json.loads(r.stdout)
        last = r.stderr
        time.sleep(0.5)
    raise AssertionError(f"cal-get {port}: {last}")


def records(data: Path) -> list[tuple[str, str, str | None]]:
    """(serial, outcome, failure code) for every record in the run's store."""
    path = data / "records.sqlite"
    if not path.exists():
        return []
    store = RecordStore(f"sqlite:///{path}")
    try:
        with store.engine.connect() as conn:
            rows = conn.execute(sa.select(runs)).mappings().all()
    finally:
        store.close()
    return [(r["serial"], r["outcome"], r.get("failure_code")) for r in rows]


def wait_for(cond, timeout: float, what: str, p: subprocess.Popen | None = None):
    deadline = time.monotonic() + timeout
    while not (got := cond()):
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        assert p is None or p.poll() is None, f"station ended (rc {p.returncode}) before {what}"
        time.sleep(0.005)
    return got
