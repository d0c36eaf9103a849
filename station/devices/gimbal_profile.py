"""A servo drive pair's Modbus register map as data, plus the driver's vocabulary (status records, errors).

The station must not import the simulated fixture, so the map of docs/gimbal-registers.md is restated here
as `DEFAULT_DRIVE_PROFILE`. Another drive's layout is another `DriveProfile`, built from a dict or a TOML table
of the same shape (`DriveProfile.from_dict`, `DriveProfile.from_toml`).
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from station.motion_limits import AxisLimits

_WIDTH = {"uint16": 1, "int16": 1, "uint32": 2, "int32": 2}
_REQUIRED_FIELDS = ("target", "velocity", "accel", "decel", "operation", "command",
                    "status", "alarm", "encoder", "commanded", "velocity_actual")
_REQUIRED_COMMANDS = ("start", "stop", "estop", "home", "alarm_reset", "enable", "disable")
_REQUIRED_BITS = ("ENABLED", "MOVING", "IN_POSITION", "ALARM", "ESTOP")
# The status block: read in one request per axis.
STATUS_FIELDS = ("status", "alarm", "encoder", "commanded", "velocity_actual")
# The move block: parameters then the command word, written in one request when `move_in_one_write`.
MOVE_FIELDS = ("target", "velocity", "accel", "decel", "operation", "command")


@dataclass(frozen=True)
class Field:
    address: int
    kind: str  # uint16 | int16 | uint32 | int32

    @property
    def width(self) -> int:
        return _WIDTH[self.kind]


@dataclass(frozen=True)
class DriveMotion(AxisLimits):
    """The drive's limits (the gimbal's, station.motion_limits) and its homing, in degrees and seconds: only
    used to predict move durations (for timeouts) and to know where HOME goes."""

    home_velocity: float = 30.0
    home_position: float = 0.0


@dataclass(frozen=True)
class DriveProfile:
    name: str
    scale: float  # register units per degree (1000 = millidegrees)
    word_order: str  # "high_first" or "low_first" for 32-bit values
    units: Mapping[str, int]  # axis name -> Modbus unit id
    fields: Mapping[str, Field]
    operations: Mapping[str, int]
    commands: Mapping[str, int]  # command name -> bit value of the command register
    status_bits: Mapping[str, int]  # status name -> bit number of the status register
    alarm_codes: Mapping[str, int]  # alarm name -> code of the alarm register
    motion: DriveMotion = field(default_factory=DriveMotion)
    tolerance_deg: float = 0.01  # a move must end with the encoder this close to its target
    move_in_one_write: bool = True  # the gaps of the move block are reserved and accept writes

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> DriveProfile:
        """Build from the fixture-style dict (fields as (address, type[, writable]) or {address, type})."""
        flds = {}
        for name, spec in d["fields"].items():
            addr, kind = (spec["address"], spec["type"]) if isinstance(spec, Mapping) else spec[:2]
            if kind not in _WIDTH:
                raise ValueError(f"field {name}: unknown type {kind!r}")
            flds[name] = Field(int(addr), kind)
        known = {f.name for f in fields(DriveMotion)}
        motion = DriveMotion(**{k: float(v) for k, v in d.get("motion", {}).items() if k in known})
        prof = cls(
            name=str(d.get("name", "drive")),
            scale=float(d["scale"]),
            word_order=str(d.get("word_order", "high_first")),
            units={k: int(v) for k, v in d["units"].items()},
            fields=flds,
            operations={k: int(v) for k, v in d["operations"].items()},
            commands={k: int(v) for k, v in d["commands"].items()},
            status_bits={k: int(v) for k, v in d["status_bits"].items()},
            alarm_codes={k: int(v) for k, v in d["alarm_codes"].items()},
            motion=motion,
            tolerance_deg=float(d.get("tolerance_deg", 0.01)),
            move_in_one_write=bool(d.get("move_in_one_write", True)),
        )
        prof.validate()
        return prof

    @classmethod
    def from_toml(cls, text: str, table: str | None = None) -> DriveProfile:
        data = tomllib.loads(text)
        return cls.from_dict(data[table] if table else data)

    def validate(self) -> None:
        missing = [f"field {n}" for n in _REQUIRED_FIELDS if n not in self.fields]
        missing += [f"command {n}" for n in _REQUIRED_COMMANDS if n not in self.commands]
        missing += [f"status bit {n}" for n in _REQUIRED_BITS if n not in self.status_bits]
        missing += [f"operation {n}" for n in ("absolute",) if n not in self.operations]
        if missing:
            raise ValueError(f"drive profile {self.name!r} lacks: {', '.join(missing)}")
        if self.word_order not in ("high_first", "low_first"):
            raise ValueError(f"word_order must be high_first or low_first, not {self.word_order!r}")

    # ---- codec --------------------------------------------------------------------------------------
    def span(self, names: tuple[str, ...]) -> tuple[int, int]:
        """(first address, register count) covering the named fields."""
        lo = min(self.fields[n].address for n in names)
        hi = max(self.fields[n].address + self.fields[n].width for n in names)
        return lo, hi - lo

    def encode(self, value: float, kind: str) -> list[int]:
        width = _WIDTH[kind]
        raw = int(value) & ((1 << (16 * width)) - 1)
        words = [(raw >> (16 * k)) & 0xFFFF for k in reversed(range(width))]
        return words if self.word_order == "high_first" else words[::-1]

    def decode(self, words: list[int], kind: str) -> int:
        ws = words if self.word_order == "high_first" else words[::-1]
        raw = 0
        for w in ws:
            raw = (raw << 16) | (w & 0xFFFF)
        bits = 16 * _WIDTH[kind]
        if kind.startswith("int") and raw >= 1 << (bits - 1):
            raw -= 1 << bits
        return raw

    def get(self, regs: list[int], base: int, name: str) -> int:
        f = self.fields[name]
        return self.decode(regs[f.address - base : f.address - base + f.width], f.kind)

    def put(self, regs: list[int], base: int, name: str, value: float) -> None:
        f = self.fields[name]
        regs[f.address - base : f.address - base + f.width] = self.encode(round(value), f.kind)

    def alarm_name(self, code: int) -> str:
        for name, c in self.alarm_codes.items():
            if c == code:
                return name
        return "NONE" if code == 0 else f"ALARM_{code}"

    def decode_status(self, axis: str, regs: list[int], base: int) -> AxisStatus:
        word = self.get(regs, base, "status")
        bits = {name: bool(word >> bit & 1) for name, bit in self.status_bits.items()}
        code = self.get(regs, base, "alarm")
        return AxisStatus(
            axis=axis,
            position=self.get(regs, base, "encoder") / self.scale,
            commanded=self.get(regs, base, "commanded") / self.scale,
            velocity=self.get(regs, base, "velocity_actual") / self.scale,
            status_word=word,
            alarm_code=code,
            alarm_name=self.alarm_name(code),
            **{k.lower(): bits.get(k, False) for k in _STATUS_NAMES},
        )

    def move_time(self, distance: float, velocity: float, accel: float, decel: float) -> float:
        """Predicted duration (s) of a rest-to-rest move; 0 or too-high parameters mean the drive's limit."""
        return self.motion.move_time(distance, velocity, accel, decel)


