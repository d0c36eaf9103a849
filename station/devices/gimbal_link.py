"""The gimbal driver's Modbus links: one connection (a TCP socket or a shared serial bus) with the lock that
serialises its requests and the reconnect-once retry, and the parsing of the gimbal URL into one. The driver
(station.devices.gimbal) and its move tracking sit on top."""

from __future__ import annotations

import asyncio
import logging
import os
from collections.abc import Awaitable, Callable
from typing import Any, Protocol
from urllib.parse import parse_qs, urlsplit

from pymodbus.client import AsyncModbusSerialClient, AsyncModbusTcpClient
from pymodbus.exceptions import ConnectionException, ModbusIOException

from .gimbal_profile import GimbalLinkError, GimbalRequestError

log = logging.getLogger("station.devices.gimbal")  # the driver's logger, as before the split

_BUSES: dict[tuple[asyncio.AbstractEventLoop, str], _Link] = {}  # shared serial buses, by loop and port


class ModbusClient(Protocol):
    """What the driver needs of a Modbus client: pymodbus' async TCP and serial clients, or a test's transport.
    Requests return an awaitable of a response with `isError()` and, for reads, `registers` (pymodbus' methods
    are plain functions returning one, a test's may be coroutines)."""

    @property
    def connected(self) -> bool: ...

    async def connect(self) -> bool: ...

    def close(self) -> None: ...

    def read_holding_registers(self, address: int, *, count: int, device_id: int) -> Awaitable[Any]: ...

    def write_register(self, address: int, value: int, *, device_id: int) -> Awaitable[Any]: ...

    def write_registers(self, address: int, values: list[int], *, device_id: int) -> Awaitable[Any]: ...


class _Link:
    """One Modbus connection (a TCP socket or a serial bus) and the lock that serialises its requests."""

    def __init__(self, name: str, factory: Callable[..., ModbusClient], timeout_s: float) -> None:
        self.name, self._factory, self._timeout_s = name, factory, timeout_s
        self.lock = asyncio.Lock()
        self.client: ModbusClient | None = None
        self.refs = 0
        self._stale = False  # an abandoned request may still be answered: reopen before the next one

    async def open(self) -> None:
        async with self.lock:
            if self.client is None or not self.client.connected:
                await self._reopen()

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None

    async def call(self, method: str, *args, **kw):
        async with self.lock:
            last: BaseException | None = None
            for attempt in range(2):
                try:
                    if self.client is None or self._stale or not self.client.connected:
                        if attempt or self.client is not None:
                            log.warning("%s: reconnecting (%s)", self.name, last or "link down")
                        await self._reopen()
                    rr = await getattr(self.client, method)(*args, **kw)
                except GimbalLinkError as exc:
                    last = exc
                    continue
                except (ConnectionException, ModbusIOException, OSError) as exc:
                    last, self._stale = exc, True
                    continue
                except asyncio.CancelledError:
                    self._stale = True  # on RTU a late answer to this request would match the next one
                    raise
                if rr.isError():
                    raise GimbalRequestError(f"{self.name}: {method}{args} unit {kw.get('device_id')}: {rr}")
                return rr
            raise GimbalLinkError(f"{self.name}: no answer after a reconnect: {last}") from last

    async def _reopen(self) -> None:
        self.close()

        def on_connect(up: bool) -> None:
            # pymodbus would let a request wait out its timeout on a socket the server closed: fail it now.
            # (pymodbus' clients call this, and only they have a transaction context `ctx`)
            fut = getattr(getattr(client, "ctx", None), "response_future", None)
            if not up and fut is not None and not fut.done():
                fut.set_exception(ConnectionException("connection lost"))

        client = self._factory(trace_connect=on_connect)
        try:
            async with asyncio.timeout(self._timeout_s + 1.0):
                ok = await client.connect()
        except (TimeoutError, OSError) as exc:
            client.close()
            raise GimbalLinkError(f"{self.name}: cannot connect: {exc}") from exc
        if not ok:
            client.close()
            raise GimbalLinkError(f"{self.name}: cannot connect")
        self.client, self._stale = client, False


def _parse_url(url: str) -> tuple[str, str, dict]:
    """("tcp", url, {host, port}) or ("rtu", port path, serial settings); ValueError for anything else."""
    u = urlsplit(url)
    if u.scheme == "tcp":
        return "tcp", url, {"host": u.hostname or "127.0.0.1", "port": u.port or 502}
    path = u.netloc + u.path  # rtu:///dev/ttyS0 has the path; rtu://COM3 the netloc
    if u.scheme != "rtu" or not path:
        raise ValueError(f"gimbal URL must be tcp://HOST:PORT or rtu:///dev/PORT?baud=N, not {url!r}")
    q = {k: v[-1] for k, v in parse_qs(u.query).items()}
    return "rtu", path, {"port": path, "baudrate": int(q.get("baud", 115200)), "parity": q.get("parity", "N"),
                         "bytesize": int(q.get("bytesize", 8)), "stopbits": int(q.get("stopbits", 1))}


def _link_for(url: str, timeout_s: float, retries: int) -> tuple[_Link, str | None]:
    """A new TCP link, or the shared link of a serial bus (with its registry key)."""
    kind, name, params = _parse_url(url)
    common = {**params, "timeout": timeout_s, "retries": retries, "reconnect_delay": 0}  # we reconnect
    if kind == "tcp":
        return _Link(name, lambda **kw: AsyncModbusTcpClient(**common, **kw), timeout_s), None
    key = (asyncio.get_running_loop(), os.path.realpath(name))
    if key not in _BUSES:  # the first driver's serial settings and timeouts hold for the bus
        _BUSES[key] = _Link(f"rtu:{name}", lambda **kw: AsyncModbusSerialClient(**common, **kw), timeout_s)
    return _BUSES[key], key[1]
