"""Payloads of every frame type. All integers little-endian; floats IEEE-754 float32.

Host -> unit commands carry a sequence number that the answer echoes; the unit's own frames (samples,
events) carry seq 0."""

from __future__ import annotations

import struct
from dataclasses import dataclass, fields
from enum import IntEnum, IntFlag

TICK_HZ = 500  # the unit's internal sample rate and tick
ACCEL_FULL_SCALE_G = 4.0
GYRO_FULL_SCALE_DPS = 300.0
ACCEL_LSB_G = ACCEL_FULL_SCALE_G / 32768
GYRO_LSB_DPS = GYRO_FULL_SCALE_DPS / 32768
TEMP_LSB_C = 0.01
TEMP_OPEN_RAW = -32768  # what an open temperature sensor reads
SERIAL_LEN = 16
MODEL_LEN = 8
UNLOCK_KEY = 0x4E544152  # "NTAR": the factory unlock key


class Cmd(IntEnum):
    IDENTIFY = 0x01
    STREAM_START = 0x02
    STREAM_STOP = 0x03
    CALIBRATE = 0x04
    STATUS = 0x05
    GET_CAL = 0x06
    SET_CAL = 0x07
    SAVE = 0x08
    RESET = 0x09
    REBOOT = 0x0A
    UNLOCK = 0x0B


class Resp(IntEnum):
    ACK = 0x80
    IDENTITY = 0x81
    STATUS = 0x85
    CAL_DATA = 0x86
    NAK = 0xFF


class Event(IntEnum):
    SAMPLES = 0xC0
    CAL_RESULT = 0xC1
    BOOT = 0xC2


class Nak(IntEnum):
    BAD_ARG = 1
    LOCKED = 2
    BUSY = 3
    INCOMPLETE = 4
    UNKNOWN_COMMAND = 5
    BAD_LENGTH = 6
    SENSOR_FAULT = 7


class CalState(IntEnum):
    """Where the one calibration command is in the manual's procedure."""

    GYRO_BIAS = 0
    GYRO_SCALE_START = 1
    GYRO_SCALE_TURNS = 2
    ACCEL_PASS1 = 3
    ACCEL_PASS2 = 4
    COMPLETE = 5


class CalResult(IntEnum):
    OK = 0
    MOVED = 1  # the unit moved during the 2 s capture
    AMBIGUOUS = 2  # orientation not near one face, or a turn about both axes
    TURN_NOT_360 = 3  # the integrated turn is not close to 360 deg
    OUT_OF_ORDER = 4  # not the step the procedure expects now
    SENSOR_FAULT = 5  # temperature sensor open: compensation impossible
    SATURATED = 6  # the gyro saturated during the turn
    PENDING = 0xFE  # capture in progress (status only)
    NONE = 0xFF  # no command issued since boot or reset (status only)


class Led(IntEnum):
    OFF = 0
    ON = 1
    FAST_BLINK = 2
    SLOW_BLINK = 3  # idle heartbeat


class Content(IntFlag):
    RAW = 1
    CAL = 2
    EULER = 4


class StatusFlag(IntFlag):
    STREAMING = 1
    TEMP_FAULT = 2
    NVM_VALID = 4
    UNLOCKED = 8
    BUSY = 16
    RAM_DIRTY = 32  # RAM calibration differs from what NVM holds


# Faces by the axis that points up, in the order the manual lists them; the index is the wire value.
FACES = ("+z", "-z", "+y", "-y", "+x", "-x")
FACE_GRAVITY = {
    "+z": (0.0, 0.0, -1.0), "-z": (0.0, 0.0, 1.0),
    "+y": (0.0, -1.0, 0.0), "-y": (0.0, 1.0, 0.0),
    "+x": (-1.0, 0.0, 0.0), "-x": (1.0, 0.0, 0.0),
}
VALID_RATES = tuple(r for r in range(10, TICK_HZ + 1) if TICK_HZ % r == 0)


class MessageError(ValueError):
    """A payload that does not fit its frame type."""


def _unpack(st: struct.Struct, payload: bytes, what: str) -> tuple:
    if len(payload) != st.size:
        raise MessageError(f"{what}: expected {st.size} payload bytes, got {len(payload)}")
    return st.unpack(payload)


