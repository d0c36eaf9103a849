"""FrameParser: splits, garbage, corruption, oversized lengths, false syncs, and the exact bound on how long a
garbage tail can hold back the valid frames behind it (docs/protocol.md section 11)."""

from __future__ import annotations

import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from station.protocol.framing import MAX_PAYLOAD, OVERHEAD, SYNC, Frame, FrameParser, encode_frame
from tests.protocol.golden import VECTORS

pytestmark = pytest.mark.timeout(120)

FRAMES = [Frame(g.ftype, g.seq, g.wire[6:-2]) for g in VECTORS]  # from the frozen bytes, not the codec
STREAM = b"".join(g.wire for g in VECTORS)
# the most bytes after a garbage tail that a false partial header `A5 5A lo hi` can hold back
HOLD_MAX = MAX_PAYLOAD + OVERHEAD - 4


def _feed_all(parser: FrameParser, chunks: list[bytes]) -> list[Frame]:
    out: list[Frame] = []
    for c in chunks:
        out += parser.feed(c)
    return out


def test_split_at_every_byte_boundary() -> None:
    for cut in range(1, len(STREAM)):
        p = FrameParser()
        assert _feed_all(p, [STREAM[:cut], STREAM[cut:]]) == FRAMES, cut
        assert p.crc_errors == p.dropped_bytes == p.buffered == 0


def test_byte_by_byte() -> None:
    p = FrameParser()
    assert _feed_all(p, [bytes([b]) for b in STREAM]) == FRAMES
    assert p.frames == len(FRAMES)


def test_garbage_before_and_between_frames() -> None:
    junk = [b"\x00\x01\xff", b"\xa5", b"hello", b"\x5a\x5a\xa5\xa5", b"\xa5" * 7]
    data = b"".join(j + f for j, f in zip(junk * 4, (g.wire for g in VECTORS), strict=False))
    data += b"".join(g.wire for g in VECTORS[len(junk) * 4 :])
    p = FrameParser()
    assert p.feed(data) == FRAMES
    assert p.dropped_bytes > 0


def test_corrupted_crc_is_skipped_and_next_frame_recovered() -> None:
    a, b = VECTORS[1].wire, VECTORS[2].wire
    bad = bytearray(a)
    bad[-1] ^= 0x01
    p = FrameParser()
    assert p.feed(bytes(bad) + b) == [FRAMES[2]]
    assert p.crc_errors == 1


def test_corrupted_payload_byte_every_position() -> None:
    a, b = VECTORS[3].wire, VECTORS[4].wire
    for i in range(len(SYNC) + 2, len(a)):  # every byte after the length field
        bad = bytearray(a)
        bad[i] ^= 0x40
        p = FrameParser()
        assert p.feed(bytes(bad) + b) == [FRAMES[4]], i


def test_oversized_length_recovered_at_once() -> None:
    p = FrameParser()
    bogus = SYNC + (MAX_PAYLOAD + 1).to_bytes(2, "little") + b"\x01\x01"
    assert p.feed(bogus + VECTORS[0].wire) == [FRAMES[0]]
    assert p.crc_errors == 0 and p.dropped_bytes == len(bogus)


def test_false_sync_inside_garbage() -> None:
    # a sync with a small plausible length, inside junk, just before a real frame
    junk = b"\x11\x22" + SYNC + b"\x03\x00\x05\x01" + b"\x33"
    p = FrameParser()
    assert p.feed(junk + VECTORS[0].wire + VECTORS[1].wire) == FRAMES[:2]
    assert p.crc_errors >= 1


def test_false_partial_header_holds_frames_back_by_exactly_its_length() -> None:
    # garbage ending in `A5 5A lo hi` with LEN = 1024: the parser can only reject it after LEN + 8 bytes from
    # its sync, i.e. LEN + 4 bytes after the garbage; until then the frame behind it is held, not lost
    length = MAX_PAYLOAD
    p = FrameParser()
    frame = VECTORS[0].wire
    assert p.feed(b"\x99" + SYNC + length.to_bytes(2, "little")) == []
    assert p.feed(frame) == []
    filler = b"\x00" * (length + 4 - len(frame) - 1)
    assert p.feed(filler) == []
    assert p.buffered == len(SYNC) + 2 + len(frame) + len(filler)
    assert p.feed(b"\x00") == [FRAMES[0]]  # the last byte of the false frame arrives: rejected, frame out
    assert p.crc_errors == 1
    assert length + 4 == HOLD_MAX


def test_length_straddling_into_next_frame_is_rejected_at_once() -> None:
    for tail in (SYNC, SYNC + b"\x10"):
        p = FrameParser()
        assert p.feed(tail + VECTORS[0].wire) == [FRAMES[0]], tail


_frames = st.lists(st.builds(Frame, st.integers(0, 255), st.integers(0, 255), st.binary(max_size=64)),
                   min_size=1, max_size=6)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.binary(max_size=4096), chunk=st.integers(1, 700))
def test_random_bytes_never_crash_or_hang(data: bytes, chunk: int) -> None:
    p = FrameParser()
    t0 = time.perf_counter()
    for i in range(0, len(data), chunk):
        for f in p.feed(data[i : i + chunk]):
            assert len(f.payload) <= MAX_PAYLOAD
    assert time.perf_counter() - t0 < 2.0
    assert p.buffered < OVERHEAD + MAX_PAYLOAD  # never more than one pending frame
    assert p.dropped_bytes <= len(data)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(garbage=st.binary(max_size=300), cut=st.integers(0, 60),
       plant=st.one_of(st.none(), st.integers(0, MAX_PAYLOAD)), frames=_frames, chunk=st.integers(1, 500))
def test_frames_after_garbage_are_recovered(garbage: bytes, cut: int, plant: int | None, frames: list[Frame],
                                            chunk: int) -> None:
    garbage += STREAM[:cut]  # a truncated real frame is garbage too, and its header is plausible
    if plant is not None:  # the adversarial tail: a false partial header with a long, legal length
        garbage += SYNC + plant.to_bytes(2, "little")
    wires = [encode_frame(f.type, f.seq, f.payload) for f in frames]
    # append copies until more than HOLD_MAX bytes follow the garbage: then recovery must have happened
    ours: list[Frame] = []
    starts: list[int] = []
    tail = b""
    while len(tail) <= HOLD_MAX + max(len(w) for w in wires):
        for f, w in zip(frames, wires, strict=True):
            starts.append(len(tail))
            ours.append(f)
            tail += w
    data = garbage + tail
    p = FrameParser()
    out = _feed_all(p, [data[i : i + chunk] for i in range(0, len(data), chunk)])
    if out[-len(ours):] == ours:
        return
    # the only way to lose a frame: a false frame in the garbage passed its CRC by chance (2^-16 per false
    # sync) and swallowed bytes; it can reach at most HOLD_MAX bytes past the garbage
    bogus = [f for f in out if f not in ours]
    assert bogus, "a valid frame was lost without a CRC collision"
    late = [f for f, s in zip(ours, starts, strict=True) if s >= HOLD_MAX]
    assert out[-len(late):] == late
