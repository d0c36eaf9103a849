"""The recording's layout, the one definition the engine (which emits the documents), the writer, the reader
and the dashboard's plots share: topic names, every descriptor's data keys (its schema), the raw-count
scaling, and what a unit's recording holds once read back. See docs/recordings.md."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from station.protocol.messages import ACCEL_LSB_G, CAL_FIELDS, GYRO_LSB_DPS, TEMP_LSB_C, Content
from station.protocol.samples import sample_dtype

# ---- topics (a descriptor's name; its MCAP topic adds a leading /) ---------------------------------------
SAMPLES, WINDOWS, CALIBRATION, LINK = "samples", "windows", "calibration", "link"
PARAMETERS, MEASUREMENTS, RESULT = "parameters", "measurements", "result"
ENGINE, GIMBAL, STEPS, IO = "engine", "gimbal", "steps", "io"
RUN_START, RUN_STOP, RUN_METADATA = "/run/start", "/run/stop", "run"
CUT_METADATA = "cut"  # a unit's cut of a plate's file (station/recording/cut.py): serial, source, source_sha256
SAMPLES_BLOCK = "samples_block"  # the block mode's topic: one message per page, columns as arrays
BLOCK_ENCODING = "base64-le"  # how block mode writes its columns
PLOT = "plot"  # block mode: every n-th sample as its own message, so Foxglove plots it against time
SHARED_TOPICS = (ENGINE, GIMBAL, STEPS)  # the plate's, not one unit's (IO is per frame, tagged by serial)


def unit_stream(serial: str, what: str) -> str:
    """Descriptor name of one unit's stream, e.g. unit/NTA0010001/samples (its topic adds a leading /)."""
    return f"unit/{serial}/{what}"


def unit_of(topic: str) -> str | None:
    """The serial a topic (with or without its leading /) belongs to, or None for the plate's own topics."""
    parts = topic.strip("/").split("/")
    return parts[1] if len(parts) == 3 and parts[0] == "unit" else None


# ---- data keys ----------------------------------------------------------------------------------------
def _k(dtype: str, unit: str = "", shape: list | None = None, numpy: str | None = None) -> dict:
    # "numpy": the value's type on the wire; the recorder writes the shortest text that round-trips it
    return {"dtype": dtype, "shape": shape or [], "unit": unit, **({"numpy": numpy} if numpy else {})}


_UNITS = {"ax": "g", "ay": "g", "az": "g", "gx": "deg/s", "gy": "deg/s", "roll": "deg", "pitch": "deg"}
_SAMPLE = sample_dtype(Content.RAW | Content.CAL | Content.EULER)
_NAMES: tuple[str, ...] = _SAMPLE.names or ()
SAMPLE_KEYS = {"tick": _k("integer", "tick", numpy="<i8"), **{
    n: _k("integer" if n.endswith("_raw") else "number", "counts" if n.endswith("_raw") else _UNITS[n],
          numpy=_SAMPLE[n].str) for n in _NAMES}}
SAMPLE_DTYPES = {"tick": np.dtype(np.int64), **{n: _SAMPLE[n] for n in _NAMES}}
# one raw count in physical units (the firmware's LSB sizes): g, deg/s, degC
RAW_SCALE = {"ax_raw": ACCEL_LSB_G, "ay_raw": ACCEL_LSB_G, "az_raw": ACCEL_LSB_G, "gx_raw": GYRO_LSB_DPS,
             "gy_raw": GYRO_LSB_DPS, "temp_raw": TEMP_LSB_C}
WINDOW_KEYS = {"kind": _k("string"), "first_tick": _k("integer", "tick"), "last_tick": _k("integer", "tick"),
               "phase": _k("string"), "face": _k("string"), "result": _k("integer"), "name": _k("string"),
               "pose": _k("array", "deg", [2]), "axis": _k("string"), "degrees": _k("number", "deg")}
CALIBRATION_KEYS = {"which": _k("string"), **{name: _k("array", "", [n]) for name, n in CAL_FIELDS}}
LINK_KEYS = {"frames": _k("integer"), "crc_errors": _k("integer"), "gaps": _k("integer", "ticks"),
             "expected": _k("integer", "ticks")}
PARAMETER_KEYS = {"name": _k("string"), "source": _k("string"), "value": _k("number"), "sigma": _k("number"),
                  "unit": _k("string")}
MEASUREMENT_KEYS = {"name": _k("string"), "value": _k("number"), "unit": _k("string"), "low": _k("number"),
                    "high": _k("number"), "outcome": _k("string")}
RESULT_KEYS = {"outcome": _k("string"), "failure_code": _k("string"), "failure_message": _k("string"),
               "slot": _k("integer")}  # 0-based: what names a slot with no scanned serial
IO_KEYS = {"serial": _k("string"), "direction": _k("string"), "frame": _k("string"), "seq": _k("integer"),
           "payload": _k("string", "hex")}
UNIT_TOPICS = {SAMPLES: SAMPLE_KEYS, WINDOWS: WINDOW_KEYS, CALIBRATION: CALIBRATION_KEYS, LINK: LINK_KEYS,
               PARAMETERS: PARAMETER_KEYS, MEASUREMENTS: MEASUREMENT_KEYS, RESULT: RESULT_KEYS}
# the plate's own streams, as the engine emits them (station/engine/runner.py, unit_steps.emit_gimbal)
ENGINE_KEYS = {"state": {"dtype": "string"}, "event": {"dtype": "string"}, "step": {"dtype": "integer"}}
STEP_KEYS = {"index": {"dtype": "integer"}, "kind": {"dtype": "string"}, "label": {"dtype": "string"},
             "phase": {"dtype": "string"}}
GIMBAL_KEYS = {**{k: {"dtype": "number", "unit": "deg"} for k in ("outer", "inner", "outer_target", "inner_target")},
               "outer_status": {"dtype": "integer"}, "inner_status": {"dtype": "integer"}}
PLATE_TOPICS = {IO: IO_KEYS, ENGINE: ENGINE_KEYS, STEPS: STEP_KEYS, GIMBAL: GIMBAL_KEYS}


# ---- a unit's recording, read back -----------------------------------------------------------------------
@dataclass
class Window:
    kind: str  # "calibrate" | "verify_pose" | "verify_turn"
    first_tick: int
    last_tick: int
    phase: str | None = None
    face: str | None = None
    result: int | None = None
    name: str | None = None
    pose: tuple[float, float] | None = None  # gimbal encoder (outer, inner) deg, R = Rx(outer)·Ry(inner)
    axis: str | None = None
    degrees: float | None = None


@dataclass
class UnitRecording:
    serial: str
    samples: np.ndarray  # structured: "tick" + the RAW|CAL|EULER sample fields
    windows: list[Window]
    unit_cal: dict[str, list[float]]
    stored_cal: dict[str, list[float]] | None
    previous_cal: dict[str, list[float]] | None
    link: dict
    # a case-frame run: the fixture model (station.calib.fixture.FixtureModel's dict) and this unit's 0-based
    # slot. The true orientations then come from the model: pass 2's targets and verification's expectations.
    fixture: dict | None = None
    slot: int | None = None
    written_cal: dict[str, list[float]] | None = None  # the case-frame set the host wrote (what SAVE stores)
