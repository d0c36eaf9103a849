"""A minimal client for driving simulated units in tests: pyserial on the unit's port, the shared codec,
no station code. Async so it runs beside the bay's event loop."""

from __future__ import annotations

import asyncio
import itertools

import numpy as np
import serial

from station.protocol.framing import Frame, FrameParser, encode_frame
from station.protocol.messages import CalData, CalResultEvent, Cmd, Content, Event, Identity, Resp, Status, StreamStart
from station.protocol.samples import SampleBlock


class UnitClient:
    def __init__(self, port: str) -> None:
        self.ser = serial.serial_for_url(port, baudrate=921600, timeout=0)
        self.parser = FrameParser()
        self.events: list[CalResultEvent] = []
        self.blocks: list[SampleBlock] = []
        self.boots = 0
        self._replies: dict[int, Frame] = {}
        self._seq = itertools.cycle(range(1, 256))

    def close(self) -> None:
        self.ser.close()

    def pump(self) -> None:
        chunks = []
        while data := self.ser.read(65536):  # a pty hands out a few KiB per read: drain it
            chunks.append(data)
        for f in self.parser.feed(b"".join(chunks)):
            if f.type == Event.SAMPLES:
                self.blocks.append(SampleBlock.unpack(f.payload))
            elif f.type == Event.CAL_RESULT:
                self.events.append(CalResultEvent.unpack(f.payload))
            elif f.type == Event.BOOT:
                self.boots += 1
            else:
                self._replies[f.seq] = f

    async def request(self, cmd: int, payload: bytes = b"", timeout: float = 2.0) -> Frame:
        seq = next(self._seq)
        self._replies.pop(seq, None)
        self.ser.write(encode_frame(cmd, seq, payload))
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while loop.time() < deadline:
            self.pump()
            if seq in self._replies:
                return self._replies.pop(seq)
            await asyncio.sleep(0.002)
        raise TimeoutError(f"no answer to command {cmd:#x}")

    async def identify(self) -> Identity:
        return Identity.unpack((await self.request(Cmd.IDENTIFY)).payload)

    async def status(self) -> Status:
        return Status.unpack((await self.request(Cmd.STATUS)).payload)

    async def get_cal(self, source: int = 0) -> CalData:
        return CalData.unpack((await self.request(Cmd.GET_CAL, bytes([source]))).payload)

    async def stream(self, rate: int = 500, content: int = Content.RAW | Content.CAL | Content.EULER) -> Frame:
        return await self.request(Cmd.STREAM_START, StreamStart(rate, content).pack())

    async def calibrate(self, timeout: float = 10.0) -> CalResultEvent:
        """Issue the calibration command and wait for its result event."""
        n = len(self.events)
        reply = await self.request(Cmd.CALIBRATE)
        if reply.type != Resp.ACK:
            raise RuntimeError(f"calibrate refused: {reply}")
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while loop.time() < deadline:
            self.pump()
            if len(self.events) > n:
                return self.events[n]
            await asyncio.sleep(0.005)
        raise TimeoutError("no calibration result")

    def records(self) -> np.ndarray:
        recs = np.concatenate([b.records for b in self.blocks]) if self.blocks else np.zeros(0)
        return recs


# The manual's poses on the two-axis gimbal: (outer, inner) in degrees with R = Rx(outer)·Ry(inner).
FACE_POSES = {"+z": (0.0, 0.0), "-z": (180.0, 0.0), "+y": (90.0, 0.0), "-y": (-90.0, 0.0),
              "+x": (0.0, -90.0), "-x": (0.0, 90.0)}


async def move(bay, outer: float, inner: float, velocity: float = 90.0, settle: float = 0.5) -> None:
    """Move both axes (directly, not over Modbus) and wait until they rest plus `settle` seconds."""
    g = bay.gimbal
    for axis in (g.outer, g.inner):
        axis.enable()
    assert g.outer.start(outer, velocity) and g.inner.start(inner, velocity)
    end = max(g.outer.motion_end, g.inner.motion_end)
    await bay.clock.sleep(end - bay.clock.now() + settle)


async def pumped_sleep(bay, clients: list[UnitClient], sim_seconds: float) -> None:
    """Sleep in simulated time while reading every client, so no port's buffer overflows."""
    end = bay.clock.now() + sim_seconds
    while bay.clock.now() < end:
        for c in clients:
            c.pump()
        await asyncio.sleep(0.005)
    for c in clients:
        c.pump()


async def calibrate_all(clients: list[UnitClient]) -> list[CalResultEvent]:
    return list(await asyncio.gather(*(c.calibrate() for c in clients)))


async def run_procedure(bay, clients: list[UnitClient]) -> list[list[CalResultEvent]]:
    """The manual's whole procedure on every unit at once: 16 calibration commands."""
    results = [await calibrate_all(clients), await calibrate_all(clients)]  # gyro bias, scale start
    await move(bay, 360.0, 0.0)  # a roll turn
    results.append(await calibrate_all(clients))
    await move(bay, 360.0, 360.0)  # a pitch turn
    results.append(await calibrate_all(clients))
    for _ in range(2):
        for outer, inner in FACE_POSES.values():
            await move(bay, outer, inner)
            results.append(await calibrate_all(clients))
    await move(bay, 0.0, 0.0)
    return results
