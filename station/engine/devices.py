"""The devices as the engine needs them: a `Gimbal` and the plate's `Unit`s, with their status objects.

These are the engine's ports. The drivers (station.devices.gimbal.GimbalDriver, station.devices.unit.UnitDriver)
satisfy them structurally, without importing this module; `_drivers_conform` below makes the type checker prove
it. Anything else that satisfies them can drive a run: the engine's tests use in-process fakes
(tests/engine/fakes.py), and a new kind of hardware needs only a driver with these methods (docs/code-map.md).

The status objects are the drivers' own immutable values, re-exported here: `GimbalStatus` / `AxisStatus`
(station.devices.gimbal_profile) and the unit's wire messages `Identity`, `Status`, `CalData`,
`CalResultEvent` (station.protocol.messages). A fake builds the same values, so the engine reads one shape.

Errors are part of the contract too: the engine tells a gimbal's alarm, timeout and dead link apart by
`GimbalFault`, `GimbalLatched`, `MoveTimeout` and `GimbalError`, and a unit's by `UnitTimeout`,
`UnitPortInUse` and `UnitError`; anything else raised by a device is a crash of the step (STEP_CRASH).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Protocol, runtime_checkable

from station.devices.gimbal_profile import AxisStatus, GimbalStatus
from station.devices.stream_buffer import StreamBuffer
from station.protocol.messages import CalData, CalResultEvent, Identity, Status

__all__ = ["AxisStatus", "CalData", "CalResultEvent", "Gimbal", "GimbalStatus", "Identity", "MoveInProgress", "Status",
           "Unit"]


@runtime_checkable
class MoveInProgress(Protocol):
    """A move in progress (the driver's MoveStatus)."""

    async def wait(self) -> GimbalStatus:
        """The status on arrival; raises GimbalFault, MoveTimeout or GimbalError when it does not arrive."""
        ...


@runtime_checkable
class Gimbal(Protocol):
    """The two-axis gimbal: read its drives, enable, move, stop, e-stop."""

    @property
    def axes(self) -> tuple[str, ...]:
        """The axis names ("outer", "inner")."""
        ...

    async def read(self) -> GimbalStatus:
        """Every axis' status now. Writes nothing."""
        ...

    async def enable(self) -> None:
        """Power every axis on; GimbalFault if a drive refuses (an alarm latched)."""
        ...

    async def move(self, outer: float | None = None, inner: float | None = None, *, velocity: float = 0.0,
                   accel: float = 0.0, decel: float = 0.0) -> MoveInProgress:
        """Start a move to absolute targets (deg, deg/s, deg/s²) and return at once; GimbalFault if an axis
        is latched (nothing is sent then)."""
        ...

    async def stop(self) -> None:
        """Controlled stop of every axis."""
        ...

    async def estop(self) -> None:
        """Emergency stop of every axis (latches on the drives)."""
        ...

    async def stop_unlatched(self, axes: Iterable[str]) -> list[str]:
        """STOP each of `axes` that is not latched (a latched one gets nothing); the axes stopped."""
        ...


@runtime_checkable
class Unit(Protocol):
    """One NT-ARS unit on its line, as the engine drives it through a run."""

    on_frame: Callable[[str, int, int, bytes], None] | None  # (direction, frame type, seq, payload), for the record
    samples: StreamBuffer  # the stream received so far, filled by the driver while streaming
    boots: int  # BOOT events seen: one more than the engine expects means the unit rebooted by itself

    @property
    def link_ok(self) -> bool: ...

    @property
    def link_reason(self) -> str: ...

    def link_stats(self) -> Mapping[str, int | bool]:
        """At least frames, crc_errors, retries, sample_gaps, records."""
        ...

    async def open(self) -> object:
        """Open the port exclusively: UnitPortInUse, or UnitError when it cannot be opened."""
        ...

    async def close(self) -> None: ...

    async def identify(self) -> Identity: ...

    async def status(self) -> Status: ...

    async def get_cal(self, source: int = 0) -> CalData:
        """source 0: the active (RAM) set; 1: the stored (NVM) set."""
        ...

    async def set_cal(self, cal: Mapping[str, Sequence[float]]) -> None: ...

    async def unlock(self) -> None: ...

    async def save(self) -> None: ...

    async def reboot(self) -> Identity | None: ...

    async def stream_start(self, rate_hz: int, content: int) -> None: ...

    async def stream_stop(self) -> None: ...

    async def calibrate(self) -> CalResultEvent:
        """One calibration command: the unit's CAL_RESULT once its capture is done."""
        ...


if TYPE_CHECKING:
    from station.devices.gimbal import GimbalDriver
    from station.devices.unit import UnitDriver

    def _drivers_conform(gimbal: GimbalDriver, unit: UnitDriver) -> tuple[Gimbal, Unit]:
        return gimbal, unit  # mypy fails here when a driver drifts from the protocol the engine uses
