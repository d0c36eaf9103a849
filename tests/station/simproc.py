"""A separate `station-sim` process for tests, and an outside Modbus master (pyModbusTCP) on its gimbal: the
station under test cannot tell either from a real bay and a technician's mbpoll."""

from __future__ import annotations

import asyncio
import contextlib
import json
import signal
import sys
from dataclasses import dataclass
from pathlib import Path

from pyModbusTCP.client import ModbusClient

BIN = Path(sys.executable).parent
STATUS_BITS = {"READY": 0, "ENABLED": 1, "MOVING": 2, "IN_POSITION": 3, "ALARM": 5, "ESTOP": 6}
COMMAND = {"stop": 2, "estop": 4, "alarm_reset": 16, "enable": 32}
UNITS = {"outer": 1, "inner": 2}


@dataclass
class AxisRegs:
    status: int
    alarm: int
    encoder_mdeg: int
    commanded_mdeg: int
    velocity_mdeg: int

    def bit(self, name: str) -> bool:
        return bool(self.status >> STATUS_BITS[name] & 1)


def _s32(hi: int, lo: int) -> int:
    v = hi << 16 | lo
    return v - (1 << 32) if v >= 1 << 31 else v


class OutsideMaster:
    """Raw Modbus TCP reads and writes, as mbpoll would do them: no station code."""

    def __init__(self, host: str, port: int) -> None:
        self.clients = {a: ModbusClient(host=host, port=port, unit_id=u, auto_open=True, timeout=2.0)
                        for a, u in UNITS.items()}

    def read(self, axis: str) -> AxisRegs:
        r = self.clients[axis].read_holding_registers(16, 8)
        if r is None:
            raise ConnectionError(f"no answer from the {axis} drive: {self.clients[axis].last_error_as_txt}")
        return AxisRegs(r[0], r[1], _s32(r[2], r[3]), _s32(r[4], r[5]), _s32(r[6], r[7]))

    def read_all(self) -> dict[str, AxisRegs]:
        return {a: self.read(a) for a in UNITS}

    def command(self, axis: str, name: str) -> None:
        assert self.clients[axis].write_single_register(10, COMMAND[name]), self.clients[axis].last_error_as_txt

    def close(self) -> None:
        for c in self.clients.values():
            c.close()


class SimProcess:
    def __init__(self, proc: asyncio.subprocess.Process, endpoints: dict) -> None:
        self.proc, self.endpoints = proc, endpoints
        m = endpoints["modbus"]
        self.host, self.port = m["host"], m["port"]
        self.gimbal_url = f"tcp://{self.host}:{self.port}"
        self.unit_ports = [u["port"] for u in endpoints["units"]]

    def master(self) -> OutsideMaster:
        return OutsideMaster(self.host, self.port)


@contextlib.asynccontextmanager
async def station_sim(*args: str, timeout: float = 30.0):
    """`station-sim --modbus-port 0 ARGS`; yields a SimProcess once it has printed its endpoints."""
    proc = await asyncio.create_subprocess_exec(str(BIN / "station-sim"), "--modbus-port", "0", *args,
                                                stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
    try:
        line = await asyncio.wait_for(proc.stdout.readline(), timeout)
        if not line:
            raise RuntimeError(f"station-sim exited: {(await proc.stderr.read()).decode()[-2000:]}")
        yield SimProcess(proc, json.loads(line))
    finally:
        if proc.returncode is None:
            proc.send_signal(signal.SIGTERM)
            try:
                await asyncio.wait_for(proc.wait(), 10)
            except TimeoutError:
                proc.kill()
                await proc.wait()


async def station(*args: str, timeout: float = 240, stdin=asyncio.subprocess.DEVNULL) -> tuple[int, str, str]:
    """The `station` command as a user runs it; (rc, stdout, stderr)."""
    proc = await asyncio.create_subprocess_exec(str(BIN / "station"), *args, stdin=stdin,
                                                stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
    try:
        out, err = await asyncio.wait_for(proc.communicate(), timeout)
    except BaseException:
        proc.kill()
        await proc.wait()
        raise
    return proc.returncode, out.decode(), err.decode()
