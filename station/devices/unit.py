"""Async driver for one NT-ARS unit on a serial line (a tty path, or any pyserial URL such as socket://).

A reader task polls the port without blocking, feeds the shared codec, matches answers to commands by
sequence number, keeps SAMPLES in a StreamBuffer and watches the link. Commands are serialised; only those
whose repetition is harmless are retried blindly, the others are checked against the unit's state first
(docs/protocol.md section 9). All timeouts are in the unit's time, on the driver's `clock` (station.clock: the
wall clock on hardware, a simulated bay's own time, or a wall clock `time_scale` times faster), and never
shorter than `min_wall_s` wall seconds: a busy event loop answers late, whatever the clock.
The port, its reader and the link watchdog are station.devices.unit_link.UnitLink; the commands are here."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Mapping, Sequence
from typing import NoReturn

import numpy as np

from station import clock as clk
from station.devices.unit_link import (  # the errors and the link's names are imported from here too
    LINK_MIN_WALL_S,
    MIN_WALL_S,
    SerialPort,
    UnitError,
    UnitLink,
    UnitLinkLost,
    UnitNak,
    UnitPortInUse,
    UnitTimeout,
    _name,
)
from station.protocol.framing import Frame
from station.protocol.messages import (
    CAL_FIELDS,
    TICK_HZ,
    UNLOCK_KEY,
    VALID_RATES,
    CalData,
    CalResult,
    CalResultEvent,
    CalState,
    Cmd,
    Content,
    Identity,
    MessageError,
    Nak,
    NakInfo,
    Resp,
    Status,
    StatusFlag,
    StreamStart,
    pack_u32,
)

__all__ = ["ALL_CONTENT", "CAPTURE_S", "CAPTURE_TICKS", "LINK_MIN_WALL_S", "MIN_WALL_S", "SerialPort", "UnitDriver",
           "UnitError", "UnitLinkLost", "UnitNak", "UnitPortInUse", "UnitTimeout"]

log = logging.getLogger(__name__)
ALL_CONTENT = int(Content.RAW | Content.CAL | Content.EULER)
CAPTURE_TICKS = 1000  # one calibration capture: 1000 samples, 2 s
CAPTURE_S = CAPTURE_TICKS / TICK_HZ
_REPLY: dict[int, Resp] = {Cmd.IDENTIFY: Resp.IDENTITY, Cmd.STATUS: Resp.STATUS, Cmd.GET_CAL: Resp.CAL_DATA}


class UnitDriver(UnitLink):
    # ---- commands ----------------------------------------------------------------------------------------
    async def identify(self) -> Identity:
        async with self._lock:
            return _decode(Identity, await self._request(Cmd.IDENTIFY))

    async def status(self) -> Status:
        async with self._lock:
            return await self._status()

    async def get_cal(self, source: int = 0) -> CalData:
        """source 0: the active (RAM) set; 1: the stored (NVM) set."""
        if source not in (0, 1):
            raise ValueError("source must be 0 (RAM) or 1 (NVM)")
        async with self._lock:
            return _decode(CalData, await self._request(Cmd.GET_CAL, bytes([source])))

    async def set_cal(self, cal: CalData | Mapping[str, Sequence[float]]) -> None:
        """Replace the RAM set (needs unlock()). A lost answer is settled by reading the set back."""
        data = cal if isinstance(cal, CalData) else CalData(0, {k: tuple(v) for k, v in cal.items()})
        payload = data.pack()
        async with self._lock:
            for _ in range(1 + self.retries):
                if (frame := await self._exchange(Cmd.SET_CAL, payload)) is not None:
                    self._check(Cmd.SET_CAL, frame)
                    return
                if _same_cal(_decode(CalData, await self._request(Cmd.GET_CAL, b"\x00")), data):
                    return
            self._give_up(Cmd.SET_CAL)

    async def unlock(self, key: int = UNLOCK_KEY) -> None:
        async with self._lock:
            await self._request(Cmd.UNLOCK, pack_u32(key))  # idempotent

    async def save(self) -> None:
        """RAM -> NVM. A lost answer is settled by STATUS (NVM valid, RAM not dirty, state saveable)."""
        async with self._lock:
            for _ in range(1 + self.retries):
                if (frame := await self._exchange(Cmd.SAVE)) is not None:
                    self._check(Cmd.SAVE, frame)
                    return
                st = await self._status()
                saved = st.flags & StatusFlag.NVM_VALID and not st.flags & (StatusFlag.RAM_DIRTY | StatusFlag.BUSY)
                if saved and st.cal_state in (CalState.GYRO_BIAS, CalState.COMPLETE):
                    return
            self._give_up(Cmd.SAVE)

    async def reset(self) -> None:
        async with self._lock:
            await self._request(Cmd.RESET)  # idempotent: defaults and a fresh procedure however often

    async def reboot(self) -> Identity | None:
        """REBOOT and wait for the BOOT event; its identity, or None if acknowledged but no BOOT came."""
        async with self._lock:
            for _ in range(1 + self.retries):
                boots = self.boots
                self._boot.clear()
                frame = await self._exchange(Cmd.REBOOT)
                if frame is not None:
                    self._check(Cmd.REBOOT, frame)
                    self.streaming = False
                with contextlib.suppress(TimeoutError):
                    await clk.wait_for(self.clock, self._boot.wait(), self.boot_timeout_s, self.min_wall_s)
                if self.boots > boots:
                    return self.last_boot
                if frame is not None:
                    log.warning("%s: reboot acknowledged but no BOOT event", self.port)
                    return None
            self._give_up(Cmd.REBOOT)

    async def stream_start(self, rate_hz: int = 500, content: int = ALL_CONTENT) -> None:
        if rate_hz not in VALID_RATES:
            raise ValueError(f"rate {rate_hz} Hz not one of {VALID_RATES}")
        if not content or content & ~ALL_CONTENT:
            raise ValueError(f"bad content mask {content:#x}")
        async with self._lock:
            self.samples.restart()
            await self._request(Cmd.STREAM_START, StreamStart(rate_hz, content).pack())  # same args: harmless
            self._last_frame = asyncio.get_running_loop().time()
            self.streaming = True

    async def stream_stop(self) -> None:
        async with self._lock:
            self.streaming = False  # before sending, so the silence watchdog does not fire meanwhile
            await self._request(Cmd.STREAM_STOP)

    async def calibrate(self, result_timeout_s: float | None = None) -> CalResultEvent:
        """One CALIBRATE: ACK, then its CAL_RESULT. Never re-sent unless STATUS proves it was not received.
        A result recovered from STATUS (event lost) has first_tick = count = 0."""
        async with self._lock:
            before = await self._status()
            if before.flags & StatusFlag.BUSY:
                raise UnitNak(Cmd.CALIBRATE, Nak.BUSY)
            while not self._results.empty():  # results of earlier commands
                self._results.get_nowait()
            for _ in range(1 + self.retries):
                if (frame := await self._exchange(Cmd.CALIBRATE)) is not None:
                    self._check(Cmd.CALIBRATE, frame)
                    break
                after = await self._status()
                if after.last_result == CalResult.PENDING or after.flags & StatusFlag.BUSY:
                    break  # accepted, its ACK was lost
                if _progress(before) != _progress(after):
                    return self._result_now() or _from_status(before, after)  # ran and finished already
                if (after.tick - before.tick) % (1 << 32) >= CAPTURE_TICKS:
                    raise UnitTimeout("CALIBRATE: cannot tell whether the unit ran it; not re-sending")
                log.warning("%s: CALIBRATE not received, sending it again", self.port)
            else:
                self._give_up(Cmd.CALIBRATE)
        wait = CAPTURE_S + 1.0 if result_timeout_s is None else result_timeout_s
        # the event is worth waiting for (it names the capture's samples; STATUS cannot): on a busy machine a
        # fast simulation delivers it late, so allow the link's patience on top of the capture's own time
        with contextlib.suppress(TimeoutError):
            return await clk.wait_for(self.clock, self._results.get(), wait + self.link_min_wall_s,
                                      self.min_wall_s + self.link_min_wall_s)
        log.warning("%s: no CAL_RESULT event; asking STATUS", self.port)
        deadline = self.clock.now() + CAPTURE_S + 1.0
        wall_deadline = time.monotonic() + self.min_wall_s
        while not clk.deadline_passed(self.clock, deadline, wall_deadline):
            st = await self.status()
            if st.last_result != CalResult.PENDING and not st.flags & StatusFlag.BUSY:
                return self._result_now() or _from_status(before, st)
            await clk.sleep(self.clock, 0.1, self.min_wall_s)
        raise UnitTimeout("CALIBRATE: capture did not finish")

    # ---- internals ---------------------------------------------------------------------------------------
    def _result_now(self) -> CalResultEvent | None:
        return None if self._results.empty() else self._results.get_nowait()

    async def _status(self) -> Status:
        return _decode(Status, await self._request(Cmd.STATUS))

    async def _request(self, cmd: int, payload: bytes = b"") -> Frame:
        """An idempotent command: retried on timeout."""
        for attempt in range(1 + self.retries):
            if attempt:
                self._stats["retries"] += 1
            if (frame := await self._exchange(cmd, payload)) is not None:
                return self._check(cmd, frame)
        self._give_up(cmd)

    def _check(self, cmd: int, frame: Frame) -> Frame:
        if frame.type == Resp.NAK:
            info = _decode(NakInfo, frame)
            raise UnitNak(info.command, info.reason)
        want = _REPLY.get(cmd, Resp.ACK)
        if frame.type != want or (want == Resp.ACK and frame.payload != bytes([cmd])):
            raise UnitError(f"unexpected answer {frame.type:#04x} {frame.payload.hex()} to {_name(Cmd, cmd)}")
        return frame

    def _give_up(self, cmd: int) -> NoReturn:
        self._set_link(False, f"no answer to {_name(Cmd, cmd)}")
        raise UnitTimeout(f"{self.port}: no answer to {_name(Cmd, cmd)} after {1 + self.retries} attempts")

def _decode(cls, frame: Frame):
    try:
        return cls.unpack(frame.payload)
    except MessageError as exc:
        raise UnitError(f"bad {cls.__name__} payload: {exc}") from exc


def _same_cal(a: CalData, b: CalData) -> bool:
    return all(np.array_equal(np.asarray(a.values[n], dtype=np.float32), np.asarray(b.values[n], dtype=np.float32),
                              equal_nan=True) for n, _ in CAL_FIELDS)


def _progress(st: Status) -> tuple:
    return st.last_result, st.last_state, st.cal_state, st.faces_pass1, st.faces_pass2, st.turns


def _from_status(before: Status, st: Status) -> CalResultEvent:
    """The outcome of a CALIBRATE whose event was lost; detail from the masks that changed, if any."""
    detail = 0xFF
    if st.last_result == CalResult.OK:
        masks: dict[int, int] = {CalState.ACCEL_PASS1: st.faces_pass1 & ~before.faces_pass1,
                                 CalState.ACCEL_PASS2: st.faces_pass2 & ~before.faces_pass2,
                                 CalState.GYRO_SCALE_TURNS: st.turns & ~before.turns}
        new = masks.get(st.last_state, 1)  # level steps: +z = 0
        detail = new.bit_length() - 1 if new and new & (new - 1) == 0 else 0xFF
    return CalResultEvent(state=st.last_state, result=st.last_result, detail=detail)