@dataclass(frozen=True, slots=True)
class Identity:
    serial: str
    model: str
    fw_major: int
    fw_minor: int
    fw_patch: int
    cal_state: int
    flags: int

    _ST = struct.Struct(f"<{SERIAL_LEN}s{MODEL_LEN}sBBBBH")

    def pack(self) -> bytes:
        return self._ST.pack(self.serial.encode("ascii"), self.model.encode("ascii"), self.fw_major,
                             self.fw_minor, self.fw_patch, self.cal_state, self.flags)

    @classmethod
    def unpack(cls, payload: bytes) -> Identity:
        s, m, *rest = _unpack(cls._ST, payload, "IDENTITY")
        return cls(s.rstrip(b"\0").decode("ascii", "replace"), m.rstrip(b"\0").decode("ascii", "replace"), *rest)

    @property
    def firmware(self) -> str:
        return f"{self.fw_major}.{self.fw_minor}.{self.fw_patch}"


@dataclass(frozen=True, slots=True)
class StreamStart:
    rate_hz: int
    content: int

    _ST = struct.Struct("<HB")

    def pack(self) -> bytes:
        return self._ST.pack(self.rate_hz, self.content)

    @classmethod
    def unpack(cls, payload: bytes) -> StreamStart:
        return cls(*_unpack(cls._ST, payload, "STREAM_START"))


@dataclass(frozen=True, slots=True)
class Status:
    cal_state: int
    led: int
    last_result: int
    last_state: int  # the procedure state the last result belongs to
    flags: int
    temp_centi_c: int
    tick: int
    faces_pass1: int  # bit i set: FACES[i] captured in pass 1
    faces_pass2: int
    turns: int  # bit 0: roll turn done, bit 1: pitch turn done

    _ST = struct.Struct("<BBBBHhIBBB")

    def pack(self) -> bytes:
        return self._ST.pack(*(getattr(self, f.name) for f in fields(self)))

    @classmethod
    def unpack(cls, payload: bytes) -> Status:
        return cls(*_unpack(cls._ST, payload, "STATUS"))


CAL_FIELDS = (
    ("gyro_bias", 2), ("gyro_scale", 2), ("accel_bias", 3), ("accel_scale", 3), ("accel_matrix", 9),
    ("accel_tempco", 3), ("gyro_tempco", 2),
)
CAL_FLOATS = sum(n for _, n in CAL_FIELDS)


@dataclass(frozen=True, slots=True)
class CalData:
    """A calibration set. `source` 0 = active (RAM), 1 = stored (NVM). Temperature coefficients are
    factory values: SET_CAL ignores them unless the unit is unlocked."""

    source: int
    values: dict[str, tuple[float, ...]]

    _ST = struct.Struct(f"<B{CAL_FLOATS}f")

    def pack(self) -> bytes:
        flat: list[float] = []
        for name, n in CAL_FIELDS:
            v = tuple(float(x) for x in self.values[name])
            if len(v) != n:
                raise MessageError(f"CAL_DATA: {name} needs {n} values, got {len(v)}")
            flat.extend(v)
        return self._ST.pack(self.source, *flat)

    @classmethod
    def unpack(cls, payload: bytes) -> CalData:
        source, *flat = _unpack(cls._ST, payload, "CAL_DATA")
        values, i = {}, 0
        for name, n in CAL_FIELDS:
            values[name] = tuple(flat[i : i + n])
            i += n
        return cls(source, values)


@dataclass(frozen=True, slots=True)
class CalResultEvent:
    state: int  # the procedure state the command was issued in
    result: int
    detail: int  # face index (accel passes) or turn axis (0 x, 1 y); 0xFF when none
    first_tick: int = 0  # the capture's first sample, so the host can find the very samples the unit used
    count: int = 0  # samples captured (0 when rejected before capturing)

    _ST = struct.Struct("<BBBIH")

    def pack(self) -> bytes:
        return self._ST.pack(self.state, self.result, self.detail, self.first_tick & 0xFFFFFFFF, self.count)

    @classmethod
    def unpack(cls, payload: bytes) -> CalResultEvent:
        return cls(*_unpack(cls._ST, payload, "CAL_RESULT"))


@dataclass(frozen=True, slots=True)
class NakInfo:
    command: int
    reason: int

    _ST = struct.Struct("<BB")

    def pack(self) -> bytes:
        return self._ST.pack(self.command, self.reason)

    @classmethod
    def unpack(cls, payload: bytes) -> NakInfo:
        return cls(*_unpack(cls._ST, payload, "NAK"))


def pack_u32(value: int) -> bytes:
    return struct.pack("<I", value)


def unpack_u8(payload: bytes, what: str) -> int:
    if len(payload) != 1:
        raise MessageError(f"{what}: expected 1 payload byte, got {len(payload)}")
    return payload[0]
