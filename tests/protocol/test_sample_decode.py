"""The whole-buffer sample path against the per-frame one: `FrameParser.feed_split` + `decode_samples` +
`StreamBuffer.append_run` must give exactly what `feed` + `SampleBlock.unpack` + `StreamBuffer.append` give, on
valid streams and on streams with a corrupted byte, a CRC error or a truncated frame (resync, counted as
errors, nothing lost beyond the bad frame); `encode_sample_frames` must give `encode_frame`'s bytes."""

from __future__ import annotations

import numpy as np
import pytest

from station.devices.stream_buffer import StreamBuffer
from station.protocol.framing import Frame, FrameParser, encode_frame
from station.protocol.messages import Event, MessageError, Resp
from station.protocol.samples import SampleBlock, decode_samples, encode_sample_frames, sample_dtype

pytestmark = pytest.mark.timeout(120)
WRAP = 1 << 32


def _records(rng: np.random.Generator, content: int, n: int) -> np.ndarray:
    dt = sample_dtype(content)
    return np.frombuffer(rng.integers(0, 256, n * dt.itemsize, dtype=np.uint8).tobytes(), dtype=dt)


def _stream(rng: np.random.Generator, frames: int = 60) -> tuple[bytes, list[bytes]]:
    """A unit's byte stream: runs of sample frames (content, step and block size changing now and then, ticks
    through the u32 wrap, an occasional lost frame), with answers and events between them."""
    wire, units = [], []
    tick, content, step, count = WRAP - 137, 7, 1, 10
    for _ in range(frames):
        r = rng.random()
        if r < 0.08:
            content, step, count = int(rng.integers(1, 8)), int(rng.choice([1, 2, 5])), int(rng.integers(1, 12))
        if r < 0.15:
            f = encode_frame(Resp.ACK, int(rng.integers(1, 256)), b"\x05")
        elif r < 0.18:
            tick += step * count  # a frame the unit never sent: a gap
            continue
        else:
            f = encode_frame(Event.SAMPLES, 0, SampleBlock(tick % WRAP, step, content,
                                                           _records(rng, content, count)).pack())
            tick += step * count
        wire.append(f)
        units.append(f)
    return b"".join(wire), units


def _chunks(rng: np.random.Generator, data: bytes) -> list[bytes]:
    cuts = np.sort(rng.integers(0, len(data), int(rng.integers(1, 40))))
    return [data[a:b] for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(data)], strict=True)]


def _per_frame(chunks: list[bytes]) -> tuple[list[Frame], StreamBuffer, FrameParser, int]:
    p, buf, frames, errors = FrameParser(), StreamBuffer(60), [], 0
    for c in chunks:
        for f in p.feed(c):
            if f.type == Event.SAMPLES and f.seq == 0:
                try:
                    buf.append(SampleBlock.unpack(f.payload))
                except MessageError:
                    errors += 1
            else:
                frames.append(f)
    return frames, buf, p, errors


def _whole_buffer(chunks: list[bytes]) -> tuple[list[Frame], StreamBuffer, FrameParser, int]:
    p, buf, frames, errors = FrameParser(), StreamBuffer(60), [], 0
    for c in chunks:
        got, samples = p.feed_split(c, Event.SAMPLES)
        frames += got
        runs, bad = decode_samples(samples)
        for run in runs:
            buf.append_run(run)
        errors += len(bad)
    return frames, buf, p, errors


def _same(a, b) -> None:
    fa, ba, pa, ea = a
    fb, bb, pb, eb = b
    assert fa == fb and ea == eb
    assert (pa.frames, pa.crc_errors, pa.dropped_bytes, pa.buffered) == \
        (pb.frames, pb.crc_errors, pb.dropped_bytes, pb.buffered)
    keys = ("blocks", "records", "missing", "gap_events", "stale", "evicted", "last_tick", "content")
    assert {k: getattr(ba, k) for k in keys} == {k: getattr(bb, k) for k in keys}
    ra, rb = ba.since(-(1 << 40)), bb.since(-(1 << 40))
    assert ra.dtype == rb.dtype and ra.tobytes() == rb.tobytes()


