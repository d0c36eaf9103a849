"""The bay as `station fixture characterise|check` (station/fixture_run.py) drives it: the gimbal and the
reference units over the ordinary drivers, or an in-process simulated bay, and the moves and captures of the
routine (a pose approached from below, a capture, the ring-down measurement, the re-seat)."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from station.calib.fixture_fit import RefCapture

if TYPE_CHECKING:  # the drivers and the simulator are imported when a session opens
    from fixtures.bay import BaySettings, SimBay
    from station.clock import Clock
    from station.devices.gimbal import GimbalDriver
    from station.devices.unit import UnitDriver

APPROACH_DEG = 3.0  # every pose from 3° below on both axes
SETTLE_S = 0.5  # the recipe's settle: covers a realistic fixture's ring-down (tests/fixtures)
CAPTURE_S = 2.0
# the ring-down: a stop of each axis alone from the recipe's 360 °/s², then 2 s of the units' gyros
RING_MOVES = [((90.0, 0.0), (0.0, 0.0)), ((0.0, 90.0), (0.0, 0.0))]  # (target, back), each from level
RING_LISTEN_S = 2.0


class FixtureRunError(Exception):
    """A characterisation or check that cannot go on: one line for the technician."""


def _sim_settings(args, units: int | None = None) -> BaySettings:
    from fixtures.bay import BaySettings  # the simulator, only when asked for

    try:
        return BaySettings(units=units or args.sim, speed=args.speed, seed=args.seed, modbus_port=0,
                           fixture_seed=args.fixture_seed, fixture_drift_deg_per_hour=args.fixture_drift,
                           fixture_drift_max_deg=args.fixture_drift_max)
    except ValueError as exc:
        raise FixtureRunError(str(exc)) from None


# ---- the bay ---------------------------------------------------------------------------------------------
@dataclass
class Ref:
    serial: str
    slot: int
    driver: UnitDriver


class Session:
    """The gimbal and the reference units, over the ordinary drivers (or an in-process simulated bay)."""

    def __init__(self, args, slots: list[int], settings: BaySettings | None = None) -> None:
        self.args, self.slots, self.speed = args, slots, args.speed
        self.settings = settings  # --sim: the bay's BaySettings (default: from the arguments)
        self.sim: SimBay | None = None
        self._clock: Clock | None = None  # a simulated bay's own world clock, else the wall clock (scaled)
        self._gimbal: GimbalDriver | None = None
        self.refs: list[Ref] = []

    @property
    def clock(self) -> Clock:
        """The session's time (station.clock); there is one once the session is open."""
        if self._clock is None:
            raise RuntimeError("the fixture session is not open")
        return self._clock

    @property
    def gimbal(self) -> GimbalDriver:
        if self._gimbal is None:
            raise RuntimeError("the fixture session is not open")
        return self._gimbal

    async def __aenter__(self) -> Session:
        from station.clock import WallClock
        from station.devices.gimbal import GimbalDriver
        from station.devices.gimbal_profile import GimbalError
        from station.devices.unit import UnitDriver, UnitError

        a = self.args
        clock: Clock
        if a.sim is not None:
            url, ports, clock = await self._start_sim()  # in this process the world is the time master
        else:
            url, ports, clock = a.gimbal, list(a.unit), WallClock(self.speed)
        self._clock = clock
        try:
            self._gimbal = gimbal = GimbalDriver(url, time_scale=self.speed, clock=clock)
            await gimbal.connect()
            st = await gimbal.read()
            if st.latched:
                raise FixtureRunError(f"the gimbal holds {st.latched}: a technician clears it first "
                                      "(station gimbal clear)")
            await gimbal.enable()
            for port, slot in zip(ports, self.slots, strict=True):
                drv = await UnitDriver(port, time_scale=self.speed, clock=clock).open()
                self.refs.append(Ref((await drv.identify()).serial, slot, drv))
        except (GimbalError, UnitError, ValueError) as exc:
            await self.__aexit__()
            raise FixtureRunError(str(exc)) from None
        except BaseException:
            await self.__aexit__()
            raise
        return self

    async def _start_sim(self) -> tuple[str, list[str], Clock]:
        """The simulated bay's gimbal URL, its units' ports and its world clock."""
        from fixtures.bay import SimBay  # the simulator, only when asked for
        from fixtures.reference import make_reference, seat

        settings = self.settings or _sim_settings(self.args, len(self.slots))
        self.sim = sim = await SimBay(settings).start()
        for u, slot in zip(sim.units, self.slots, strict=True):
            make_reference(u)
            seat(u, sim.fixture, slot, 0.0)
        self._seat = seat
        ep = sim.endpoints()
        return f"tcp://{ep['modbus']['host']}:{ep['modbus']['port']}", [u.port.path for u in sim.units], sim.world

    async def __aexit__(self, *exc) -> None:
        for r in self.refs:
            await r.driver.close()
        if self._gimbal is not None:
            with contextlib.suppress(Exception):  # park; a gimbal that faulted is left where it is
                await self._gimbal.move_to(0.0, 0.0, velocity=90.0, accel=360.0)
            await self._gimbal.close()
        if self.sim is not None:
            await self.sim.stop()

    async def sleep(self, sim_s: float) -> None:
        await self.clock.sleep(sim_s)

    async def pose(self, outer: float, inner: float) -> None:
        await self.gimbal.move_to(outer - APPROACH_DEG, inner - APPROACH_DEG, velocity=180.0, accel=360.0)
        await self.gimbal.move_to(outer, inner, velocity=180.0, accel=360.0)
        await self.sleep(SETTLE_S)

    async def capture(self, outer: float, inner: float, seat_deg: float) -> list[RefCapture]:
        """Every unit's 2 s of calibrated accel; the stream runs only meanwhile (500 Hz of parsing per unit
        between captures would only load the host)."""
        from station.protocol.messages import Content

        n = round(CAPTURE_S * 500)
        firsts: dict[str, int] = {}
        for r in self.refs:
            await r.driver.stream_start(500, int(Content.CAL))
            st = await r.driver.status()
            firsts[r.serial] = r.driver.samples.unwrap(st.tick) + 1
        await self.sleep(CAPTURE_S)
        deadline = self.clock.now() + 5.0  # the stream arrives a little after the unit's time
        out = []
        for r in self.refs:
            while True:
                rec = r.driver.samples.window(firsts[r.serial], firsts[r.serial] + n)
                if len(rec) >= n or self.clock.now() > deadline:
                    break
                await self.clock.sleep(0.02)
            await r.driver.stream_stop()
            if len(rec) < n // 2:
                raise FixtureRunError(f"slot {r.slot + 1} ({r.serial}): samples stopped arriving")
            a = np.stack([rec["ax"], rec["ay"], rec["az"]], axis=1).astype(float)
            out.append(RefCapture(r.slot, outer, inner, a.mean(axis=0), a.std(axis=0, ddof=1) / np.sqrt(len(a)),
                                  seat_deg, r.serial))
        return out

    async def ring_settle(self, progress: Callable[[str], None]) -> float:
        """The fixture's settle, measured: each axis stops alone from 360 °/s² with the reference units
        streaming, and station.calib.ringdown.measured_settle says how long after in-position their gyros
        took to be still; the longest of every unit and axis."""
        from station.calib.ringdown import measured_settle
        from station.protocol.messages import Content

        n, worst = round(RING_LISTEN_S * 500), 0.0
        await self.gimbal.move_to(0.0, 0.0, velocity=180.0, accel=360.0)
        for target, back in RING_MOVES:
            for r in self.refs:
                await r.driver.stream_start(500, int(Content.CAL))
            await self.gimbal.move_to(*target, velocity=180.0, accel=360.0)
            firsts = {r.serial: r.driver.samples.unwrap((await r.driver.status()).tick) + 1 for r in self.refs}
            await self.sleep(RING_LISTEN_S)
            deadline = self.clock.now() + 5.0
            for r in self.refs:
                while len(rec := r.driver.samples.window(firsts[r.serial], firsts[r.serial] + n)) < n:
                    if self.clock.now() > deadline:
                        raise FixtureRunError(f"slot {r.slot + 1} ({r.serial}): samples stopped arriving")
                    await self.clock.sleep(0.02)
                await r.driver.stream_stop()
                worst = max(worst, measured_settle(np.stack([rec["gx"], rec["gy"]], axis=1), 500.0))
            progress(f"ring-down after a stop at {target}: settle {worst:.2f} s so far")
            await self.gimbal.move_to(*back, velocity=180.0, accel=360.0)
        return worst

    async def run_poses(self, poses: Sequence[tuple[float, float]], seat_deg: float,
                        progress: Callable[[str], None]) -> list[RefCapture]:
        caps = []
        for k, (o, i) in enumerate(poses):
            await self.pose(o, i)
            caps += await self.capture(o, i, seat_deg)
            progress(f"seat {seat_deg:g}°, pose {k + 1}/{len(poses)} ({o:g}, {i:g})")
        return caps

    async def reseat(self, seat_deg: float) -> None:
        """The technician turns every reference unit in its slot (with --sim, the simulator does)."""
        where = ", ".join(str(r.slot + 1) for r in self.refs)
        if self.sim is not None:
            for r in self.refs:
                self._seat(self.sim.unit(r.serial), self.sim.fixture, r.slot, seat_deg)
            return
        await self.gimbal.move_to(0.0, 0.0, velocity=90.0, accel=360.0)
        msg = f"turn the reference unit 180° in slot {where} (its cable stays plugged in) and press Enter: "
        try:
            await asyncio.to_thread(input, msg)
        except EOFError:
            raise FixtureRunError("no technician to re-seat the reference unit (stdin closed)") from None