_STATUS_NAMES = ("READY", "ENABLED", "MOVING", "IN_POSITION", "HOMED", "ALARM", "ESTOP",
                 "LIMIT_POSITIVE", "LIMIT_NEGATIVE")


@dataclass(frozen=True)
class AxisStatus:
    """One axis as its status registers showed it (degrees, deg/s). Bits the profile lacks read False."""

    axis: str
    position: float  # encoder
    commanded: float  # profile setpoint
    velocity: float
    status_word: int
    alarm_code: int
    alarm_name: str
    ready: bool = False
    enabled: bool = False
    moving: bool = False
    in_position: bool = False
    homed: bool = False
    alarm: bool = False
    estop: bool = False
    limit_positive: bool = False
    limit_negative: bool = False

    @property
    def faulted(self) -> bool:
        return self.alarm or self.estop or self.alarm_code != 0

    @property
    def arrived(self) -> bool:
        return self.in_position and not self.moving


@dataclass(frozen=True)
class GimbalStatus:
    axes: Mapping[str, AxisStatus]

    def __getitem__(self, axis: str) -> AxisStatus:
        return self.axes[axis]

    @property
    def outer(self) -> AxisStatus:
        return self.axes["outer"]

    @property
    def inner(self) -> AxisStatus:
        return self.axes["inner"]

    @property
    def latched(self) -> list[AxisStatus]:
        """The axes holding an e-stop or an alarm: only a person may clear them (ALARM RESET)."""
        return [a for a in self.axes.values() if a.faulted]


