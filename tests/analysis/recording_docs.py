"""The documents the engine would emit for a UnitRecording, to feed the recorder in tests without running a
plate. Here, not in station.recording, because it builds the engine's document classes."""

from __future__ import annotations

from dataclasses import asdict

from station.engine.documents import Descriptor, EventPage, new_uid
from station.protocol.messages import CAL_FIELDS, TICK_HZ
from station.recording.layout import (
    CALIBRATION,
    CALIBRATION_KEYS,
    LINK,
    LINK_KEYS,
    SAMPLE_KEYS,
    SAMPLES,
    WINDOW_KEYS,
    WINDOWS,
    UnitRecording,
    unit_stream,
)


def page(descriptor: Descriptor, times: list[float], rows: list[dict]) -> EventPage:
    return EventPage(descriptor.uid, list(times), {k: [r.get(k) for r in rows] for k in descriptor.data_keys})


def documents_for_recording(rec: UnitRecording, t0: float = 0.0) -> list[Descriptor | EventPage]:
    """The documents of one UnitRecording, as the engine emits them; event times are the unit's tick times
    minus t0 (the run's start on the unit's clock)."""
    out: list[Descriptor | EventPage] = []

    def emit(what: str, keys: dict, times: list[float], rows: list[dict]) -> None:
        d = Descriptor(new_uid(), unit_stream(rec.serial, what), keys, source=rec.serial)
        out.extend([d, page(d, times, rows)])

    s = rec.samples
    d = Descriptor(new_uid(), unit_stream(rec.serial, SAMPLES), SAMPLE_KEYS, source=rec.serial)
    out += [d, EventPage(d.uid, (s["tick"] / TICK_HZ - t0).tolist(),
                         {k: s[k].tolist() for k in SAMPLE_KEYS if k in s.dtype.names})]
    emit(WINDOWS, WINDOW_KEYS, [w.first_tick / TICK_HZ - t0 for w in rec.windows],
         [{**asdict(w), "pose": list(w.pose) if w.pose else None} for w in rec.windows])
    cals = [(which, c) for which, c in (("previous", rec.previous_cal), ("unit", rec.unit_cal),
                                        ("stored", rec.stored_cal)) if c is not None]
    end = float(s["tick"][-1] / TICK_HZ - t0) if len(s) else 0.0
    emit(CALIBRATION, CALIBRATION_KEYS, [end] * len(cals),
         [{"which": w, **{k: list(map(float, c[k])) for k, _ in CAL_FIELDS}} for w, c in cals])
    emit(LINK, LINK_KEYS, [end], [dict(rec.link)])
    return out
