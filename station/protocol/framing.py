"""Frames: `A5 5A | LEN u16 LE | TYPE u8 | SEQ u8 | PAYLOAD (LEN bytes) | CRC16 u16 LE`.

The CRC is CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) over LEN, TYPE, SEQ and PAYLOAD. The parser
resynchronises after garbage: a frame that fails its CRC costs one byte, and the search for the next sync
starts right after the false sync, so a valid frame hidden behind junk is never lost."""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass

SYNC = b"\xa5\x5a"
HEADER = struct.Struct("<HBB")  # length, type, seq
_CRC = struct.Struct("<H")
MAX_PAYLOAD = 1024
OVERHEAD = len(SYNC) + HEADER.size + 2


def crc16(data: bytes) -> int:
    return binascii.crc_hqx(data, 0xFFFF)


@dataclass(frozen=True, slots=True)
class Frame:
    type: int
    seq: int
    payload: bytes = b""


def encode_frame(ftype: int, seq: int, payload: bytes = b"") -> bytes:
    if not 0 <= ftype <= 0xFF or not 0 <= seq <= 0xFF:
        raise ValueError(f"type and seq must be bytes, got type={ftype!r} seq={seq!r}")
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes exceeds the maximum of {MAX_PAYLOAD}")
    body = HEADER.pack(len(payload), ftype, seq) + payload
    return SYNC + body + struct.pack("<H", crc16(body))


class FrameParser:
    """Incremental decoder. `feed(data)` returns the complete, CRC-valid frames found so far.

    Counters tell how healthy the link is: `crc_errors` (frames that failed their check), `dropped_bytes`
    (bytes skipped while hunting for a sync), `frames` (good frames)."""

    def __init__(self, max_payload: int = MAX_PAYLOAD) -> None:
        self._buf = bytearray()
        self._max_payload = max_payload
        self.frames = 0
        self.crc_errors = 0
        self.dropped_bytes = 0

    def feed(self, data: bytes) -> list[Frame]:
        return self.feed_split(data)[0]

    def feed_split(self, data: bytes, split_type: int | None = None) -> tuple[list[Frame], list[bytes]]:
        """`feed`, with the payloads of the unit's own frames of `split_type` (seq 0) apart, in arrival order, as
        bytes: a stream's sample frames then decode in one numpy pass instead of one Frame each.

        The buffer is scanned by index and cut once per call (cutting it per frame moved the whole rest of a
        large read each time)."""
        self._buf += data
        out: list[Frame] = []
        split: list[bytes] = []
        buf = self._buf
        mv = memoryview(buf)
        pos, end = 0, len(buf)
        n_sync, head = len(SYNC), len(SYNC) + HEADER.size
        try:
            while True:
                start = buf.find(SYNC, pos)
                if start < 0:
                    # keep a trailing 0xA5: it may be the first half of a sync split across reads
                    keep = 1 if end > pos and buf[end - 1] == SYNC[0] else 0
                    self.dropped_bytes += end - pos - keep
                    pos = end - keep
                    break
                self.dropped_bytes += start - pos
                pos = start
                if end - pos < head:
                    break
                length, ftype, seq = HEADER.unpack_from(buf, pos + n_sync)
                if length > self._max_payload:
                    self.dropped_bytes += 1  # a false sync: move on by one byte
                    pos += 1
                    continue
                total = OVERHEAD + length
                if end - pos < total:
                    break
                (crc,) = _CRC.unpack_from(buf, pos + total - 2)
                if crc != binascii.crc_hqx(mv[pos + n_sync : pos + total - 2], 0xFFFF):
                    self.crc_errors += 1
                    self.dropped_bytes += 1
                    pos += 1
                    continue
                payload = bytes(mv[pos + head : pos + total - 2])
                if ftype == split_type and seq == 0:
                    split.append(payload)
                else:
                    out.append(Frame(ftype, seq, payload))
                self.frames += 1
                pos += total
        finally:
            mv.release()
            del buf[:pos]
        return out, split

    @property
    def buffered(self) -> int:
        return len(self._buf)
