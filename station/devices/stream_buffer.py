"""The last N seconds of a unit's sample stream, as one structured numpy array with a `tick` field, with
continuity bookkeeping (missing ticks) for the link statistics."""

from __future__ import annotations

import functools
import itertools
import logging

import numpy as np

from station.protocol.messages import TICK_HZ
from station.protocol.samples import SampleBlock, SampleRun, sample_dtype

log = logging.getLogger(__name__)
_WRAP = 1 << 32  # ticks are u32 on the wire
_MIN_ALLOC = 4096


@functools.cache
def tick_dtype(content: int) -> np.dtype:
    return np.dtype([("tick", "<i8"), *sample_dtype(content).descr])


def _with_ticks(ticks: np.ndarray, recs: np.ndarray, content: int) -> np.ndarray:
    n, dt = len(ticks), tick_dtype(content)
    rec = np.empty(n, dtype=dt)
    rec["tick"] = ticks
    # the records' bytes in one copy: tick_dtype is the tick then the wire record, both packed (a copy per
    # field, or a structured assignment, cost several times more)
    raw = np.ascontiguousarray(recs, dtype=sample_dtype(content)).view(np.uint8).reshape(n, -1)
    rec.view(np.uint8).reshape(n, dt.itemsize)[:, 8:] = raw
    return rec


def concat_records(chunks: list[np.ndarray]) -> np.ndarray:
    """np.concatenate of structured arrays, the same result; arrays of one dtype are joined as bytes, because
    numpy promotes structured dtypes field by field, in Python, for every array it joins (a run's stream is
    thousands of 20 ms chunks)."""
    if len(chunks) == 1:
        return chunks[0]
    dt = chunks[0].dtype
    if dt.names is None or any(c.dtype != dt or c.ndim != 1 for c in chunks):
        return np.concatenate(chunks)
    out = np.empty(sum(len(c) for c in chunks), dtype=dt)
    if len(out):
        np.concatenate([np.ascontiguousarray(c).view(np.uint8) for c in chunks], out=out.view(np.uint8))
    return out


