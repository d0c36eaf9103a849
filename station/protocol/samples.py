"""The SAMPLES event's payload: sample blocks (a header, then records of the content's fields) as numpy
structured arrays, the batch decoder the driver's reader uses and the batch encoder the simulated units use
(docs/protocol.md). The other messages are station.protocol.messages."""

from __future__ import annotations

import binascii
import functools
import struct
from dataclasses import dataclass

import numpy as np

from station.protocol.messages import Content, Event, MessageError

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


class SampleRun:
    """Consecutive SAMPLES blocks of one layout (content, tick step, records per block), decoded together. The
    blocks stay as their wire bytes, one row each (header, then records): the stream buffer copies the records
    from there into its own storage in one pass, without an array of records in between."""

    __slots__ = ("content", "count", "first_ticks", "rows", "tick_step")

    def __init__(self, tick_step: int, content: int, count: int, first_ticks: list[int], rows: np.ndarray) -> None:
        self.tick_step, self.content, self.count = tick_step, content, count  # count: records per block
        self.first_ticks = first_ticks  # u32 per block, as on the wire
        self.rows = rows  # (blocks, payload bytes) uint8

    @property
    def record_bytes(self) -> np.ndarray:
        """The records' bytes, (blocks, count, record size) uint8 (a view of the rows)."""
        size = sample_dtype(self.content).itemsize
        return self.rows[:, SAMPLES_HEADER.size :].reshape(len(self.rows), self.count, size)

    @property
    def records(self) -> np.ndarray:
        """All blocks' records, oldest first, dtype sample_dtype(content) (a copy)."""
        return np.frombuffer(self.rows[:, SAMPLES_HEADER.size :].tobytes(), dtype=sample_dtype(self.content))

    def blocks(self) -> list[SampleBlock]:
        c, recs = self.count, self.records
        return [SampleBlock(t, self.tick_step, self.content, recs[i * c : (i + 1) * c])
                for i, t in enumerate(self.first_ticks)]


_ALL_CONTENT = int(Content.RAW | Content.CAL | Content.EULER)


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
        need = count * sample_dtype(content).itemsize
        if size != SAMPLES_HEADER.size + need:
            bad += [(g, MessageError(f"SAMPLES: {count} records need {need} bytes, got {size - 7}")) for g in group]
            continue
        rows = np.frombuffer(b"".join(group), dtype=np.uint8).reshape(len(group), size)
        runs.append(SampleRun(step, content, count, [int.from_bytes(g[:4], "little") for g in group], rows))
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
    # numpy's stubs declare ndarray.__buffer__ only for Python >= 3.12; the buffer protocol is there at runtime
    mv = memoryview(f).cast("B")  # type: ignore[arg-type]
    crcs = [binascii.crc_hqx(mv[i * total + 2 : (i + 1) * total - 2], 0xFFFF) for i in range(k)]
    f[:, total - 2 :] = np.array(crcs, dtype="<u2").view(np.uint8).reshape(k, 2)
    wire = f.tobytes()
    out, i = [], 0
    for n in ks:
        out.append([wire[j * total : (j + 1) * total] for j in range(i, i + n)])
        i += n
    return out
