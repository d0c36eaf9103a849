"""The unit driver's link: its serial port, the reader task that polls it without blocking and feeds the shared
codec, sample delivery into the StreamBuffer, answer matching by sequence number and the link watchdog. The
command API on top of it is station.devices.unit.UnitDriver; the errors both raise are here."""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections import Counter, deque
from collections.abc import Callable
from typing import Protocol, Self

import serial

from station import clock as clk
from station.devices.port_lock import PortInUse, PortLock
from station.devices.port_read import fileno, read_available
from station.devices.read_pacer import pacer
from station.devices.stream_buffer import StreamBuffer
from station.protocol.framing import MAX_PAYLOAD, OVERHEAD, Frame, FrameParser, encode_frame
from station.protocol.messages import CalResultEvent, Cmd, Event, Identity, MessageError, Nak
from station.protocol.samples import SampleBlock, decode_samples

log = logging.getLogger("station.devices.unit")  # the driver's logger, as before the split
POLL_S = 0.002  # wall-clock read poll period
LINK_MIN_WALL_S = 2.0  # a stream silent this long in wall time is a lost link, however fast the simulation
STREAM_READ_S = 0.02  # wall-clock read period while only a stream flows (the engine's pump period)
PACED_READ_MAX = 4096  # bytes: a read bringing more than this is not paced (the stream is fast)
WATCH_S = 0.05  # the longest the reader sleeps without looking at the link watchdog
STALL_S = 0.03  # wall-clock idle time after which a buffered partial frame is taken for junk
MIN_WALL_S = 0.5  # no wait shorter than this in wall time: a busy event loop answers late, whatever the speed
# A command and its answer at 921 600 baud (~60 bytes) and the firmware's turnaround: what an exchange costs
# a simulated world's clock (station.clock `hold`); on hardware the line takes what it takes
UNIT_EXCHANGE_S = 0.002
_TAIL = MAX_PAYLOAD + OVERHEAD  # the parser never holds more than one frame's bytes


class UnitError(Exception):
    """Base of the driver's errors."""


class UnitNak(UnitError):
    def __init__(self, command: int, reason: int) -> None:
        self.command, self.reason = command, reason
        super().__init__(f"unit refused {_name(Cmd, command)}: {_name(Nak, reason)}")


class UnitTimeout(UnitError):
    """No (conclusive) answer within the timeout and retries."""


class UnitLinkLost(UnitError):
    """The port is closed or failed (e.g. unplugged)."""


class UnitPortInUse(UnitLinkLost):
    """Another process (a run, `station unit`) has the port open: it is never shared."""


class SerialPort(Protocol):
    """What the driver needs of an open port: pyserial's, or a test's in-process transport. `read` must not
    block (pyserial's timeout=0: what is there, maybe b""). A port without `fileno()` is polled."""

    def write(self, data: bytes) -> int | None: ...

    def read(self, size: int) -> bytes: ...

    def close(self) -> None: ...


def _open_serial(port: str, baudrate: int) -> serial.SerialBase:
    # a device path also takes the device's own flock, which other pyserial programs respect; a URL
    # (socket://) has no device and relies on the PortLock alone
    extra = {} if "://" in port else {"exclusive": True}
    return serial.serial_for_url(port, baudrate=baudrate, timeout=0, write_timeout=1.0, **extra)


def _name(enum, value: int) -> str:
    try:
        return enum(value).name
    except ValueError:
        return f"{value:#04x}"


