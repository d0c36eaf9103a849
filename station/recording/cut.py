"""One unit's recording cut from its plate's file: that unit's topics, the plate's shared ones (the run's start
and stop, the engine's states, the steps, the gimbal) and the unit's own frames of `/io`, with the metadata,
every message with its original times, in file order. The cut is a complete MCAP of its own (summary, footer)
that `station analyze` reads like the plate's file; a `cut` metadata record names the source and its hash."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import BinaryIO

from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from station.recording.layout import CUT_METADATA, IO, RUN_START, RUN_STOP, SHARED_TOPICS, unit_of


def _keep(topic: str, serial: str) -> bool:
    return topic in (RUN_START, RUN_STOP) or topic.strip("/") in (*SHARED_TOPICS, IO) or unit_of(topic) == serial


def cut_unit(src: str | Path, serial: str, out: BinaryIO, chunk_size: int = 128 * 1024) -> int:
    """Write the unit's cut of `src` to `out`; returns the number of messages written. A truncated source (a
    crashed station's file) gives the cut of what it holds, itself finished; a file that is no MCAP at all
    raises ValueError."""
    src = Path(src)
    w = Writer(out, chunk_size=chunk_size, compression=CompressionType.ZSTD)
    w.start(profile="", library="nt-ars-station")
    schemas: dict[int, Schema] = {}
    new_schema: dict[int, int] = {}
    new_channel: dict[int, int] = {}
    io_channels: set[int] = set()
    n = records = 0
    with open(src, "rb") as f:
        try:
            for rec in StreamReader(f, record_size_limit=1 << 30).records:
                records += 1
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel) and _keep(rec.topic, serial) and rec.id not in new_channel:
                    sid = 0
                    if rec.schema_id in schemas:
                        if rec.schema_id not in new_schema:
                            s = schemas[rec.schema_id]
                            new_schema[rec.schema_id] = w.register_schema(s.name, s.encoding, s.data)
                        sid = new_schema[rec.schema_id]
                    new_channel[rec.id] = w.register_channel(rec.topic, rec.message_encoding, sid, rec.metadata)
                    if rec.topic.strip("/") == IO:
                        io_channels.add(rec.id)
                elif isinstance(rec, Metadata):
                    w.add_metadata(rec.name, dict(rec.metadata))
                elif isinstance(rec, Message) and rec.channel_id in new_channel:
                    # /io carries every unit's frames, each tagged with its serial
                    if rec.channel_id in io_channels and json.loads(rec.data).get("serial") != serial:
                        continue
                    w.add_message(new_channel[rec.channel_id], rec.log_time, rec.data, rec.publish_time,
                                  rec.sequence)
                    n += 1
        except Exception as exc:  # an unfinished file ends mid-record: the cut holds what was read
            if not records:
                raise ValueError(f"{src.name} is not an MCAP recording: {exc}") from exc
    with open(src, "rb") as f:
        digest = hashlib.file_digest(f, "sha256").hexdigest()
    w.add_metadata(CUT_METADATA, {"serial": serial, "source": src.name, "source_sha256": digest})
    w.finish()
    return n

