"""Payloads of every frame type. All integers little-endian; floats IEEE-754 float32.

Host -> unit commands carry a sequence number that the answer echoes; the unit's own frames (samples,
events) carry seq 0."""

from __future__ import annotations

import binascii
import functools
import struct
from dataclasses import dataclass, fields
from enum import IntEnum, IntFlag

import numpy as np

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


# Sample blocks: a header, then `count` records of the content's fields, in RAW, CAL, EULER order.
SAMPLES_HEADER = struct.Struct("<IBBB")  # first tick, tick step, count, content
_PARTS = {
    Content.RAW: [("ax_raw", "<i2"), ("ay_raw", "<i2"), ("az_raw", "<i2"), ("gx_raw", "<i2"),
                  ("gy_raw", "<i2"), ("temp_raw", "<i2")],
    Content.CAL: [("ax", "<f4"), ("ay", "<f4"), ("az", "<f4"), ("gx", "<f4"), ("gy", "<f4")],
    Content.EULER: [("roll", "<f4"), ("pitch", "<f4")],
}


@functools.cache
def sample_dtype(content: int) -> np.dtype:
    parts: list[tuple[str, str]] = []
    for flag in (Content.RAW, Content.CAL, Content.EULER):
        if content & flag:
            parts += _PARTS[flag]
    return np.dtype(parts)


