"""Payload round-trips for every message type, and rejection of payloads of the wrong size."""

from __future__ import annotations

import struct
from dataclasses import fields

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from station.protocol.framing import FrameParser, encode_frame
from station.protocol.messages import (
    CAL_FIELDS,
    MODEL_LEN,
    SERIAL_LEN,
    CalData,
    CalResultEvent,
    Content,
    Identity,
    MessageError,
    NakInfo,
    Status,
    StreamStart,
    pack_u32,
    unpack_u8,
)
from station.protocol.samples import SampleBlock, max_block, sample_dtype

pytestmark = pytest.mark.timeout(120)

_INT_RANGES = {"B": (0, 0xFF), "H": (0, 0xFFFF), "h": (-0x8000, 0x7FFF), "I": (0, 0xFFFFFFFF)}
ALL_CONTENTS = list(range(1, 8))


def _int_message(cls) -> st.SearchStrategy:
    """Any all-integer payload dataclass, with each field's range read from its struct format."""
    codes = [c for c in cls._ST.format.lstrip("<") if c.isalpha()]
    names = [f.name for f in fields(cls)]
    assert len(codes) == len(names), cls
    return st.builds(cls, **{n: st.integers(*_INT_RANGES[c]) for n, c in zip(names, codes, strict=True)})


@pytest.mark.parametrize("cls", [StreamStart, Status, CalResultEvent, NakInfo], ids=lambda c: c.__name__)
@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_int_messages_round_trip(cls, data) -> None:
    msg = data.draw(_int_message(cls))
    payload = msg.pack()
    assert len(payload) == cls._ST.size
    assert cls.unpack(payload) == msg
    with pytest.raises(MessageError):
        cls.unpack(payload + b"\x00")
    with pytest.raises(MessageError):
        cls.unpack(payload[:-1])


_printable = st.characters(min_codepoint=0x21, max_codepoint=0x7E)


@settings(max_examples=200, deadline=None)
@given(serial=st.text(_printable, max_size=SERIAL_LEN), model=st.text(_printable, max_size=MODEL_LEN),
       ver=st.tuples(*[st.integers(0, 255)] * 4), flags=st.integers(0, 0xFFFF))
def test_identity_round_trip(serial, model, ver, flags) -> None:
    ident = Identity(serial, model, *ver, flags)
    payload = ident.pack()
    assert len(payload) == SERIAL_LEN + MODEL_LEN + 6
    assert Identity.unpack(payload) == ident
    with pytest.raises(MessageError):
        Identity.unpack(payload[:-1])


_f32 = st.floats(width=32, allow_nan=False)


@settings(max_examples=100, deadline=None)
@given(source=st.integers(0, 1), data=st.data())
def test_cal_data_round_trip(source, data) -> None:
    values = {name: tuple(data.draw(st.lists(_f32, min_size=n, max_size=n))) for name, n in CAL_FIELDS}
    cal = CalData(source, values)
    payload = cal.pack()
    assert len(payload) == 1 + 4 * sum(n for _, n in CAL_FIELDS)
    assert CalData.unpack(payload) == cal
    with pytest.raises(MessageError):
        CalData.unpack(payload[:-4])


def test_cal_data_rejects_wrong_field_size() -> None:
    values = {name: (0.0,) * n for name, n in CAL_FIELDS}
    values["accel_matrix"] = (1.0,) * 8
    with pytest.raises(MessageError):
        CalData(0, values).pack()


@pytest.mark.parametrize("content", ALL_CONTENTS)
@settings(max_examples=30, deadline=None)
@given(first=st.integers(0, 0xFFFFFFFF), step=st.integers(1, 50), seed=st.integers(0, 2**32 - 1),
       count=st.integers(0, 255))
def test_sample_block_round_trip(content, first, step, seed, count) -> None:
    count = min(count, max_block(content))
    dt = sample_dtype(content)
    raw = np.random.default_rng(seed).integers(0, 256, count * dt.itemsize, dtype=np.uint8).tobytes()
    recs = np.frombuffer(raw, dtype=dt)  # arbitrary bit patterns, NaNs included: compare bytes
    block = SampleBlock(first, step, content, recs)
    payload = block.pack()
    back = SampleBlock.unpack(payload)
    assert (back.first_tick, back.tick_step, back.content) == (first, step, content)
    assert back.records.dtype == dt and back.records.tobytes() == raw
    assert len(encode_frame(0xC0, 0, payload)) <= 1032  # max_block keeps a full block inside one frame
    assert back.ticks.tolist() == [first + step * i for i in range(count)]
    frames = FrameParser().feed(encode_frame(0xC0, 0, payload))
    assert SampleBlock.unpack(frames[0].payload).records.tobytes() == raw


def test_sample_record_sizes() -> None:
    sizes = {c: sample_dtype(c).itemsize for c in ALL_CONTENTS}
    assert sizes == {1: 12, 2: 20, 3: 32, 4: 8, 5: 20, 6: 28, 7: 40}
    names = sample_dtype(int(Content.RAW | Content.CAL | Content.EULER)).names
    assert names == ("ax_raw", "ay_raw", "az_raw", "gx_raw", "gy_raw", "temp_raw",
                     "ax", "ay", "az", "gx", "gy", "roll", "pitch")


@pytest.mark.parametrize("payload", [
    b"", b"\x00" * 6,  # shorter than the header
    struct.pack("<IBBB", 0, 1, 1, 0),  # content 0
    struct.pack("<IBBB", 0, 1, 0, 8),  # unknown content bit
    struct.pack("<IBBB", 0, 1, 2, 1) + b"\x00" * 12,  # count says 2, one record present
])
def test_sample_block_rejects_bad_payloads(payload: bytes) -> None:
    with pytest.raises(MessageError):
        SampleBlock.unpack(payload)


def test_u32_and_u8_helpers() -> None:
    assert pack_u32(0x4E544152) == b"RATN"
    assert unpack_u8(b"\x07", "x") == 7
    for bad in (b"", b"\x01\x02"):
        with pytest.raises(MessageError):
            unpack_u8(bad, "x")


def test_encode_frame_rejects_out_of_range() -> None:
    with pytest.raises(ValueError):
        encode_frame(256, 0)
    with pytest.raises(ValueError):
        encode_frame(1, -1)
    with pytest.raises(ValueError):
        encode_frame(1, 1, b"\x00" * 1025)
