"""Expected-exchange transports for the drivers, in the style of pymeasure's `expected_protocol`: the test lists
what the driver must send, in order, and what the device answers; the transport fails the test on any other
write, and `finish()` fails it when an expected exchange was never made. No simulator: the driver is the code
under test, the list is the device.

- `ExpectedPort`: a unit's byte stream (UnitDriver's `open_port`). Exchanges are (bytes the driver writes,
  bytes the unit answers); a None write is a frame the unit sends by itself right after the previous answer
  (a CAL_RESULT, a BOOT, SAMPLES); a None answer is a request the unit never answers.
- `ExpectedModbus`: the gimbal's Modbus client (GimbalDriver's `client`). Exchanges are (request, answer):
  ("FC3", unit id, address, count) -> registers, ("FC6", unit id, address, value) and
  ("FC16", unit id, address, [values]) -> None; an answer may be an exception to raise (a lost answer) or
  `MODBUS_EXCEPTION` (the drive's exception response)."""

from __future__ import annotations

import contextlib
from collections import deque
from collections.abc import AsyncIterator, Sequence
from typing import Any

from station.devices.gimbal import GimbalDriver
from station.devices.unit import UnitDriver

UnitExchange = tuple[bytes | None, bytes | None]


class ExchangeError(AssertionError):
    """The driver did something the list did not expect."""


class ExpectedPort:
    def __init__(self, exchanges: Sequence[UnitExchange]) -> None:
        self.pending: deque[UnitExchange] = deque(exchanges)
        self.problems: list[str] = []
        self._rx = bytearray()
        self.closed = False
        self._unsolicited()

    def _unsolicited(self) -> None:
        while self.pending and self.pending[0][0] is None:
            self._rx += self.pending.popleft()[1] or b""

    def _fail(self, message: str) -> ExchangeError:
        self.problems.append(message)
        return ExchangeError(message)

    def write(self, data: bytes) -> int:
        data = bytes(data)
        if not self.pending:
            raise self._fail(f"unexpected write {data.hex()}: no exchange left")
        want, answer = self.pending[0]
        if data != want:
            raise self._fail(f"unexpected write {data.hex()}, expected {want.hex() if want else None}")
        self.pending.popleft()
        self._rx += answer or b""
        self._unsolicited()
        return len(data)

    def read(self, size: int) -> bytes:  # non-blocking, as pyserial with timeout=0
        out = bytes(self._rx[:size])
        del self._rx[:size]
        return out

    def close(self) -> None:
        self.closed = True

    def finish(self) -> None:
        if self.problems:
            raise ExchangeError("; ".join(self.problems))
        if self.pending:
            left = [(w.hex() if w else None, a.hex() if a else None) for w, a in self.pending]
            raise ExchangeError(f"{len(left)} expected exchange(s) left over: {left}")


@contextlib.asynccontextmanager
async def expected_unit(exchanges: Sequence[UnitExchange], **kw: Any) -> AsyncIterator[UnitDriver]:
    """An open UnitDriver on an ExpectedPort; on a clean exit every exchange must have been made."""
    port = ExpectedPort(exchanges)
    kw.setdefault("timeout_s", 0.05)  # a request the list leaves unanswered times out quickly
    kw.setdefault("min_wall_s", 0.05)
    drv = UnitDriver("expected://unit", open_port=lambda _port, _baud: port, **kw)
    await drv.open()
    try:
        yield drv
    finally:
        await drv.close()
    assert port.closed
    port.finish()


MODBUS_EXCEPTION = object()  # the drive answers with a Modbus exception response (e.g. ILLEGAL ADDRESS)


class _Response:
    def __init__(self, registers: list[int] | None = None, error: bool = False) -> None:
        self.registers = list(registers or [])
        self._error = error

    def isError(self) -> bool:  # pymodbus spells it so
        return self._error

    def __str__(self) -> str:
        return "Modbus exception response" if self._error else f"registers {self.registers}"


class ExpectedModbus:
    def __init__(self, exchanges: Sequence[tuple[tuple, Any]]) -> None:
        self.pending = deque(exchanges)
        self.problems: list[str] = []
        self.connects = 0
        self._connected = False

    @property
    def connected(self) -> bool:
        return self._connected

    async def connect(self) -> bool:
        self.connects += 1
        self._connected = True
        return True

    def close(self) -> None:
        self._connected = False

    def _request(self, request: tuple) -> _Response:
        if not self.pending:
            self.problems.append(f"unexpected request {request}: no exchange left")
            raise ExchangeError(self.problems[-1])
        want, answer = self.pending[0]
        if request != want:
            self.problems.append(f"unexpected request {request}, expected {want}")
            raise ExchangeError(self.problems[-1])
        self.pending.popleft()
        if isinstance(answer, BaseException):
            raise answer
        if answer is MODBUS_EXCEPTION:
            return _Response(error=True)
        return _Response(answer)

    async def read_holding_registers(self, address: int, *, count: int, device_id: int) -> _Response:
        return self._request(("FC3", device_id, address, count))

    async def write_register(self, address: int, value: int, *, device_id: int) -> _Response:
        return self._request(("FC6", device_id, address, value))

    async def write_registers(self, address: int, values: list[int], *, device_id: int) -> _Response:
        return self._request(("FC16", device_id, address, list(values)))

    def finish(self) -> None:
        if self.problems:
            raise ExchangeError("; ".join(self.problems))
        if self.pending:
            raise ExchangeError(f"{len(self.pending)} expected exchange(s) left over: {list(self.pending)}")


@contextlib.asynccontextmanager
async def expected_gimbal(exchanges: Sequence[tuple[tuple, Any]], **kw: Any) -> AsyncIterator[GimbalDriver]:
    """A connected GimbalDriver on an ExpectedModbus; on a clean exit every exchange must have been made."""
    client = ExpectedModbus(exchanges)
    drv = GimbalDriver("tcp://expected:502", client=client, **kw)
    await drv.connect()
    try:
        yield drv
    finally:
        await drv.close()
    client.finish()