def max_block(content: int) -> int:
    from station.protocol.framing import MAX_PAYLOAD

    return min(255, (MAX_PAYLOAD - SAMPLES_HEADER.size) // max(1, sample_dtype(content).itemsize))


@dataclass(frozen=True, slots=True)
class SampleBlock:
    first_tick: int
    tick_step: int
    content: int
    records: np.ndarray  # structured, dtype sample_dtype(content)

    def pack(self) -> bytes:
        recs = np.ascontiguousarray(self.records, dtype=sample_dtype(self.content))
        return SAMPLES_HEADER.pack(self.first_tick, self.tick_step, len(recs), self.content) + recs.tobytes()

    @classmethod
    def unpack(cls, payload: bytes) -> SampleBlock:
        if len(payload) < SAMPLES_HEADER.size:
            raise MessageError(f"SAMPLES: {len(payload)} bytes is shorter than its header")
        first, step, count, content = SAMPLES_HEADER.unpack_from(payload)
        if content == 0 or content & ~int(Content.RAW | Content.CAL | Content.EULER):
            raise MessageError(f"SAMPLES: bad content mask {content:#x}")
        dt = sample_dtype(content)
        body = payload[SAMPLES_HEADER.size :]
        if len(body) != count * dt.itemsize:
            raise MessageError(f"SAMPLES: {count} records need {count * dt.itemsize} bytes, got {len(body)}")
        return cls(first, step, content, np.frombuffer(body, dtype=dt))

    @property
    def ticks(self) -> np.ndarray:
        return self.first_tick + self.tick_step * np.arange(len(self.records), dtype=np.int64)


@dataclass(frozen=True, slots=True)
class SampleRun:
    """Consecutive SAMPLES blocks of one layout (content, tick step, records per block), decoded together."""

    tick_step: int
    content: int
    count: int  # records per block
    first_ticks: np.ndarray  # u32 per block, as on the wire
    records: np.ndarray  # all blocks' records, oldest first, dtype sample_dtype(content)

    def blocks(self) -> list[SampleBlock]:
        c = self.count
        return [SampleBlock(int(t), self.tick_step, self.content, self.records[i * c : (i + 1) * c])
                for i, t in enumerate(self.first_ticks.tolist())]


_ALL_CONTENT = int(Content.RAW | Content.CAL | Content.EULER)


@functools.cache
def _block_dtype(content: int, count: int) -> np.dtype:
    return np.dtype([("first_tick", "<u4"), ("tick_step", "u1"), ("count", "u1"), ("content", "u1"),
                     ("records", sample_dtype(content), (count,))])


def decode_samples(payloads: list[bytes]) -> tuple[list[SampleRun], list[tuple[bytes, MessageError]]]:
    """SAMPLES payloads, in arrival order -> runs, and the payloads that do not decode with their error.

    Consecutive payloads with the same length and the same step, count and content bytes are one run, read
    with one `np.frombuffer` over their concatenation: a stream costs one numpy pass per read rather than a
    decode per frame. `SampleBlock.unpack` accepts and rejects exactly the same payloads."""
    runs: list[SampleRun] = []
    bad: list[tuple[bytes, MessageError]] = []
    i, n = 0, len(payloads)
    while i < n:
        p = payloads[i]
        size, key = len(p), p[4:7]
        j = i + 1
        while j < n and len(payloads[j]) == size and payloads[j][4:7] == key:
            j += 1
        group, i = payloads[i:j], j
        if size < SAMPLES_HEADER.size:
            bad += [(g, MessageError(f"SAMPLES: {size} bytes is shorter than its header")) for g in group]
            continue
        step, count, content = key
        if content == 0 or content & ~_ALL_CONTENT:
            bad += [(g, MessageError(f"SAMPLES: bad content mask {content:#x}")) for g in group]
            continue
        dt = _block_dtype(content, count)
        if size != dt.itemsize:
            need = dt.itemsize - SAMPLES_HEADER.size
            bad += [(g, MessageError(f"SAMPLES: {count} records need {need} bytes, got {size - 7}")) for g in group]
            continue
        arr = np.frombuffer(b"".join(group), dtype=dt)
        runs.append(SampleRun(step, content, count, arr["first_tick"].copy(), arr["records"].reshape(-1)))
    return runs, bad


def encode_sample_frames(first_tick: int, tick_step: int, content: int, per_frame: int, records: np.ndarray,
                         ) -> list[bytes]:
    """Whole SAMPLES frames for consecutive records, `per_frame` each, built in one numpy pass: the same bytes
    as `encode_frame(Event.SAMPLES, 0, SampleBlock(...).pack())` per frame. `records` is (n, itemsize) uint8,
    n a multiple of per_frame; the first record's tick is `first_tick`, the next ones follow by `tick_step`."""
    return encode_sample_frames_many([first_tick], tick_step, content, per_frame, [records])[0]


def encode_sample_frames_many(first_ticks: list[int], tick_step: int, content: int, per_frame: int,
                              records: list[np.ndarray]) -> list[list[bytes]]:
    """`encode_sample_frames` for several streams of one layout (a plate's units) in one numpy pass: stream i
    starts at first_ticks[i] with records[i]; whole frames only, as there."""
    from station.protocol.framing import SYNC

    size = sample_dtype(content).itemsize
    ks = [len(r) // per_frame for r in records]
    k = sum(ks)
    if k == 0:
        return [[] for _ in records]
    length = SAMPLES_HEADER.size + per_frame * size
    total = length + 8
    f = np.empty((k, total), dtype=np.uint8)
    f[:, 0:2] = np.frombuffer(SYNC, dtype=np.uint8)
    f[:, 2:6] = np.frombuffer(struct.pack("<HBB", length, Event.SAMPLES, 0), dtype=np.uint8)
    firsts = np.concatenate([t + tick_step * per_frame * np.arange(n, dtype=np.int64)
                             for t, n in zip(first_ticks, ks, strict=True)]) & 0xFFFFFFFF
    f[:, 6:10] = firsts.astype("<u4").view(np.uint8).reshape(k, 4)
    f[:, 10:13] = (tick_step, per_frame, content)
    body = [r[: n * per_frame].reshape(n, per_frame * size) for r, n in zip(records, ks, strict=True) if n]
    f[:, 13 : total - 2] = body[0] if len(body) == 1 else np.concatenate(body)
    mv = memoryview(f).cast("B")
    crcs = [binascii.crc_hqx(mv[i * total + 2 : (i + 1) * total - 2], 0xFFFF) for i in range(k)]
    f[:, total - 2 :] = np.array(crcs, dtype="<u2").view(np.uint8).reshape(k, 2)
    wire = f.tobytes()
    out, i = [], 0
    for n in ks:
        out.append([wire[j * total : (j + 1) * total] for j in range(i, i + n)])
        i += n
    return out


def pack_u32(value: int) -> bytes:
    return struct.pack("<I", value)


def unpack_u8(payload: bytes, what: str) -> int:
    if len(payload) != 1:
        raise MessageError(f"{what}: expected 1 payload byte, got {len(payload)}")
    return payload[0]