def latch_text(st: AxisStatus) -> str:
    """One axis' latch in words, with the drive's own code: "outer axis: E-STOP latched, alarm 5 (ESTOP)"."""
    what = "E-STOP latched" if st.estop else "alarm latched"
    return f"{st.axis} axis: {what}, alarm {st.alarm_code} ({st.alarm_name})"


class GimbalError(Exception):
    """Base of the driver's errors."""


class GimbalLinkError(GimbalError):
    """The drive did not answer, or the link could not be (re)established."""


class GimbalRequestError(GimbalError):
    """The drive answered a request with a Modbus exception (e.g. ILLEGAL ADDRESS)."""


class GimbalFault(GimbalError):
    """An alarm or e-stop latched on an axis."""

    def __init__(self, code: int, name: str, axis: str, status: AxisStatus | None = None) -> None:
        estop = " with E-STOP latched" if status is not None and status.estop else ""
        super().__init__(f"{axis} axis: {name} (alarm {code}){estop}")
        self.code, self.name, self.axis, self.status = code, name, axis, status

    @classmethod
    def from_status(cls, st: AxisStatus) -> GimbalFault:
        return cls(st.alarm_code, st.alarm_name, st.axis, st)


class GimbalLatched(GimbalError):
    """The gimbal holds an e-stop or an alarm: the station refuses to start on it (a technician clears it)."""

    def __init__(self, axes: list[AxisStatus]) -> None:
        super().__init__("the gimbal is latched: " + "; ".join(latch_text(a) for a in axes))
        self.axes = axes


class MoveTimeout(GimbalError):
    """A move did not arrive in time (e.g. a stall, or a STOP from elsewhere)."""


class MoveInterrupted(GimbalError):
    """This driver replaced or stopped the move (a new move, stop(), disable(), close())."""


class PositionError(GimbalError):
    """The drive reported IN_POSITION but the encoder is outside the profile's tolerance of the target."""


DEFAULT_DRIVE_PROFILE = DriveProfile(
    name="nt-sim-servo",
    scale=1000.0,
    word_order="high_first",
    units={"outer": 1, "inner": 2},
    fields={
        "target": Field(0, "int32"), "velocity": Field(2, "uint32"), "accel": Field(4, "uint32"),
        "decel": Field(6, "uint32"), "operation": Field(8, "uint16"), "command": Field(10, "uint16"),
        "status": Field(16, "uint16"), "alarm": Field(17, "uint16"), "encoder": Field(18, "int32"),
        "commanded": Field(20, "int32"), "velocity_actual": Field(22, "int32"),
    },
    operations={"absolute": 1, "relative": 2},
    commands={"alarm_reset": 16, "disable": 64, "enable": 32, "estop": 4, "stop": 2, "home": 8, "start": 1},
    status_bits={"READY": 0, "ENABLED": 1, "MOVING": 2, "IN_POSITION": 3, "HOMED": 4, "ALARM": 5,
                 "ESTOP": 6, "LIMIT_POSITIVE": 7, "LIMIT_NEGATIVE": 8},
    alarm_codes={"NONE": 0, "MOVE_WHILE_DISABLED": 1, "COMMAND_WHILE_ALARMED": 2, "LIMIT_POSITIVE": 3,
                 "LIMIT_NEGATIVE": 4, "ESTOP": 5, "FOLLOWING_ERROR": 6, "DRIVE_FAULT": 7, "BAD_PARAMETER": 8},
)