@pytest.mark.parametrize("seed", range(25))
def test_valid_streams_decode_the_same(seed: int) -> None:
    rng = np.random.default_rng(seed)
    data, _ = _stream(rng)
    whole = _whole_buffer(_chunks(rng, data))
    _same(whole, _per_frame(_chunks(rng, data)))
    assert whole[2].crc_errors == 0 and whole[1].records > 0


@pytest.mark.parametrize("seed", range(25))
@pytest.mark.parametrize("damage", ["flip", "crc", "truncate"])
def test_damaged_streams_resync_the_same_and_lose_only_the_bad_frame(seed: int, damage: str) -> None:
    rng = np.random.default_rng(1000 + seed)
    _, frames = _stream(rng)
    bad = int(rng.integers(1, len(frames) - 1))
    f = bytearray(frames[bad])
    if damage == "flip":
        f[int(rng.integers(6, len(f) - 2))] ^= 0x5A  # a payload byte
    elif damage == "crc":
        f[-1] ^= 0x01
    else:
        f = f[: int(rng.integers(3, len(f) - 1))]  # cut short: the next frame follows at once
    data = b"".join(frames[:bad]) + bytes(f) + b"".join(frames[bad + 1 :])
    whole = _whole_buffer(_chunks(rng, data))
    _same(whole, _per_frame(_chunks(rng, data)))
    assert whole[2].crc_errors + whole[2].dropped_bytes >= 1  # counted as an error (a cut header: as junk)
    intact = FrameParser()
    good = intact.feed(b"".join(frames[:bad] + frames[bad + 1 :]))
    # nothing lost beyond the bad frame: every other frame came through
    assert whole[2].frames == len(good) and intact.frames == len(frames) - 1


def test_payloads_that_do_not_decode_are_refused_alike() -> None:
    rng = np.random.default_rng(5)
    good = SampleBlock(10, 1, 7, _records(rng, 7, 3)).pack()
    payloads = [good, good[:5], good[:-1], good[:6] + b"\x08" + good[7:], good[:6] + b"\x00" + good[7:], good]
    runs, bad = decode_samples(payloads)
    for p, _ in bad:
        with pytest.raises(MessageError):
            SampleBlock.unpack(p)
    assert len(bad) == 4 and sum(len(r.first_ticks) for r in runs) == 2
    assert [b.pack() for r in runs for b in r.blocks()] == [good, good]


def test_append_run_takes_stale_overlapping_and_restarted_blocks_like_append() -> None:
    rng = np.random.default_rng(9)
    blocks = [(100, 10), (110, 10), (105, 10), (95, 3), (200, 10), (WRAP - 5, 10), (5, 10), (30, 10)]
    a, b = StreamBuffer(60), StreamBuffer(60)
    for first, n in blocks:
        payload = SampleBlock(first % WRAP, 1, 1, _records(rng, 1, n)).pack()
        a.append(SampleBlock.unpack(payload))
        runs, _ = decode_samples([payload, payload])  # the same block twice: the second is all stale
        for run in runs:
            b.append_run(run)
        a.append(SampleBlock.unpack(payload))
    keys = ("blocks", "records", "missing", "gap_events", "stale", "last_tick")
    assert {k: getattr(a, k) for k in keys} == {k: getattr(b, k) for k in keys}
    assert a.since(-(1 << 40)).tobytes() == b.since(-(1 << 40)).tobytes()


@pytest.mark.parametrize("content", range(1, 8))
def test_numpy_frame_encoder_gives_encode_frames_bytes(content: int) -> None:
    rng = np.random.default_rng(content)
    rec = _records(rng, content, 30)
    raw = rec.view(np.uint8).reshape(30, -1)
    for per_frame, step, first in ((10, 1, WRAP - 25), (3, 5, 7), (1, 2, 0), (25, 1, 1)):
        k = 30 // per_frame
        want = [encode_frame(Event.SAMPLES, 0, SampleBlock((first + i * per_frame * step) % WRAP, step, content,
                                                           rec[i * per_frame : (i + 1) * per_frame]).pack())
                for i in range(k)]
        assert encode_sample_frames(first, step, content, per_frame, raw[: k * per_frame]) == want