class StreamBuffer:
    """Decoded SAMPLES blocks, oldest first, at most `max_seconds` of records at the unit's full 500 Hz.

    Ticks are unwrapped to int64 (the wire's u32 wraps after ~99 days); `unwrap()` maps a u32 tick from a
    STATUS or CAL_RESULT into the same scale. Storage grows on demand up to twice the capacity and is then
    compacted in place, so appending is amortised O(1) and the live records are always one contiguous slice
    (what `np.searchsorted` needs)."""

    def __init__(self, max_seconds: float = 600.0) -> None:
        self.capacity = max(1, int(max_seconds * TICK_HZ))
        self._data: np.ndarray | None = None
        self._ticks: np.ndarray = np.zeros(0)  # views of _data (_alloc): its tick field
        self._rows: np.ndarray = np.zeros((0, 0), dtype=np.uint8)  # and its records as rows of bytes
        self._lo = self._hi = 0
        self.content: int | None = None
        self.last_tick: int | None = None
        self._step: int | None = None
        self._continuous = False
        self.blocks = 0
        self.records = 0
        self.missing = 0  # records that should have arrived between blocks and did not
        self.gap_events = 0
        self.stale = 0  # records at or before the last tick, dropped
        self.evicted = 0

    def __len__(self) -> int:
        return self._hi - self._lo

    def restart(self) -> None:
        """A new stream starts: the next block begins a new run, so the pause before it is no gap."""
        self._continuous = False

    def clear(self) -> None:
        self._data, self._lo, self._hi, self.content = None, 0, 0, None
        self._ticks, self._rows = np.zeros(0), np.zeros((0, 0), dtype=np.uint8)  # let the old storage go
        self._continuous = False

    def unwrap(self, tick32: int) -> int:
        """The unwrapped tick nearest to the latest one for a u32 tick read off the wire."""
        if self.last_tick is None:
            return tick32 % _WRAP
        ref = self.last_tick
        t = (ref - (ref % _WRAP)) + (tick32 % _WRAP)
        if t - ref > _WRAP // 2:
            t -= _WRAP
        elif ref - t > _WRAP // 2:
            t += _WRAP
        return t

    def append(self, block: SampleBlock) -> None:
        n = len(block.records)
        self.blocks += 1
        if n == 0:
            return
        first = self.unwrap(block.first_tick)
        ticks = first + block.tick_step * np.arange(n, dtype=np.int64)
        if self.content is not None and block.content != self.content:
            log.info("stream content changed %#x -> %#x: buffer cleared", self.content, block.content)
            self.clear()
        if self.last_tick is not None and ticks[0] <= self.last_tick:
            keep = ticks > self.last_tick
            self.stale += int(n - keep.sum())
            ticks, recs = ticks[keep], block.records[keep]
            if not len(ticks):
                return
        else:
            recs = block.records
        if self._continuous and self._step == block.tick_step and self.last_tick is not None:
            missing = (int(ticks[0]) - self.last_tick) // block.tick_step - 1
            if missing > 0:
                self.missing += missing
                self.gap_events += 1
        self._step, self._continuous, self.content = block.tick_step, True, block.content
        self.last_tick = int(ticks[-1])
        self.records += len(ticks)
        self._store(_with_ticks(ticks, recs, block.content))

    def append_run(self, run: SampleRun) -> None:
        """Several blocks at once, exactly as `append` of each in turn would take them: the records go in with
        one copy, and the block bookkeeping is on plain ints (a read holds a few blocks: numpy calls on arrays
        that short cost more than they save). Runs whose ticks do not simply increase take the per-block path."""
        c, step = run.count, run.tick_step
        firsts = run.first_ticks
        if not firsts:
            return
        start = self.unwrap(firsts[0])
        careful = c == 0 or step == 0 or (self.content is not None and run.content != self.content) or (
            self.last_tick is not None and start <= self.last_tick)
        starts, inner_missing, inner_events = [start], 0, 0
        for a, b in itertools.pairwise(firsts):
            if careful:
                break
            d = (b - a) % _WRAP  # u32 on the wire: a block's start relative to the one before
            if d > _WRAP // 2 or d < c * step:
                careful = True  # overlapping or reordered
                break
            if (gap := d // step - c) > 0:
                inner_missing, inner_events = inner_missing + gap, inner_events + 1
            starts.append(starts[-1] + d)
        if careful or len(firsts) * c > self.capacity:
            for block in run.blocks():
                self.append(block)
            return
        self.blocks += len(firsts)
        # gaps: before the run (as append counts them), then between its blocks
        if self._continuous and self._step == step and self.last_tick is not None:
            missing = (start - self.last_tick) // step - 1
            if missing > 0:
                self.missing += missing
                self.gap_events += 1
        self.missing += inner_missing
        self.gap_events += inner_events
        n = len(firsts) * c
        if inner_events:
            offsets = np.arange(0, c * step, step, dtype=np.int64)
            ticks = np.add.outer(np.array(starts, dtype=np.int64), offsets).reshape(-1)
        else:
            ticks = np.arange(start, start + n * step, step, dtype=np.int64)
        self._step, self._continuous, self.content = step, True, run.content
        self.last_tick = starts[-1] + (c - 1) * step
        self.records += n
        # the ticks, then the records' bytes straight from the wire rows: one copy each, no array in between
        hi = self._room(n, tick_dtype(run.content))
        self._ticks[hi : hi + n] = ticks
        self._rows[hi : hi + n, 8:].reshape(len(firsts), c, -1)[...] = run.record_bytes  # a view: splits axis 0
        self._commit(n)

    def _store(self, rec: np.ndarray) -> None:
        if len(rec) > self.capacity:
            self.evicted += len(rec) - self.capacity
            rec = rec[-self.capacity :]
        n = len(rec)
        hi = self._room(n, rec.dtype)
        self._rows[hi : hi + n] = rec.view(np.uint8).reshape(n, rec.dtype.itemsize)  # bytes: see _copy
        self._commit(n)

    def _room(self, n: int, dtype: np.dtype) -> int:
        """Where n (<= capacity) records of `dtype` go next: the storage grown or compacted for them."""
        if self._data is None or self._data.dtype != dtype:
            self._alloc(np.empty(max(_MIN_ALLOC, 2 * n), dtype=dtype), 0)
        assert self._data is not None
        if self._hi + n > len(self._data):
            keep = min(self._hi - self._lo, self.capacity - n)
            self.evicted += self._hi - self._lo - keep
            size = len(self._data)
            if size < 2 * self.capacity:  # still growing: double, up to twice the capacity
                size = min(2 * self.capacity, max(2 * size, 2 * (keep + n)))
            fresh = np.empty(size, dtype=dtype) if size != len(self._data) else self._data
            fresh[:keep] = self._data[self._hi - keep : self._hi]
            self._alloc(fresh, keep)
        return self._hi

    def _alloc(self, data: np.ndarray, live: int) -> None:
        # views of the storage made once, not per append: its ticks, and its records as rows of bytes
        self._data, self._lo, self._hi = data, 0, live
        self._ticks = data["tick"]
        self._rows = data.view(np.uint8).reshape(len(data), data.dtype.itemsize)

    def _commit(self, n: int) -> None:
        self._hi += n
        if self._hi - self._lo > self.capacity:
            self.evicted += self._hi - self._lo - self.capacity
            self._lo = self._hi - self.capacity

    def _live(self) -> np.ndarray:
        if self._data is None:
            return np.zeros(0, dtype=tick_dtype(self.content or 1))
        return self._data[self._lo : self._hi]

    def since(self, tick: int) -> np.ndarray:
        """Records with tick >= `tick` (a copy)."""
        lo, hi = self._lo, self._hi
        return self._copy(lo + int(self._ticks[lo:hi].searchsorted(tick, side="left")), hi)

    def window(self, t0_tick: int, t1_tick: int) -> np.ndarray:
        """Records with t0_tick <= tick < t1_tick (a copy)."""
        lo, hi = self._lo, self._hi
        i0, i1 = self._ticks[lo:hi].searchsorted([t0_tick, t1_tick], side="left").tolist()
        return self._copy(lo + i0, lo + i1)

    def _copy(self, i0: int, i1: int) -> np.ndarray:
        # as bytes: numpy copies a structured array field by field, several times slower for a pump's few records
        if self._data is None:
            return self._live()
        return np.frombuffer(bytearray(self._rows[i0:i1]), dtype=self._data.dtype)

    @property
    def first_tick(self) -> int | None:
        return int(self._data[self._lo]["tick"]) if self._data is not None and len(self) else None
