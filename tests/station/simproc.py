"""A separate `station-sim` process for tests, and an outside Modbus master (pyModbusTCP) on its gimbal: the
station under test cannot tell either from a real bay and a technician's mbpoll."""

from __future__ import annotations

import asyncio
import contextlib
import json
import signal
import sys
import threading
import time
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


class LoggingProxy:
    """A Modbus TCP proxy between the station and the simulator that logs every write the station sends:
    (monotonic time, unit id, function code, first register, values). Reads pass unlogged. It runs on its own
    thread and event loop, so a test's blocking Modbus calls never hold a frame back (or skew its time)."""

    def __init__(self, host: str, port: int) -> None:
        self.target = (host, port)
        self.writes: list[tuple[float, int, int, int, list[int]]] = []
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="modbus-proxy", daemon=True)
        self._server: asyncio.base_events.Server | None = None
        self._tasks: set[asyncio.Task] = set()

    async def start(self) -> LoggingProxy:
        self._thread.start()
        fut = asyncio.run_coroutine_threadsafe(asyncio.start_server(self._client, "127.0.0.1", 0), self._loop)
        self._server = await asyncio.wrap_future(fut)
        return self

    @property
    def url(self) -> str:
        return f"tcp://127.0.0.1:{self._server.sockets[0].getsockname()[1]}"

    async def close(self) -> None:
        async def stop():
            self._server.close()
            for t in list(self._tasks):
                t.cancel()
            await asyncio.gather(*self._tasks, return_exceptions=True)

        await asyncio.wrap_future(asyncio.run_coroutine_threadsafe(stop(), self._loop))
        self._loop.call_soon_threadsafe(self._loop.stop)
        await asyncio.to_thread(self._thread.join, 5)
        self._loop.close()

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        up_r, up_w = await asyncio.open_connection(*self.target)
        tasks = {asyncio.create_task(self._upstream(reader, up_w)), asyncio.create_task(self._pipe(up_r, writer))}
        self._tasks |= tasks
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for t in tasks:
                t.cancel()
            self._tasks -= tasks
            for w in (writer, up_w):
                w.close()

    async def _upstream(self, reader, up_w) -> None:
        while True:
            head = await reader.readexactly(7)  # MBAP: transaction, protocol, length, unit id
            length, unit = int.from_bytes(head[4:6], "big"), head[6]
            pdu = await reader.readexactly(length - 1)
            self._log(unit, pdu)
            up_w.write(head + pdu)
            await up_w.drain()

    async def _pipe(self, src, dst) -> None:
        while data := await src.read(65536):
            dst.write(data)
            await dst.drain()

    def _log(self, unit: int, pdu: bytes) -> None:
        fc = pdu[0]
        if fc == 6:
            self.writes.append((time.monotonic(), unit, fc, int.from_bytes(pdu[1:3], "big"),
                                [int.from_bytes(pdu[3:5], "big")]))
        elif fc in (16, 23):
            at = 5 if fc == 16 else 9  # FC23 writes after its read part: read addr, count, write addr, count
            addr = int.from_bytes(pdu[at - 4 : at - 2], "big")
            n = int.from_bytes(pdu[at - 2 : at], "big")
            vals = [int.from_bytes(pdu[at + 1 + 2 * i : at + 3 + 2 * i], "big") for i in range(n)]
            self.writes.append((time.monotonic(), unit, fc, addr, vals))
