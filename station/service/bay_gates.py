"""The checks a bay makes before it takes a plate (a mixin of station.service.bay.BayController): a fixture
model to calibrate with, the fixture check's schedule (and a technician's audited override of it), and a
gimbal free of latched e-stops and alarms. Each refusal says why in the operator's words."""

from __future__ import annotations

import logging
import time
from typing import TYPE_CHECKING, Any, Protocol

from station.devices.gimbal import GimbalDriver
from station.devices.gimbal_profile import GimbalError, latch_text
from station.service.fixture_gate import CODES as FIXTURE_CODES

if TYPE_CHECKING:  # bay.py imports this module: its context is named for the checker only
    from station.fixture_use import FixtureUse
    from station.service.bay import ServiceContext
    from station.service.fixture_gate import FixtureGate

log = logging.getLogger("station.service.bay")  # the bay's logger, as before the split


class _Bay(Protocol):
    """What the checks read and call of the controller they are mixed into (the `self` of BayGates' methods)."""

    name: str
    ctx: ServiceContext
    sim: Any  # fixtures.bay.SimBay, which the station does not import
    fixture_id: str
    plate_size: int
    state: str
    alarms: list[dict]
    fixture_gate: FixtureGate | None

    def resolve_fixture(self) -> FixtureUse | None: ...
    def gimbal_url(self) -> str: ...
    def _set_state(self, state: str) -> None: ...
    def _fault(self, code: str, message: str) -> None: ...


class BayGates:
    """BayController's pre-plate checks; they read and fault the controller's own state."""

    def resolve_fixture(self: _Bay) -> FixtureUse | None:
        """The fixture model this bay's plates calibrate with (station.fixture_use.resolve, over every slot of the
        bay); an ideal simulated fixture needs none. Raises FixtureModelMissing when the store has none."""
        from station.fixture_use import FixtureUse, resolve

        given = FixtureUse() if self.sim is not None and getattr(self.sim, "ideal_fixture", False) else None
        return resolve(self.ctx.plan, self.fixture_id, self.ctx.store, given, range(self.plate_size))

    def model_refusal(self: _Bay) -> str | None:
        """Why a plate cannot start for want of a fixture model, or None."""
        from station.fixture_use import FixtureModelMissing

        try:
            self.resolve_fixture()
        except FixtureModelMissing as exc:
            return f"{self.name} refuses to start: {exc}"
        return None

    def check_fixture(self: _Bay) -> str | None:
        """Before a plate: a bay whose fixture check is due or failed faults (FIXTURE_CHECK_*) and refuses,
        saying why; a newer passing check clears that fault by itself. None when the bay may start."""
        if self.fixture_gate is None or self.state not in ("idle", "faulted"):
            return None
        why = self.fixture_gate.refusal()
        ours = [a for a in self.alarms if a["code"] in FIXTURE_CODES]
        if why is None:
            if ours and len(ours) == len(self.alarms):
                self.alarms = []
                self._set_state("idle")
            return None
        code, text = why
        if [a["code"] for a in ours] != [code]:
            self.alarms = [a for a in self.alarms if a["code"] not in FIXTURE_CODES]
            self._fault(code, text)
        return f"{self.name} refuses to start: {text} (or a technician resets the bay to override, audited)"

    def _override_fixture(self: _Bay, operator: str | None, reason: str | None, command_id: str | None,
                          alarms: list[dict]) -> str:
        """A technician's reset of a bay that refused for its fixture check: production goes on, audited."""
        if not alarms or self.fixture_gate is None:
            return ""
        o = self.fixture_gate.grant_override()
        store = self.ctx.store
        try:
            store.record_event(operator or "unknown", "bay.fixture_override", "bays", f"{self.ctx.station}/{self.name}",
                               before={"alarms": [{k: a[k] for k in ("code", "message")} for a in alarms]},
                               after={"until": o["until"], "check_id": o["check_id"], "reason": reason,
                                      "command_id": command_id, "fixture_id": self.fixture_gate.fixture_id})
        except Exception:
            log.exception("bay %s: could not record the fixture override's audit event", self.name)
        until = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(o["until"]))
        return f"; fixture check overridden until {until} or the next check"

    async def check_gimbal(self: _Bay) -> str | None:
        """Before a plate: an idle bay whose gimbal holds an e-stop or alarm faults (with the drive's code)
        and refuses; returns why, or None. A gimbal that does not answer is left to the run's own checks."""
        if self.state != "idle":
            return None
        try:
            async with GimbalDriver(self.gimbal_url(), timeout_s=1.0, retries=0, time_scale=self.ctx.speed) as g:
                latched = (await g.read()).latched
        except (GimbalError, OSError) as exc:
            log.warning("bay %s: cannot read the gimbal before a plate: %s", self.name, exc)
            return None
        if not latched or self.state != "idle":
            return None
        text = "the gimbal is latched: " + "; ".join(latch_text(a) for a in latched)
        self._fault("GIMBAL_LATCHED", text)
        return f"{self.name} refuses to start: {text}; a technician must reset the bay (clears it)"
