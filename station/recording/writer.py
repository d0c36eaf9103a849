"""One MCAP file per run, written from the document stream: each descriptor becomes a JSON-schema channel,
each event one JSON message, so Foxglove plots any field by message path (`/unit/<serial>/samples.ax`).
The layout (topics, data keys) is station.recording.layout's. See docs/recordings.md.

The documents (station.engine.documents) are taken by their shape, not their class, so the recording
imports nothing of the engine."""

from __future__ import annotations

import asyncio
import binascii
import dataclasses
import hashlib
import json
import logging
import math
import queue
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from mcap.writer import CompressionType, Writer

from station.recording.fast import add_messages
from station.recording.layout import BLOCK_ENCODING, PLOT, RUN_METADATA, RUN_START, RUN_STOP, SAMPLES, SAMPLES_BLOCK

log = logging.getLogger(__name__)


# the documents' shapes (read-only, as the engine's frozen dataclasses are)
class Descriptor(Protocol):
    @property
    def uid(self) -> str: ...
    @property
    def name(self) -> str: ...
    @property
    def data_keys(self) -> dict[str, dict]: ...


class EventPage(Protocol):
    @property
    def descriptor(self) -> str: ...
    @property
    def time(self) -> Sequence[float]: ...
    @property
    def data(self) -> dict[str, Sequence[Any]]: ...


class Document(Protocol):
    @property
    def kind(self) -> str: ...  # "start" | "descriptor" | "event_page" | "stop"; start and stop are dataclasses


class Subscription(Protocol):
    async def get_all(self) -> list[Any]: ...  # the documents queued, a None last at the end


_JSON_TYPES = {"number": "number", "integer": "integer", "string": "string", "boolean": "boolean",
               "array": "array", "object": "object"}


def json_schema(d: Descriptor) -> dict:
    props: dict = {"t": {"type": "number", "description": "s since the run's start"}}
    for key, spec in d.data_keys.items():
        typ = _JSON_TYPES.get(str(spec.get("dtype", "")))
        props[key] = {"description": str(spec.get("unit", ""))}
        if typ is not None:
            # None is how a missing value travels (a window without a face, a limit without a bound)
            props[key]["type"] = [typ, "null"]
    return {"title": d.name, "type": "object", "properties": props}


def _numeric(d: Descriptor) -> bool:
    return all(spec.get("dtype") in ("number", "integer") and not spec.get("shape") for spec in d.data_keys.values())


