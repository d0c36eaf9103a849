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
        self._buf += data
        out: list[Frame] = []
        buf = self._buf
        while True:
            start = buf.find(SYNC)
            if start < 0:
                # keep a trailing 0xA5: it may be the first half of a sync split across reads
                keep = 1 if buf[-1:] == SYNC[:1] else 0
                self.dropped_bytes += len(buf) - keep
                del buf[: len(buf) - keep]
                break
            if start:
                self.dropped_bytes += start
                del buf[:start]
            if len(buf) < len(SYNC) + HEADER.size:
                break
            length, ftype, seq = HEADER.unpack_from(buf, len(SYNC))
            if length > self._max_payload:
                self._skip_false_sync()
                continue
            total = OVERHEAD + length
            if len(buf) < total:
                break
            body = bytes(buf[len(SYNC) : total - 2])
            (crc,) = struct.unpack_from("<H", buf, total - 2)
            if crc != crc16(body):
                self.crc_errors += 1
                self._skip_false_sync()
                continue
            out.append(Frame(ftype, seq, body[HEADER.size :]))
            self.frames += 1
            del buf[:total]
        return out

    def _skip_false_sync(self) -> None:
        self.dropped_bytes += 1
        del self._buf[:1]

    @property
    def buffered(self) -> int:
        return len(self._buf)
