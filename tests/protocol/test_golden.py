"""The golden wire vectors: encoding gives the frozen bytes, decoding the frozen bytes gives the message back,
and docs/protocol.md shows exactly these dumps."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from station.protocol.framing import Frame, FrameParser, encode_frame
from station.protocol.messages import CalData, CalResultEvent, Event, Identity, NakInfo, Resp, Status, StreamStart
from station.protocol.samples import SampleBlock
from tests.protocol.gen_golden import dump
from tests.protocol.golden import VECTORS, Golden

DOC = Path(__file__).resolve().parents[2] / "docs" / "protocol.md"


def _decode(g: Golden, payload: bytes) -> object:
    kinds = {Resp.IDENTITY: Identity, Event.BOOT: Identity, Resp.STATUS: Status, Resp.CAL_DATA: CalData,
             Resp.NAK: NakInfo, Event.CAL_RESULT: CalResultEvent, Event.SAMPLES: SampleBlock}
    if g.ftype in kinds:
        return kinds[g.ftype].unpack(payload)
    if g.name == "stream_start":
        return StreamStart.unpack(payload)
    return payload


def _same(a: object, b: object) -> bool:
    if isinstance(a, SampleBlock):
        assert isinstance(b, SampleBlock)
        return (a.first_tick, a.tick_step, a.content) == (b.first_tick, b.tick_step, b.content) and \
            a.records.dtype == b.records.dtype and np.array_equal(a.records, b.records)
    return a == b


@pytest.mark.parametrize("g", VECTORS, ids=lambda g: g.name)
def test_encode_matches_golden(g: Golden) -> None:
    assert encode_frame(g.ftype, g.seq, g.payload).hex() == g.hex


@pytest.mark.parametrize("g", VECTORS, ids=lambda g: g.name)
def test_decode_golden(g: Golden) -> None:
    parser = FrameParser()
    frames = parser.feed(g.wire)
    assert frames == [Frame(g.ftype, g.seq, frames[0].payload)]
    assert _same(_decode(g, frames[0].payload), g.message)
    assert (parser.crc_errors, parser.dropped_bytes, parser.buffered) == (0, 0, 0)


def test_all_golden_frames_back_to_back() -> None:
    stream = b"".join(g.wire for g in VECTORS)
    frames = FrameParser().feed(stream)
    assert [(f.type, f.seq) for f in frames] == [(g.ftype, g.seq) for g in VECTORS]


@pytest.mark.parametrize("g", VECTORS, ids=lambda g: g.name)
def test_doc_shows_the_golden_dump(g: Golden) -> None:
    assert dump(g) in DOC.read_text(encoding="utf-8"), f"docs/protocol.md lacks the current dump of {g.name}"
