"""Many MCAP messages of one channel at once, byte for byte what `Writer.add_message` writes one by one.

The mcap writer spends ~10 µs of Python per message (a Message object, five struct.pack calls, two seeks in
its record buffer, the statistics and the chunk's index); the recorder's plot channel and per-sample topics
write tens of thousands of small messages a run. Here one struct.pack per message goes straight into the
open chunk, with the same statistics, index entries and chunk boundaries. It reaches into the writer's
private state, which is why mcap is pinned (pyproject.toml) and why a writer that does not look like the
version this was written for (1.6) falls back to add_message; tests/analysis/test_mcap_fast.py compares the
files of the two paths."""

from __future__ import annotations

import struct

from mcap.records import MessageIndex
from mcap.writer import Writer

_MESSAGE = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log time, publish time
_OPCODE_MESSAGE = 0x05
_HEAD = 2 + 4 + 8 + 8  # the record's fields before its data


def add_messages(w: Writer, channel_id: int, times_ns: list[int], datas: list[bytes]) -> None:
    """Add messages (log time = publish time = times_ns[i], sequence 0) to channel `channel_id`."""
    stats = getattr(w, "_Writer__statistics", None)
    chunk = getattr(w, "_Writer__chunk_builder", None)
    size = getattr(w, "_Writer__chunk_size", None)
    buf = getattr(getattr(chunk, "record_writer", None), "_buffer", None)
    if stats is None or chunk is None or size is None or buf is None:
        for t, d in zip(times_ns, datas, strict=True):
            w.add_message(channel_id, t, d, t)
        return
    pack, counts = _MESSAGE.pack, stats.channel_message_counts
    for t, d in zip(times_ns, datas, strict=True):
        stats.message_start_time = t if stats.message_count == 0 else min(t, stats.message_start_time)
        stats.message_end_time = max(t, stats.message_end_time)
        counts[channel_id] += 1
        stats.message_count += 1
        chunk.message_start_time = t if chunk.num_messages == 0 else min(chunk.message_start_time, t)
        chunk.message_end_time = max(chunk.message_end_time, t)
        index = chunk.message_indices.get(channel_id)
        if not index:
            index = chunk.message_indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
        index.records.append((t, buf.tell()))
        chunk.num_messages += 1
        buf.write(pack(_OPCODE_MESSAGE, _HEAD + len(d), channel_id, 0, t, t))
        buf.write(d)
        if buf.tell() > size:  # Writer.__maybe_finalize_chunk: the chunk builder's count is its buffer's size
            w._Writer__finalize_chunk()  # type: ignore[attr-defined]  # mcap 1.6's name-mangled method
            buf = chunk.record_writer._buffer  # the builder starts a fresh buffer
