"""What the engine keeps per unit during a run: its driver, its recorded windows and samples, its fate."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from station.devices.stream_buffer import concat_records
from station.engine.devices import Unit
from station.results import MeasuredValue, Outcome, Parameter


@dataclass
class UnitSlot:
    """One unit on the plate as the engine sees it. `expected_serial` is what the operator scanned."""

    slot: int
    port: str
    driver: Unit  # a UnitDriver (station.devices.unit), or anything else with its methods
    expected_serial: str | None = None
    serial: str | None = None
    firmware: str = ""
    outcome: Outcome | None = None  # set once the unit's fate is decided
    failure_code: str | None = None
    failure_message: str | None = None
    windows: list = field(default_factory=list)  # station.analysis.Window, in run order
    chunks: list[np.ndarray] = field(default_factory=list)  # the stream, as received
    last_tick: int = -1
    tick_offset: float | None = None  # run time of tick 0
    previous_cal: dict | None = None
    unit_cal: dict | None = None
    stored_cal: dict | None = None
    written_cal: dict | None = None  # the case-frame set the host wrote (read back from RAM), if any
    cal_written_tick: int | None = None  # the unit's tick when it was written (its filter settles after it)
    case_error: str | None = None  # why the case-frame set could not be computed (fails the unit once judged)
    saved: bool = False
    opened: bool = False  # the driver's port is open (closed again by cleanup)
    measurements: list[MeasuredValue] = field(default_factory=list)
    parameters: list[Parameter] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.serial or self.expected_serial or f"slot{self.slot + 1}"

    @property
    def active(self) -> bool:
        """Still in the run: nothing has decided its outcome yet."""
        return self.outcome is None

    def fail(self, outcome: Outcome, code: str, message: str) -> None:
        if self.outcome is None:  # the first reason is the one that counts
            self.outcome, self.failure_code, self.failure_message = outcome, code, message

    def samples(self) -> np.ndarray:
        if not self.chunks:
            return np.zeros(0)
        if len(self.chunks) > 1:
            self.chunks = [concat_records(self.chunks)]
        return self.chunks[0]
