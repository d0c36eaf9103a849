"""The recorder's bulk paths write the same bytes as the mcap writer's own, one message at a time."""

from __future__ import annotations

import base64
import io
import json

import numpy as np
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from station.recording.fast import add_messages
from station.recording.layout import BLOCK_ENCODING
from station.recording.writer import McapRecorder


def _file(bulk: bool) -> bytes:
    rng = np.random.default_rng(4)
    out = io.BytesIO()
    w = Writer(out, chunk_size=4096, compression=CompressionType.ZSTD)  # small chunks: many boundaries
    w.start(profile="", library="test")
    ids = [w.register_channel(f"/c{i}", "json", w.register_schema(f"s{i}", "jsonschema", b"{}")) for i in range(3)]
    for k in range(200):
        cid = ids[k % 3]
        n = int(rng.integers(0, 30))
        times = sorted(int(x) for x in rng.integers(0, 10**12, n))  # out of order across calls, as pages are
        datas = [json.dumps({"v": float(x)}).encode() * int(rng.integers(1, 5)) for x in rng.normal(size=n)]
        if bulk:
            add_messages(w, cid, times, datas)
        else:
            for t, d in zip(times, datas, strict=True):
                w.add_message(cid, t, d, t)
        if k == 120:
            w.flush()
    w.finish()
    return out.getvalue()


def test_add_messages_writes_what_add_message_writes():
    one_by_one, bulk = _file(False), _file(True)
    assert bulk == one_by_one
    summary = make_reader(io.BytesIO(bulk)).get_summary()
    assert summary.statistics.chunk_count > 10 and summary.statistics.message_count > 1000


def test_block_json_is_json_dumps(tmp_path):
    rec = McapRecorder(tmp_path / "x.mcap")
    keys = ("t", "tick", "ax")
    for arrays in [(np.arange(5) / 500.0, np.arange(5, dtype="<i8"), np.ones(5, "<f4")),
                   (np.zeros(0), np.zeros(0, "<i8"), np.zeros(0, "<f4"))]:
        cols = dict(zip(keys, arrays, strict=True))
        want = json.dumps({"encoding": BLOCK_ENCODING, "dtypes": {k: a.dtype.str for k, a in cols.items()},
                           **{k: base64.b64encode(a.tobytes()).decode() for k, a in cols.items()}}).encode()
        assert rec._block_json(keys, arrays) == want
    rec.close()