class UnitLink:
    """The port and its reader; UnitDriver adds the commands."""

    def __init__(self, port: str, *, timeout_s: float = 0.3, retries: int = 2, time_scale: float = 1.0,
                 link_timeout_s: float = 1.0, boot_timeout_s: float = 2.0, buffer_s: float = 600.0,
                 baudrate: int = 921600, on_link_change: Callable[[bool, str], None] | None = None,
                 min_wall_s: float = MIN_WALL_S, link_min_wall_s: float = LINK_MIN_WALL_S,
                 clock: clk.Clock | None = None,
                 open_port: Callable[[str, int], SerialPort] = _open_serial) -> None:
        """`open_port(port, baudrate)` opens the line at each open(): pyserial's serial_for_url by default, a test's
        in-process transport otherwise (the port lock is taken by name either way)."""
        if time_scale <= 0:
            raise ValueError("time_scale must be > 0")
        self.port, self.retries, self.time_scale, self.baudrate = port, retries, time_scale, baudrate
        self.clock = clock if clock is not None else clk.WallClock(time_scale)
        self._lockstep = clk.lockstep(self.clock)
        self.timeout_s, self.link_timeout_s, self.boot_timeout_s = timeout_s, link_timeout_s, boot_timeout_s
        self.on_link_change = on_link_change
        self.on_frame: Callable[[str, int, int, bytes], None] | None = None  # every command and answer, for the record
        self.min_wall_s, self.link_min_wall_s = min_wall_s, link_min_wall_s
        self.samples = StreamBuffer(buffer_s)
        self.link_lost = asyncio.Event()  # set while the link is down
        self.link_reason = "not open"
        self.streaming = False
        self.last_boot: Identity | None = None
        self.boots = 0
        self.cal_results: deque[CalResultEvent] = deque(maxlen=64)  # every CAL_RESULT seen, newest last
        self._open_port = open_port
        self._ser: SerialPort | None = None
        self._port_lock = PortLock(port)
        self._reader: asyncio.Task | None = None
        self._parser = FrameParser()
        self._retired = [0, 0, 0]  # frames, crc errors, dropped bytes of parsers replaced after a stall
        self._tail = bytearray()
        self._pending: dict[int, asyncio.Future[Frame]] = {}
        self._wake: asyncio.Future | None = None  # what the reader sleeps on
        self._results: asyncio.Queue[CalResultEvent] = asyncio.Queue()
        self._boot = asyncio.Event()
        self._lock = asyncio.Lock()
        self._seq = 0
        self._link_ok = False
        self._failed = False
        self._last_rx = self._last_frame = 0.0
        self._seen_frame, self._frame_clock = 0.0, 0.0  # _last_frame as last seen, and the clock's time then
        self._stats: Counter[str] = Counter()

    # ---- lifecycle ---------------------------------------------------------------------------------------
    async def open(self) -> Self:
        if self._ser is not None and not self._failed:
            return self
        await self.close()  # a failed port: start afresh
        try:
            self._port_lock.acquire()
        except PortInUse as exc:
            raise UnitPortInUse(str(exc)) from None
        except OSError as exc:
            raise UnitLinkLost(f"cannot lock {self.port}: {exc}") from exc
        try:
            with clk.hold(self.clock):  # opening a port takes no simulated time, however slow the host
                self._ser = await asyncio.to_thread(self._open_port, self.port, self.baudrate)
        except (serial.SerialException, OSError, ValueError) as exc:
            self._port_lock.release()
            if isinstance(exc, serial.SerialException) and "exclusively lock" in str(exc):
                raise UnitPortInUse(f"port {self.port} is in use by another program (it holds the device's "
                                    "lock)") from None
            raise UnitLinkLost(f"cannot open {self.port}: {exc}") from exc
        self._failed = False
        self._parser, self._tail = FrameParser(), bytearray()
        self._last_rx = self._last_frame = asyncio.get_running_loop().time()
        self._set_link(True, "opened")
        self._reader = asyncio.create_task(self._read_loop(), name=f"unit-reader {self.port}")
        return self

    async def close(self) -> None:
        task, self._reader = self._reader, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        ser, self._ser = self._ser, None
        if ser is not None:
            with contextlib.suppress(Exception):
                ser.close()
        self._port_lock.release()
        self._fail_pending(UnitLinkLost("port closed"))
        self.streaming, self._link_ok, self.link_reason = False, False, "closed"

    async def __aenter__(self) -> Self:
        return await self.open()

    async def __aexit__(self, *exc) -> None:
        await self.close()

    @property
    def link_ok(self) -> bool:
        return self._ser is not None and self._link_ok

    def link_stats(self) -> dict[str, int | bool]:
        p, s, r = self._parser, self.samples, self._retired
        return {"frames": r[0] + p.frames, "crc_errors": r[1] + p.crc_errors, "dropped_bytes": r[2] + p.dropped_bytes,
                "sample_gaps": s.missing, "gap_events": s.gap_events, "records": s.records, "blocks": s.blocks,
                "evicted": s.evicted, "stale_records": s.stale, "link_ok": self.link_ok,
                **{k: self._stats[k] for k in ("timeouts", "retries", "unmatched", "decode_errors", "stalls",
                                               "paced_reads")}}

    async def _exchange(self, cmd: int, payload: bytes = b"") -> Frame | None:
        """Send once and wait for the answer with the same seq; None on timeout."""
        if self._ser is None or self._failed:
            raise UnitLinkLost(f"{self.port}: {self.link_reason}")
        self._seq = self._seq % 255 + 1  # 1..255: seq 0 is the unit's own frames
        seq = self._seq
        fut: asyncio.Future[Frame] = asyncio.get_running_loop().create_future()
        self._pending[seq] = fut
        try:
            try:
                self._ser.write(encode_frame(cmd, seq, payload))
                self._poke()
                if self.on_frame is not None:
                    self.on_frame("tx", cmd, seq, payload)
            except (serial.SerialException, OSError) as exc:
                self._port_failed(exc)
                raise UnitLinkLost(f"{self.port}: write failed: {exc}") from exc
            with clk.hold(self.clock, wire_s=UNIT_EXCHANGE_S, link=self):  # the host's slowness: no time
                return await clk.wait_for(self.clock, fut, self.timeout_s, self.min_wall_s)
        except TimeoutError:
            self._stats["timeouts"] += 1
            return None
        finally:
            self._pending.pop(seq, None)

    async def _read_loop(self) -> None:
        loop = asyncio.get_running_loop()
        fd = fileno(self._ser)
        readable: bool | None = True  # woken by the port's bytes: an empty read then means trouble (_wait_input)
        try:
            while True:
                got = self._service(loop, readable)
                if fd is None:
                    await asyncio.sleep(0 if got else POLL_S)
                else:
                    readable = await self._wait_input(loop, fd, got)
        except (serial.SerialException, OSError) as exc:  # a paced read's failure comes through the wake-up
            self._port_failed(exc)

    def _service(self, loop: asyncio.AbstractEventLoop, readable: bool | None) -> int:
        """One read of the port, its frames delivered and the link watchdog looked at; the bytes it brought."""
        assert self._ser is not None  # the read loop reads only an open port
        data = read_available(self._ser, readable)
        now = loop.time()
        if data:
            self._last_rx = now
            self._tail += data
            del self._tail[:-_TAIL]
            self._deliver(*self._parser.feed_split(data, Event.SAMPLES), now)
        elif self._parser.buffered > 1 and now - self._last_rx > STALL_S:
            self._unstick(now)
        if self._last_frame != self._seen_frame:
            self._seen_frame, self._frame_clock = self._last_frame, self.clock.now()
        # silent on the clock (a simulated bay's time: a slow host is not a silent unit) and in wall time
        if self.streaming and self._link_ok and now - self._last_frame > self.link_min_wall_s and \
                self.clock.now() - self._frame_clock > self.link_timeout_s:
            self._set_link(False, "stream silent")
        return len(data)

    def _eager(self) -> bool:
        # read as soon as bytes come: an answer is awaited, nothing streams, or a lockstep clock (an in-process
        # world) waits for this read before it goes on (pacing would stop it for STREAM_READ_S per block)
        return bool(self._pending) or not self.streaming or self._lockstep

    async def _wait_input(self, loop: asyncio.AbstractEventLoop, fd: int, got: int) -> bool | None:
        """Sleep until there is something to read. While only a stream flows, the loop's ReadPacer reads the link
        every STREAM_READ_S, on a grid shared by every link (the engine's pump takes samples no more often than
        that; a wake-up per write of the unit, or a task's timer per link, cost more than the decoding), empty
        reads included (the stream goes on; the watchdog tells silence). While an answer is awaited, nothing
        streams, a read brought much (a pty holds only ~20 KB: a fast simulation would fill it) or the clock is
        a lockstep one, wake as soon as bytes come. True: woken by the port's bytes, False: by the timer,
        None: by the pacer or a command (whether the port is readable is not known)."""
        self._wake = wake = loop.create_future()
        if not self._eager() and got <= PACED_READ_MAX:
            paced = pacer(loop, STREAM_READ_S)
            paced.add(self)
            try:
                return await wake  # until the pacer hands the link back, or _exchange wakes it
            finally:
                paced.discard(self)
                self._wake = None
        loop.add_reader(fd, _resolve, wake, True)
        timer = loop.call_later(STALL_S if self._parser.buffered > 1 else WATCH_S, _resolve, wake, False)
        try:
            return await wake
        finally:
            timer.cancel()
            loop.remove_reader(fd)
            self._wake = None

    def _paced_read(self) -> bool:
        """The pacer's read of this link: a pass of its read loop. False, with its task woken, when the link is
        to be read as soon as bytes come (or its port failed: the task raises that)."""
        wake = self._wake
        if wake is None or wake.done():
            return False
        loop = asyncio.get_running_loop()
        try:  # silent for a while: an empty read looks whether the device is gone (it polls readable then)
            got = self._service(loop, None if loop.time() - self._last_rx > WATCH_S else False)
        except Exception as exc:  # raised in the task, as if it had read
            wake.set_exception(exc)
            return False
        if got > PACED_READ_MAX or self._eager():
            _resolve(wake)
            return False
        self._stats["paced_reads"] += 1
        return True

    def _poke(self) -> None:
        # a command went out: stop any stream-paced sleep so its answer is read the moment it arrives
        if self._wake is not None:
            _resolve(self._wake)

    def _unstick(self, now: float) -> None:
        # the line is idle and the parser waits for the rest of a frame: the bytes it holds started with a
        # false header whose length is still being waited for (docs/protocol.md §11). Re-parse them from one
        # byte past that sync, so the frames held behind it come out now rather than after up to 1028 more bytes
        while self._parser.buffered > 1:
            held = bytes(self._tail[-self._parser.buffered :])
            old = self._parser
            self._retired = [self._retired[0] + old.frames, self._retired[1] + old.crc_errors,
                             self._retired[2] + old.dropped_bytes + 1]
            self._parser, self._tail = FrameParser(), bytearray(held[1:])
            self._stats["stalls"] += 1
            self._deliver(*self._parser.feed_split(held[1:], Event.SAMPLES), now)

    def _deliver(self, frames: list[Frame], samples: list[bytes], now: float) -> None:
        if frames or samples:
            self._last_frame = now
            if not self._link_ok and not self._failed:
                self._set_link(True, "frames received")
        if samples:  # all of a read's sample frames in one numpy pass (they arrived before any answer is used)
            runs, bad = decode_samples(samples)
            for run in runs:
                self.samples.append_run(run)
            for _, exc in bad:
                self._stats["decode_errors"] += 1
                log.warning("%s: undecodable frame %#04x: %s", self.port, Event.SAMPLES, exc)
        for f in frames:
            if self.on_frame is not None and f.type != Event.SAMPLES:  # the stream is recorded on its own
                self.on_frame("rx", f.type, f.seq, f.payload)
            try:
                if f.type == Event.SAMPLES:  # seq != 0: not the unit's stream, yet a block
                    self.samples.append(SampleBlock.unpack(f.payload))
                elif f.type == Event.CAL_RESULT:
                    ev = CalResultEvent.unpack(f.payload)
                    self.cal_results.append(ev)
                    self._results.put_nowait(ev)
                elif f.type == Event.BOOT:
                    self.last_boot, self.streaming = Identity.unpack(f.payload), False
                    self.boots += 1
                    self._boot.set()
                elif (fut := self._pending.get(f.seq)) is not None and not fut.done():
                    fut.set_result(f)
                else:
                    self._stats["unmatched"] += 1  # a late answer to a command already timed out
            except MessageError as exc:
                self._stats["decode_errors"] += 1
                log.warning("%s: undecodable frame %#04x: %s", self.port, f.type, exc)

    def _port_failed(self, exc: Exception) -> None:
        if not self._failed:
            log.error("%s: port failed: %s", self.port, exc)
        self._failed, self.streaming = True, False
        self._set_link(False, f"port failed: {exc}")
        self._fail_pending(UnitLinkLost(f"{self.port}: port failed: {exc}"))

    def _fail_pending(self, exc: Exception) -> None:
        for fut in self._pending.values():
            if not fut.done():
                fut.set_exception(exc)

    def _set_link(self, ok: bool, reason: str) -> None:
        if ok == self._link_ok:
            return
        self._link_ok, self.link_reason = ok, reason
        if ok:
            self.link_lost.clear()
            log.info("%s: link up (%s)", self.port, reason)
        else:
            self.link_lost.set()
            log.warning("%s: link lost (%s)", self.port, reason)
        if self.on_link_change is not None:
            try:
                self.on_link_change(ok, reason)
            except Exception:
                log.exception("link-change callback failed")


def _resolve(fut: asyncio.Future, value: object = None) -> None:
    if not fut.done():
        fut.set_result(value)
