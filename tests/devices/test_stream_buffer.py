"""StreamBuffer: ticks, gaps, windows, bounded memory, u32 wrap."""

from __future__ import annotations

import numpy as np

from station.devices.stream_buffer import StreamBuffer
from station.protocol.messages import Content
from station.protocol.samples import SampleBlock, sample_dtype

RAW = int(Content.RAW)


def _block(first: int, n: int, step: int = 1, content: int = RAW) -> SampleBlock:
    rec = np.zeros(n, dtype=sample_dtype(content))
    rec[rec.dtype.names[0]] = (first + step * np.arange(n)) % 30000  # a recognisable value per tick
    return SampleBlock(first % (1 << 32), step, content, rec)


def test_since_and_window_with_tick_field() -> None:
    buf = StreamBuffer(10)
    for first in range(100, 200, 10):
        buf.append(_block(first, 10))
    assert len(buf) == 100 and buf.first_tick == 100 and buf.last_tick == 199
    w = buf.window(150, 160)
    assert w.dtype.names[0] == "tick" and w["tick"].tolist() == list(range(150, 160))
    assert w["ax_raw"].tolist() == list(range(150, 160))
    assert buf.since(195)["tick"].tolist() == [195, 196, 197, 198, 199]
    assert len(buf.since(500)) == 0 and len(buf.window(0, 100)) == 0
    assert buf.missing == 0


def test_since_and_window_are_writable_copies() -> None:
    # they are copied as bytes (numpy's structured copy is slow): still the caller's own array
    buf = StreamBuffer(10)
    for first in range(100, 200, 10):
        buf.append(_block(first, 10))
    for got in (buf.since(150), buf.window(150, 160)):
        assert got.flags.writeable and got.flags.c_contiguous and got.dtype == buf.since(0).dtype
        got["ax_raw"] = -1
        got["tick"] = 0
    assert buf.window(150, 160)["ax_raw"].tolist() == list(range(150, 160)) and buf.first_tick == 100


def test_gaps_are_counted_in_missing_records() -> None:
    buf = StreamBuffer(10)
    buf.append(_block(0, 10, step=5))  # ticks 0..45
    buf.append(_block(60, 10, step=5))  # 50 and 55 missing
    assert (buf.missing, buf.gap_events) == (2, 1)
    buf.restart()  # a new stream: the pause is no gap
    buf.append(_block(1000, 2, step=5))
    assert (buf.missing, buf.gap_events) == (2, 1)


def test_stale_records_dropped_and_content_change_clears() -> None:
    buf = StreamBuffer(10)
    buf.append(_block(0, 10))
    buf.append(_block(5, 10))  # 5..9 already there
    assert buf.stale == 5 and buf.last_tick == 14
    buf.append(_block(20, 3, content=int(Content.RAW | Content.EULER)))
    assert len(buf) == 3 and "roll" in buf.since(0).dtype.names


def test_memory_is_bounded() -> None:
    buf = StreamBuffer(max_seconds=1.0)  # 500 records
    for first in range(0, 100_000, 10):
        buf.append(_block(first, 10))
    assert len(buf) == buf.capacity == 500
    assert buf.first_tick == 100_000 - 500 and buf.last_tick == 99_999
    assert buf._data is not None and len(buf._data) <= max(4096, 2 * buf.capacity)
    assert buf.evicted == 100_000 - 500
    assert np.all(np.diff(buf.since(0)["tick"]) == 1)


def test_u32_wrap_is_unwrapped() -> None:
    buf = StreamBuffer(10)
    start = (1 << 32) - 10
    buf.append(_block(start, 10))
    buf.append(_block(start + 10, 10))  # wire tick wraps to 0
    ticks = buf.since(0)["tick"]
    assert ticks.tolist() == list(range(start, start + 20)) and buf.missing == 0
    assert buf.unwrap(5) == (1 << 32) + 5
