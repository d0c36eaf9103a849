"""Production only on a fixture that was checked recently and passed (`station fixture check`).

A bay with the gate refuses plates while its fixture's last check, read from the records store, is missing,
failed, or older than `check_interval_h`. A technician's reset of the bay overrides it (audited by the bay):
the override holds until a newer check is recorded or for one interval, whichever comes first."""

from __future__ import annotations

import datetime as dt
import time

CODES = ("FIXTURE_CHECK_DUE", "FIXTURE_CHECK_FAILED")
CACHE_S = 5.0  # wall seconds a store read is reused: the feed loop asks every 0.2 s


def _epoch(at) -> float:
    if isinstance(at, int | float):
        return float(at)
    if isinstance(at, str):
        at = dt.datetime.fromisoformat(at)
    if at.tzinfo is None:  # the store keeps UTC (SQLite gives it back without a zone)
        at = at.replace(tzinfo=dt.UTC)
    return at.timestamp()


class FixtureGate:
    def __init__(self, store, fixture_id: str, interval_h: float, clock=time.time) -> None:
        self.store, self.fixture_id, self.interval_h, self.clock = store, fixture_id, interval_h, clock
        self.override: dict | None = None  # {"until": epoch, "check_id": the last check's id then}
        self._cached: tuple[float, dict | None] | None = None

    def last_check(self) -> dict | None:
        now = time.monotonic()
        if self._cached is None or now - self._cached[0] > CACHE_S:
            checks = self.store.fixture_checks(self.fixture_id, 1)
            self._cached = (now, checks[0] if checks else None)
        return self._cached[1]

    def refusal(self) -> tuple[str, str] | None:
        """(alarm code, why) while production must wait for a check, else None."""
        last = self.last_check()
        o = self.override
        if o is not None and self.clock() < o["until"] and o["check_id"] == (last or {}).get("check_id"):
            return None
        fid = self.fixture_id
        run = f"run `station fixture check --fixture-id {fid}` with the reference unit"
        if last is None:
            return "FIXTURE_CHECK_DUE", f"fixture {fid} has never been checked: {run}"
        at = _epoch(last["at"])
        when = dt.datetime.fromtimestamp(at, dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
        if not last["passed"]:
            rms = (last.get("residuals") or {}).get("rms_deg")
            size = f" (residual RMS {rms:.3f}°)" if isinstance(rms, int | float) else ""
            return "FIXTURE_CHECK_FAILED", (f"fixture {fid} failed its last check{size} at {when}: characterise "
                                            f"it again (station fixture characterise), then {run}")
        age_h = (self.clock() - at) / 3600.0
        if age_h > self.interval_h:
            return "FIXTURE_CHECK_DUE", (f"fixture {fid} was last checked {age_h:.1f} h ago ({when}); it must be "
                                         f"checked every {self.interval_h:g} h: {run}")
        return None

    def grant_override(self) -> dict:
        last = self.last_check()
        self.override = {"until": self.clock() + self.interval_h * 3600.0,
                         "check_id": (last or {}).get("check_id")}
        return dict(self.override)
