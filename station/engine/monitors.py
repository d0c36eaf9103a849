"""Tasks that run beside the steps: the stream pump (samples from every unit's buffer into the run's
documents, and each unit's link health) and the gimbal monitor (alarm and e-stop bits raise faults)."""

from __future__ import annotations

import asyncio
import logging
from typing import TYPE_CHECKING

from station.results import Outcome

if TYPE_CHECKING:
    from station.engine.runner import Engine

log = logging.getLogger(__name__)
PUMP_WALL_S = 0.1  # wall time: it only moves what the readers took, and a stalled world waits for them
# On the station's clock (a simulated bay's own time). Both drives' status every 0.2 s: an e-stop or alarm at
# rest is seen within 0.2 s (the drive itself has already stopped; during a move the move's own polls see it
# too). At 0.1 s these reads were 1,712 of a plate's ~2,130 Modbus exchanges and a fifth of its CPU.
GIMBAL_POLL_S = 0.2


async def stream_pump(engine: Engine) -> None:
    while not engine.monitors_stopped:
        pump_once(engine)
        await asyncio.sleep(PUMP_WALL_S)


def pump_once(engine: Engine) -> None:
    for slot in engine.slots:
        drv = slot.driver
        if slot.serial is None or not slot.opened:
            continue
        last = drv.samples.last_tick
        new = drv.samples.since(slot.last_tick + 1) if last is not None and last > slot.last_tick else None
        if new is not None and len(new):
            slot.chunks.append(new)
            slot.last_tick = int(new["tick"][-1])
            engine.units.emit_samples(slot, new)
        if slot.active and not drv.link_ok:
            slot.fail(Outcome.ERROR, "LINK_LOST", f"slot {slot.slot + 1}: the unit's link dropped "
                      f"({drv.link_reason})")
            log.warning("unit %s: link lost", slot.name)


async def gimbal_monitor(engine: Engine) -> None:
    failures = 0
    while not engine.monitors_stopped:
        try:
            status = await engine.gimbal.read()
            failures = 0
        except Exception as exc:  # the driver already retried and reconnected
            failures += 1
            if failures >= 3:
                engine.fault("GIMBAL_LINK", f"the gimbal does not answer: {exc}")
                return
            await engine.sleep(GIMBAL_POLL_S)
            continue
        engine.units.emit_gimbal(status)
        for name, axis in (("outer", status.outer), ("inner", status.inner)):
            if axis.estop:
                engine.estop(f"the gimbal's {name} axis reports an emergency stop (alarm {axis.alarm_code} "
                             f"{axis.alarm_name})", send=False)
                return
            if axis.alarm:
                engine.fault(f"GIMBAL_{axis.alarm_name}", f"the gimbal's {name} axis raised alarm "
                             f"{axis.alarm_code} ({axis.alarm_name})")
                return
        await engine.sleep(GIMBAL_POLL_S)
