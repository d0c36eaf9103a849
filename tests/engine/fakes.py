"""In-process test doubles of the bay's devices, implementing station.engine.devices' `Gimbal` and `Unit`: no
simulator, no sockets, no ptys. They behave like ideal hardware on the engine's clock (a move arrives after
`move_s`, a capture takes the firmware's 2 s, a unit streams a level, still sensor at 500 Hz), keep a log of
every command they were sent, and fail on cue (an alarm, the e-stop button, a crash, a rejected capture).

They stand in for the devices only: the engine, its analysis and its documents are the real code."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable, Iterable, Mapping, Sequence

import numpy as np

from station.clock import Clock
from station.devices.gimbal_profile import DEFAULT_DRIVE_PROFILE, AxisStatus, GimbalFault, GimbalStatus
from station.devices.stream_buffer import StreamBuffer
from station.devices.unit import UnitNak
from station.protocol.messages import (
    ACCEL_LSB_G,
    GYRO_LSB_DPS,
    TICK_HZ,
    CalData,
    CalResult,
    CalResultEvent,
    CalState,
    Cmd,
    Content,
    Identity,
    Led,
    Nak,
    Status,
    StatusFlag,
)
from station.protocol.samples import SampleBlock, sample_dtype

CAPTURE_TICKS = 1000  # the firmware's capture: 2 s at 500 Hz
FEED_WALL_S = 0.005  # how often a streaming fake unit hands its new samples to its buffer
BITS = DEFAULT_DRIVE_PROFILE.status_bits
CODES = DEFAULT_DRIVE_PROFILE.alarm_codes


class FakeMotion:
    def __init__(self, gimbal: FakeGimbal, targets: dict[str, float], index: int) -> None:
        self._g, self.targets, self.index = gimbal, targets, index

    async def wait(self) -> GimbalStatus:
        g = self._g
        g.moving = set(self.targets)
        try:
            await g.clock.sleep(g.move_s)
            if g.fault_on_move == self.index:
                g.latch("outer", "DRIVE_FAULT")
            for axis in self.targets:
                if axis in g.latched:  # a fault or the e-stop button during the move: it stops where it is
                    raise GimbalFault.from_status((await g.read())[axis])
            g.position.update(self.targets)
        finally:
            g.moving = set()
        return await g.read()


class FakeGimbal:
    """An ideal two-axis gimbal. `commands` logs what the station sent, in order: ("enable",),
    ("move", outer, inner), ("stop",), ("estop",), ("stop_unlatched", axes)."""

    axes = ("outer", "inner")

    def __init__(self, clock: Clock, move_s: float = 0.1) -> None:
        self.clock, self.move_s = clock, move_s
        self.position = {"outer": 0.0, "inner": 0.0}
        self.enabled = False
        self.moving: set[str] = set()
        self.latched: dict[str, str] = {}  # axis -> alarm name
        self.commands: list[tuple] = []
        self.moves = 0
        self.fault_on_move: int | None = None  # the outer drive trips during this move (0-based)
        self.crash_on_move: int | None = None  # the driver has a bug: this move raises RuntimeError
        self.on_move: Callable[[int], None] | None = None  # called as each move starts

    def latch(self, axis: str, alarm: str) -> None:
        self.latched[axis] = alarm
        self.enabled = False

    def press_estop(self) -> None:
        """The e-stop button on the fixture: both drives latch ESTOP, no command from the station involved."""
        for axis in self.axes:
            self.latch(axis, "ESTOP")

    def axis_status(self, axis: str) -> AxisStatus:
        alarm = self.latched.get(axis)
        flags = {"ready": alarm is None, "enabled": self.enabled, "moving": axis in self.moving,
                 "in_position": axis not in self.moving and alarm is None, "alarm": alarm is not None,
                 "estop": alarm == "ESTOP"}
        word = sum(1 << BITS[name.upper()] for name, on in flags.items() if on)
        pos = self.position[axis]
        return AxisStatus(axis, pos, pos, 0.0, word, CODES[alarm] if alarm else 0, alarm or "NONE", **flags)

    async def read(self) -> GimbalStatus:
        await asyncio.sleep(0)  # a request: the event loop turns, as on a link
        return GimbalStatus({a: self.axis_status(a) for a in self.axes})

    async def enable(self) -> None:
        self.commands.append(("enable",))
        for axis in self.axes:
            if axis in self.latched:
                raise GimbalFault.from_status(self.axis_status(axis))
        self.enabled = True

    async def move(self, outer: float | None = None, inner: float | None = None, *, velocity: float = 0.0,
                   accel: float = 0.0, decel: float = 0.0) -> FakeMotion:
        index, self.moves = self.moves, self.moves + 1
        if self.crash_on_move == index:
            raise RuntimeError("gimbal driver bug")
        targets = {a: t for a, t in (("outer", outer), ("inner", inner)) if t is not None}
        for axis in targets:  # as the driver: a latched axis gets no START
            if axis in self.latched:
                raise GimbalFault.from_status(self.axis_status(axis))
        self.commands.append(("move", outer, inner))
        if self.on_move is not None:
            self.on_move(index)
        return FakeMotion(self, targets, index)

    async def stop(self) -> None:
        self.commands.append(("stop",))

    async def estop(self) -> None:
        self.commands.append(("estop",))
        for axis in self.axes:
            self.latch(axis, "ESTOP")

    async def stop_unlatched(self, axes: Iterable[str]) -> list[str]:
        axes = tuple(axes)
        self.commands.append(("stop_unlatched", axes))
        return [a for a in axes if a not in self.latched]


def default_cal() -> dict[str, tuple[float, ...]]:
    return {"gyro_bias": (0.0, 0.0), "gyro_scale": (1.0, 1.0), "accel_bias": (0.0, 0.0, 0.0),
            "accel_scale": (1.0, 1.0, 1.0), "accel_matrix": (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
            "accel_tempco": (0.0, 0.0, 0.0), "gyro_tempco": (0.0, 0.0)}


class FakeUnit:
    """An NT-ARS unit that is level and still, at `temp_c`, with a little white noise (seeded). `calls` logs
    the commands it received. `cal_result` is what every calibration command answers; `errors` maps a command
    name to the exception it raises; `save_corrupts`: the first SAVE stores a set that differs from RAM (a bad
    NVM write)."""

    def __init__(self, serial: str, clock: Clock, *, temp_c: float = 25.0, seed: int = 0,
                 cal_result: CalResult = CalResult.OK, errors: Mapping[str, Exception] | None = None,
                 save_corrupts: bool = False) -> None:
        self.serial, self.clock, self.temp_c = serial, clock, temp_c
        self.cal_result, self.errors, self.save_corrupts = cal_result, dict(errors or {}), save_corrupts
        self.on_frame: Callable[[str, int, int, bytes], None] | None = None
        self.samples = StreamBuffer(120.0)
        self.boots = 0
        self.calls: list[str] = []
        self.nvm = default_cal()
        self.nvm["gyro_bias"] = (0.01, -0.02)  # last calibration's, so that a restore is visible
        self.ram = dict(self.nvm)
        self.is_open = self.unlocked = False
        self.streaming_content: int | None = None
        self._step = 1
        self._rng = np.random.default_rng(seed)
        self._t0 = clock.now()
        self._fed = -1  # the last tick handed to the buffer
        self._feeder: asyncio.Task | None = None

    # ---- the unit's time and its stream -----------------------------------------------------------------
    def tick(self) -> int:
        return int((self.clock.now() - self._t0) * TICK_HZ)

    def _records(self, n: int, content: int) -> np.ndarray:
        rec = np.zeros(n, dtype=sample_dtype(content))
        gyro = self._rng.normal(0.0, 0.02, (n, 2))  # deg/s
        accel = self._rng.normal(0.0, 0.0005, (n, 3)) + np.array([0.0, 0.0, -1.0])  # g, +z up
        if content & Content.RAW:
            for i, a in enumerate("xyz"):
                rec[f"a{a}_raw"] = np.round(accel[:, i] / ACCEL_LSB_G)
            for i, a in enumerate("xy"):
                rec[f"g{a}_raw"] = np.round(gyro[:, i] / GYRO_LSB_DPS)
            rec["temp_raw"] = round(self.temp_c * 100)
        if content & Content.CAL:
            for i, a in enumerate("xyz"):
                rec[f"a{a}"] = accel[:, i]
            for i, a in enumerate("xy"):
                rec[f"g{a}"] = gyro[:, i]
        return rec  # EULER: level, roll = pitch = 0

    def _feed(self) -> None:
        if self.streaming_content is None:
            return
        now = self.tick()
        first = (self._fed // self._step + 1) * self._step
        if now >= first:
            n = (now - first) // self._step + 1
            self.samples.append(SampleBlock(first, self._step, self.streaming_content,
                                            self._records(n, self.streaming_content)))
            self._fed = first + (n - 1) * self._step

    async def _feed_loop(self) -> None:
        while True:
            self._feed()
            await asyncio.sleep(FEED_WALL_S)

    def _stop_stream(self) -> None:
        self.streaming_content = None
        if self._feeder is not None:
            self._feeder.cancel()
            self._feeder = None

    # ---- the Unit protocol ------------------------------------------------------------------------------
    @property
    def link_ok(self) -> bool:
        return self.is_open

    @property
    def link_reason(self) -> str:
        return "open" if self.is_open else "closed"

    def link_stats(self) -> dict[str, int | bool]:
        return {"frames": 2 * len(self.calls) + self.samples.blocks, "crc_errors": 0, "retries": 0,
                "sample_gaps": self.samples.missing, "records": self.samples.records, "link_ok": self.link_ok}

    async def _command(self, name: str) -> None:
        self.calls.append(name)
        await asyncio.sleep(0)
        if name in self.errors:
            raise self.errors[name]

    async def open(self) -> FakeUnit:
        await self._command("open")
        self.is_open = True
        return self

    async def close(self) -> None:
        self.calls.append("close")
        self._stop_stream()
        self.is_open = False

    def _identity(self) -> Identity:
        return Identity(self.serial, "NT-ARS", 1, 4, 0, int(CalState.GYRO_BIAS), int(StatusFlag.NVM_VALID))

    async def identify(self) -> Identity:
        await self._command("identify")
        return self._identity()

    async def status(self) -> Status:
        await self._command("status")
        flags = StatusFlag.NVM_VALID | (StatusFlag.STREAMING if self.streaming_content else 0)
        return Status(int(CalState.GYRO_BIAS), int(Led.SLOW_BLINK), int(CalResult.NONE), 0, int(flags),
                      round(self.temp_c * 100), self.tick() % (1 << 32), 0, 0, 0)

    async def get_cal(self, source: int = 0) -> CalData:
        await self._command(f"get_cal {source}")
        return CalData(source, dict(self.nvm if source else self.ram))

    async def set_cal(self, cal: Mapping[str, Sequence[float]]) -> None:
        await self._command("set_cal")
        if not self.unlocked:
            raise UnitNak(Cmd.SET_CAL, Nak.LOCKED)
        self.ram = {k: tuple(float(x) for x in v) for k, v in cal.items()}

    async def unlock(self) -> None:
        await self._command("unlock")
        self.unlocked = True

    async def save(self) -> None:
        await self._command("save")
        self.nvm = dict(self.ram)
        if self.save_corrupts:  # once: the restore's SAVE then works
            self.nvm["gyro_bias"], self.save_corrupts = (9.0, 9.0), False

    async def reboot(self) -> Identity:
        await self._command("reboot")
        self._stop_stream()
        self.ram, self.unlocked = dict(self.nvm), False
        self.boots += 1
        return self._identity()

    async def stream_start(self, rate_hz: int, content: int) -> None:
        await self._command("stream_start")
        self._step = TICK_HZ // rate_hz
        self._fed = self.tick() - 1  # the stream starts now
        self.streaming_content = content
        if self._feeder is None:
            self._feeder = asyncio.create_task(self._feed_loop(), name=f"fake unit {self.serial} stream")

    async def stream_stop(self) -> None:
        await self._command("stream_stop")
        self._stop_stream()

    async def calibrate(self) -> CalResultEvent:
        await self._command("calibrate")
        first = self.tick() + 1
        while self.tick() < first + CAPTURE_TICKS:  # the capture, on the unit's own time
            await self.clock.sleep((first + CAPTURE_TICKS - self.tick()) / TICK_HZ)
        if self.cal_result != CalResult.OK:  # judged on the capture, as the firmware's MOVED or AMBIGUOUS
            return CalResultEvent(int(CalState.GYRO_BIAS), int(self.cal_result), 0xFF, first, CAPTURE_TICKS)
        self.ram["gyro_bias"] = (0.0, 0.0)  # what a still unit's bias capture finds
        return CalResultEvent(int(CalState.GYRO_BIAS), int(CalResult.OK), 0, first, CAPTURE_TICKS)


async def settle_tasks() -> None:
    """Let the fakes' cancelled feeders finish (no task left pending at the end of a test)."""
    for t in [t for t in asyncio.all_tasks() if t.get_name().startswith("fake unit")]:
        t.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await t