class McapRecorder:
    """A lossless DocumentBus subscriber. `run(subscription)` writes in a background thread so JSON encoding
    never stalls the event loop for a whole page; `handle(doc)` writes synchronously. Any exception is
    logged and latched in `failed`/`error`: the recorder then stops writing but never raises into the
    engine. `sample_blocks=True` records samples as one columnar message per page (topic `.../samples_block`)
    instead of one message per sample, for runs faster than per-sample JSON can keep up with."""

    def __init__(self, path: str | Path, chunk_size: int = 128 * 1024, flush_interval_s: float = 1.0,
                 sample_blocks: bool = False, compression: CompressionType = CompressionType.ZSTD,
                 plot_every: int = 10) -> None:
        self.path = Path(path)
        self.sample_blocks = sample_blocks
        self.plot_every = plot_every
        self._plots: dict[str, tuple[int, str]] = {}
        self._block_heads: dict[tuple, tuple[str, list[str]]] = {}
        self.error: BaseException | None = None
        self.messages = 0
        self.sha256: str | None = None
        self.size: int | None = None
        self._file = open(self.path, "wb")  # noqa: SIM115 - lives until finish()
        self._w = Writer(self._file, chunk_size=chunk_size, compression=compression)
        self._w.start(profile="", library="nt-ars-station")
        self._channels: dict[str, tuple[int, Descriptor, str | None]] = {}
        self._topics: dict[str, int] = {}
        self._t0_ns = int(time.time() * 1e9)
        self._end_ns = 0  # the latest event's log time: the run's end on its own (maybe simulated) clock
        self._flush_interval = flush_interval_s
        self._last_flush = time.monotonic()
        self._finished = False

    @property
    def failed(self) -> bool:
        return self.error is not None

    # -- entry points --
    async def run(self, subscription: Subscription) -> None:
        q: queue.SimpleQueue = queue.SimpleQueue()
        worker = threading.Thread(target=self._drain, args=(q,), name=f"mcap:{self.path.name}", daemon=True)
        worker.start()
        try:
            # what queued up meanwhile goes over in one list: a plate's pages came a few hundred a second,
            # and a wake-up of this task and of the writer's thread per page cost more than the pages' writing
            while True:
                docs = await subscription.get_all()
                end = None in docs
                if docs := docs[: docs.index(None)] if end else docs:
                    q.put(docs)
                if end:
                    break
        finally:
            q.put(None)
            await asyncio.to_thread(worker.join)

    def _drain(self, q: queue.SimpleQueue) -> None:
        while (docs := q.get()) is not None:
            for doc in docs:
                self.handle(doc)
        self.close()

    def handle(self, doc: Document) -> None:
        if self.failed or self._finished:
            return
        try:
            getattr(self, f"_on_{doc.kind}")(doc)
            if time.monotonic() - self._last_flush > self._flush_interval:
                self._w.flush()  # closes the chunk: what a crash leaves behind stays readable up to here
                self._last_flush = time.monotonic()
        except Exception as exc:
            log.exception("MCAP recorder %s failed", self.path)
            self.error = exc

    def close(self) -> None:
        """Finish the file (summary, footer) and compute sha256 and size; idempotent."""
        if self._finished:
            return
        self._finished = True
        try:
            self._w.finish()
            self._file.close()
            self.size = self.path.stat().st_size
            self.sha256 = hashlib.sha256(self.path.read_bytes()).hexdigest()
        except Exception as exc:
            log.exception("MCAP recorder %s could not finish", self.path)
            self.error = self.error or exc

    # -- documents --
    def _channel(self, topic: str, schema: dict) -> int:
        if topic not in self._topics:
            sid = self._w.register_schema(schema["title"], "jsonschema", json.dumps(schema).encode())
            self._topics[topic] = self._w.register_channel(topic, "json", sid)
        return self._topics[topic]

    def _json(self, topic: str, t_ns: int, obj: dict) -> None:
        schema = {"title": topic.strip("/"), "type": "object"}
        data = json.dumps(_plain(obj), default=str, allow_nan=False).encode()
        self._w.add_message(self._channel(topic, schema), t_ns, data, t_ns)
        self.messages += 1

    def _on_start(self, doc: Any) -> None:
        self._t0_ns = int(doc.time * 1e9)
        r = doc.recipe or {}
        meta = {"run_uid": doc.run_uid, "time": repr(doc.time), "station": doc.station, "bay": doc.bay,
                "operator": doc.operator, "recipe_name": str(r.get("name", "")),
                "recipe_version": str(r.get("version", "")), "recipe_sha256": str(r.get("sha256", "")),
                "software_version": doc.software_version, "fixture_id": doc.fixture_id,
                "serials": ",".join(str(u.get("serial", "")) for u in doc.units), "units": json.dumps(doc.units)}
        self._w.add_metadata(RUN_METADATA, meta)
        self._json(RUN_START, self._t0_ns, dataclasses.asdict(doc))

    def _on_stop(self, doc: Any) -> None:
        # logged at the run's end on the run's clock, like every event (doc.time, the wall clock, is in it)
        self._json(RUN_STOP, max(self._t0_ns, self._end_ns), dataclasses.asdict(doc))
        self._w.flush()

    def _on_descriptor(self, d: Descriptor) -> None:
        block = self.sample_blocks and d.name.endswith("/" + SAMPLES)
        topic = "/" + (d.name[: -len(SAMPLES)] + SAMPLES_BLOCK if block else d.name)
        schema = json_schema(d)
        if block:
            schema["properties"] = {k: {"type": "array"} for k in schema["properties"]}
        cid = self._channel(topic, schema)
        if block and _numeric(d):
            plot_topic = "/" + d.name[: -len(SAMPLES)] + PLOT
            self._plots[d.uid] = (self._channel(plot_topic, json_schema(d)),
                                  '{"t":%%r,' + ",".join(f'"{k}":%s' for k in d.data_keys) + "}")
        template = None
        if _numeric(d) and not block:
            # a %-template per page (the columns' formats filled in): ~2x faster than json.dumps per event
            template = '{"t":%%r,' + ",".join(f'"{k}":%s' for k in d.data_keys) + "}"
        self._channels[d.uid] = (cid, d, "block" if block else template)

    def _on_event_page(self, p: EventPage) -> None:
        cid, d, how = self._channels[p.descriptor]
        keys = list(d.data_keys)
        times = np.asarray(p.time, dtype=float)
        n = len(times)
        ns = (self._t0_ns + np.round(times * 1e9).astype(np.int64)).tolist()  # int addition: float64 loses ns
        self._end_ns = max(self._end_ns, max(ns, default=0))
        cols = _numeric_columns(p, d, n) if how is not None and np.isfinite(times).all() else None
        add = self._w.add_message
        if how == "block":
            if cols is not None:
                # columns as base64 of their little-endian bytes: lossless, and 20x cheaper than number text
                data = self._block_json(("t", *keys), (times, *cols))
            else:
                obj = {"t": times.tolist(), **{k: _column(p.data.get(k, [])) for k in keys}}
                data = json.dumps(_plain(obj), allow_nan=False).encode()
            t_ns = ns[0] if ns else self._t0_ns
            add(cid, t_ns, data, t_ns)
            self.messages += 1
            if cols is not None and p.descriptor in self._plots:
                self._plot(p.descriptor, ns, times, cols)
            return
        if cols is not None and how is not None:
            tmpl = how % tuple(_fmt(c) for c in cols)
            rows = zip(times.tolist(), *(c.tolist() for c in cols), strict=True)
            add_messages(self._w, cid, ns, [(tmpl % row).encode() for row in rows])
        else:
            slow = [_column(p.data[k]) if k in p.data else [None] * n for k in keys]
            for i, t_ns in enumerate(ns):
                obj = {"t": float(times[i]), **{k: c[i] for k, c in zip(keys, slow, strict=True)}}
                add(cid, t_ns, json.dumps(_plain(obj), default=str, allow_nan=False).encode(), t_ns)
        self.messages += n

    def _block_json(self, keys: tuple[str, ...], arrays: tuple[np.ndarray, ...]) -> bytes:
        """json.dumps({"encoding", "dtypes", key: base64 of the column, ...}), the same bytes, assembled from a
        head cached per layout (base64 text needs no JSON escaping)."""
        layout = (keys, tuple(a.dtype.str for a in arrays))
        if (head := self._block_heads.get(layout)) is None:
            head = self._block_heads[layout] = (
                json.dumps({"encoding": BLOCK_ENCODING, "dtypes": dict(zip(*layout, strict=True))})[:-1],
                [f", {json.dumps(k)}: " for k in keys])
        start, names = head
        b64 = [binascii.b2a_base64(np.ascontiguousarray(a).tobytes(), newline=False) for a in arrays]
        return b"".join([start.encode(), *(n.encode() + b'"' + v + b'"' for n, v in zip(names, b64, strict=True)),
                         b"}"])

    def _plot(self, uid: str, ns: list[int], times: np.ndarray, cols: list[np.ndarray]) -> None:
        pid, template = self._plots[uid]
        ticks = cols[0]  # the samples' first key is their tick
        keep = np.flatnonzero(ticks % self.plot_every == 0)
        if not len(keep):
            return
        tmpl = template % tuple(_fmt(c) for c in cols)
        rows = zip(times[keep].tolist(), *(c[keep].tolist() for c in cols), strict=True)
        add_messages(self._w, pid, [ns[i] for i in keep.tolist()], [(tmpl % row).encode() for row in rows])
        self.messages += len(keep)


def _fmt(col: np.ndarray) -> str:
    # ints exactly; a float32 in 9 significant digits, which round-trips it (and is half float64's text)
    return "%d" if col.dtype.kind in "iu" else "%.9g" if col.dtype.itemsize == 4 else "%r"


def _column(col) -> list:
    return col.tolist() if isinstance(col, np.ndarray) else list(col)


def _numeric_columns(p: EventPage, d: Descriptor, n: int) -> list[np.ndarray] | None:
    """Columns as numpy arrays of their declared type, or None when a value needs the JSON path (a missing
    key, None, NaN/inf, or anything not a plain number)."""
    cols = []
    for k, spec in d.data_keys.items():
        if k not in p.data:
            return None
        a = np.asarray(p.data[k])
        if a.shape != (n,) or a.dtype.kind not in "iuf" or (a.dtype.kind == "f" and not np.isfinite(a).all()):
            return None
        cols.append(a.astype(spec["numpy"]) if "numpy" in spec else a)
    return cols


def _plain(v):
    """NaN/inf have no JSON spelling (Foxglove rejects them): they travel as null, which the reader turns
    back into NaN (a NaN measurement is a FAIL either way); numpy values become Python ones."""
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray | np.generic):
        return _plain(v.tolist())
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v
