"""The engine's per-unit documents (a mixin of station.engine.unit_steps.UnitSteps): each unit's topics, its
windows, calibrations, measurements and result as event pages, its samples in pages of PAGE_TICKS, its frames
(the I/O log) and the gimbal's status; and the small conversions the pages are made of."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from station import analysis
from station.devices.stream_buffer import concat_records
from station.engine import documents as docs
from station.engine.devices import CalData, GimbalStatus, Unit
from station.engine.slots import UnitSlot
from station.protocol.messages import TICK_HZ, Cmd, Event, Resp
from station.recording import layout

if TYPE_CHECKING:
    from station.engine.runner import Engine

PAGE_TICKS = 50  # unit ticks (0.1 s) of samples per document page at least


class UnitDocuments:
    """UnitSteps' pages to the run's bus (self.e.bus)."""

    # UnitSteps.__init__ sets them
    e: Engine
    _described: set[str]  # slots whose topics are declared
    _reported: set[str]  # slots whose result is recorded
    _held_samples: dict[int, list[np.ndarray]]  # per slot: pumped, not yet in a page

    # ---- documents -----------------------------------------------------------------------------------
    def _describe(self, slot: UnitSlot) -> None:
        if slot.name in self._described:
            return
        self._described.add(slot.name)
        for topic, keys in layout.UNIT_TOPICS.items():
            name = f"unit/{slot.name}/{topic}"
            self.e.bus.emit(docs.Descriptor(name, name, keys, source=slot.port))

    def _emit_result(self, slot: UnitSlot) -> None:
        self._reported.add(slot.name)
        self._emit(slot, "result", [{"outcome": slot.outcome, "failure_code": slot.failure_code,
                                     "failure_message": slot.failure_message, "slot": slot.slot}])

    def _emit(self, slot: UnitSlot, topic: str, events: list[dict[str, Any]]) -> None:
        if not events:
            return
        keys = sorted({k for ev in events for k in ev})
        data: dict[str, Sequence[Any]] = {k: [ev.get(k) for ev in events] for k in keys}
        self.e.bus.emit(docs.EventPage(f"unit/{slot.name}/{topic}", [self.e.now()] * len(events), data))

    def emit_samples(self, slot: UnitSlot, samples: np.ndarray) -> None:
        """Samples to the run's documents in pages of at least PAGE_TICKS of unit time: the recorder's cost
        is mostly per page, and the pump's 20 ms would make five times as many. `flush_samples` sends the rest."""
        if slot.tick_offset is None:  # put the unit's ticks on the run's clock, once
            slot.tick_offset = self.e.now() - int(samples["tick"][-1]) / TICK_HZ
        held = self._held_samples.setdefault(slot.slot, [])
        held.append(samples)
        if int(samples["tick"][-1]) - int(held[0]["tick"][0]) >= PAGE_TICKS:
            self._emit_held(slot)

    def flush_samples(self) -> None:
        for slot in self.e.slots:
            self._emit_held(slot)

    def _emit_held(self, slot: UnitSlot) -> None:
        held = self._held_samples.pop(slot.slot, None)
        if not held:
            return
        samples = concat_records(held)
        offset = slot.tick_offset
        assert offset is not None  # emit_samples set it before it held the first samples
        t = samples["tick"] / TICK_HZ + offset
        # arrays: the recorder takes columns (sample records are always structured)
        data = {name: samples[name] for name in samples.dtype.names or ()}
        self.e.bus.emit(docs.EventPage(f"unit/{slot.name}/samples", t, data))

    def emit_io(self, slot: UnitSlot, direction: str, ftype: int, seq: int, payload: bytes) -> None:
        name = next((e(ftype).name for e in (Cmd, Resp, Event) if ftype in e._value2member_map_), f"0x{ftype:02x}")
        self.e.bus.emit(docs.EventPage(layout.IO, [self.e.now()], {
            "serial": [slot.name], "direction": [direction], "frame": [name], "seq": [seq],
            "payload": [payload.hex()]}))

    def emit_gimbal(self, status: GimbalStatus) -> None:
        o, i = status.outer, status.inner
        self.e.bus.emit(docs.EventPage("gimbal", [self.e.now()], {
            "outer": [o.position], "inner": [i.position], "outer_target": [o.commanded],
            "inner_target": [i.commanded], "outer_status": [o.status_word], "inner_status": [i.status_word]}))


def link_summary(drv: Unit) -> dict[str, int]:
    """The link's health in the recording's terms (layout.LINK_KEYS)."""
    st = drv.link_stats()
    return {"frames": st["frames"], "crc_errors": st["crc_errors"], "gaps": st["sample_gaps"],
            "expected": st["records"] + st["sample_gaps"]}


def _values(cal: CalData) -> dict[str, list[float]]:
    return {k: list(v) for k, v in cal.values.items()}


def _window_dict(w: analysis.Window) -> dict[str, Any]:
    from dataclasses import asdict

    return {k: v for k, v in asdict(w).items()}


def _fmt(v: float | None) -> str:
    return "—" if v is None else f"{v:.6g}"
