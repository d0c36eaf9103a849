"""Read a run's MCAP back: metadata, start/stop, every topic's events as columns, and each unit's
UnitRecording. Uses the stream reader (records in file order), so a file whose writer never finished reads up
to its last complete chunk; `truncated` says so. The one reader of recordings: `station analyze`, the engine's
tests and the dashboard's plots all read through it."""

from __future__ import annotations

import base64
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from station.protocol.messages import CAL_FIELDS
from station.recording.layout import (
    BLOCK_ENCODING,
    CALIBRATION,
    LINK,
    MEASUREMENTS,
    PARAMETERS,
    RESULT,
    RUN_START,
    RUN_STOP,
    SAMPLE_DTYPES,
    SAMPLES,
    SAMPLES_BLOCK,
    WINDOWS,
    UnitRecording,
    Window,
    unit_of,
)

log = logging.getLogger(__name__)


@dataclass
class RunRecording:
    path: Path
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    start: dict | None = None
    stop: dict | None = None
    schemas: dict[str, dict] = field(default_factory=dict)  # topic -> JSON schema
    topics: dict[str, dict[str, list]] = field(default_factory=dict)  # topic -> {"t": [...], key: [...]}
    log_times: dict[str, list[int]] = field(default_factory=dict)  # topic -> ns
    messages: int = 0
    truncated: bool = False
    error: str | None = None

    def events(self, topic: str) -> list[dict]:
        cols = self.topics.get(topic, {})
        n = len(cols.get("t", []))
        return [{k: v[i] for k, v in cols.items()} for i in range(n)]

    def serials(self) -> list[str]:
        out = []
        for topic in self.topics:
            serial = unit_of(topic)
            if serial is not None and topic.rsplit("/", 1)[-1] in (SAMPLES, SAMPLES_BLOCK):
                out.append(serial)
        return sorted(set(out))


def _columns(items: list[tuple[bool, dict]]) -> dict[str, list]:
    """Events as columns; a block message (columns already) is spliced in as its rows."""
    keys: dict[str, None] = {}
    for _, obj in items:
        keys.update(dict.fromkeys(obj))
    if not any(block for block, _ in items):
        return {k: [obj.get(k) for _, obj in items] for k in keys}
    cols: dict[str, list] = {k: [] for k in keys}
    for block, obj in items:
        m = len(obj["t"]) if block else 1
        for k, v in cols.items():
            if k in obj:
                v.extend(obj[k] if block else [obj[k]])
            else:
                v.extend([None] * m)  # a key this event lacked
    return cols


def read_run(path: str | Path, unit: str | None = None) -> RunRecording:
    """The whole run, or with `unit` only that unit's topics besides the start and stop: a plate's file holds
    eight units, and decoding JSON is most of a read's cost."""
    run = RunRecording(Path(path))
    channels: dict[int, Channel] = {}
    wanted: dict[int, bool] = {}
    schemas: dict[int, Schema] = {}
    items: dict[str, list[tuple[bool, dict]]] = {}
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, record_size_limit=1 << 30).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                    wanted[rec.id] = unit is None or rec.topic in (RUN_START, RUN_STOP) or unit_of(rec.topic) == unit
                    if rec.schema_id in schemas:
                        run.schemas[rec.topic] = json.loads(schemas[rec.schema_id].data or b"{}")
                elif isinstance(rec, Metadata):
                    run.metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Message) and wanted[rec.channel_id]:
                    _message(run, channels[rec.channel_id], rec, items)
        except Exception as exc:  # an unfinished file ends mid-record: keep what was read
            run.truncated, run.error = True, f"{type(exc).__name__}: {exc}"
            log.info("%s ends early (%s): read %d messages", path, run.error, run.messages)
    run.topics = {topic: _columns(v) for topic, v in items.items()}
    return run


def _message(run: RunRecording, ch: Channel, msg: Message, items: dict) -> None:
    obj = json.loads(msg.data)
    run.messages += 1
    if ch.topic == RUN_START:
        run.start = obj
    elif ch.topic == RUN_STOP:
        run.stop = obj
    else:
        topic = ch.topic.strip("/")
        block = topic.endswith("/" + SAMPLES_BLOCK)
        if block:  # the block mode's samples read back exactly like per-sample messages
            topic = topic[: -len(SAMPLES_BLOCK)] + SAMPLES
            if obj.get("encoding") == BLOCK_ENCODING:
                dtypes = obj["dtypes"]
                obj = {k: np.frombuffer(base64.b64decode(obj[k]), dtype=dt).tolist() for k, dt in dtypes.items()}
        items.setdefault(topic, []).append((block, obj))
        run.log_times.setdefault(topic, []).append(msg.log_time)


def _samples(cols: dict[str, list]) -> np.ndarray:
    names = [n for n in SAMPLE_DTYPES if n in cols]
    arr = np.zeros(len(cols.get("tick", [])), dtype=[(n, SAMPLE_DTYPES[n]) for n in names])
    for n in names:
        col = cols[n]
        if SAMPLE_DTYPES[n].kind == "f":
            arr[n] = np.array([np.nan if v is None else v for v in col], dtype=float)
        else:
            arr[n] = np.array([0 if v is None else v for v in col], dtype=np.int64)
    return np.sort(arr, order="tick") if len(arr) else arr


def _window(e: dict) -> Window:
    pose = e.get("pose")
    return Window(kind=e["kind"], first_tick=int(e["first_tick"]), last_tick=int(e["last_tick"]),
                  phase=e.get("phase"), face=e.get("face"), result=e.get("result"), name=e.get("name"),
                  pose=tuple(pose) if pose else None, axis=e.get("axis"), degrees=e.get("degrees"))


def unit_recording(run: RunRecording, serial: str) -> UnitRecording:
    base = f"unit/{serial}/"
    cals: dict[str, dict[str, list[float]]] = {}
    for e in run.events(base + CALIBRATION):
        cals[e["which"]] = {k: [float("nan") if x is None else x for x in e[k]] for k, _ in CAL_FIELDS if k in e}
    links = run.events(base + LINK)
    link = {k: v for k, v in links[-1].items() if k != "t"} if links else {}
    windows = [_window(e) for e in run.events(base + WINDOWS)]
    start = run.start or {}
    fixture = start.get("fixture")  # a case-frame run's model (station.engine.documents.Start)
    slot = next((u.get("slot") for u in start.get("units") or [] if u.get("serial") == serial), None)
    if slot is None:  # a slot with no scanned serial: its result names the slot
        slot = next((e.get("slot") for e in run.events(f"unit/{serial}/result") if e.get("slot") is not None), None)
    return UnitRecording(serial, _samples(run.topics.get(base + SAMPLES, {})), windows, cals.get("unit", {}),
                         cals.get("stored"), cals.get("previous"), link,
                         fixture=None if fixture is None else fixture.get("model"), slot=slot,
                         written_cal=cals.get("case"))


def unit_recordings(run: RunRecording) -> list[UnitRecording]:
    return [unit_recording(run, s) for s in run.serials()]


def recorded(run: RunRecording, serial: str, what: str = PARAMETERS) -> list[dict]:
    """The engine's own parameters / measurements / result events for a unit."""
    assert what in (PARAMETERS, MEASUREMENTS, RESULT)
    return run.events(f"unit/{serial}/{what}")
