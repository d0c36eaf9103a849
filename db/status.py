"""A unit's current status from its attempts and dispositions (pure; the store feeds it rows).

Rules: the status is the effective outcome of the latest attempt, where an `override` on that attempt replaces
its outcome (the latest override wins); any `scrap` makes the unit SCRAPPED for good; each `retest`
authorises one attempt beyond the recipe's limit. Overrides of earlier attempts change those attempts'
effective outcome (shown by `records show`) but not the unit's status.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from db.models import UnitStatus
from db.policy import Policy


def effective_outcomes(run_rows: Sequence[Any], disposition_rows: Sequence[Any]) -> dict:
    """run_id -> effective outcome; dispositions must be in the order they were made."""
    eff = {r.run_id: r.outcome for r in run_rows}
    for d in disposition_rows:
        if d.kind == "override" and d.run_id in eff:
            eff[d.run_id] = d.new_outcome
    return eff


def unit_status(
    serial: str,
    run_rows: Sequence[Any],
    disposition_rows: Sequence[Any],
    policy: Policy,
    recipe_name: str | None = None,
    max_attempts: int | None = None,
) -> UnitStatus:
    """`run_rows` ordered by attempt (run_id, attempt, outcome, recipe_name); dispositions in order made."""
    retests = sum(1 for d in disposition_rows if d.kind == "retest")
    scrapped = any(d.kind == "scrap" for d in disposition_rows)
    counted = sum(1 for r in run_rows if r.outcome in policy.counted_outcomes)
    latest = run_rows[-1] if run_rows else None
    recipe = recipe_name or (latest.recipe_name if latest is not None else None)
    limit = max_attempts if max_attempts is not None else policy.limit_for(recipe)
    allowed = None if limit is None else limit + retests
    common = {
        "serial": serial,
        "attempts": len(run_rows),
        "counted_attempts": counted,
        "allowed_attempts": allowed,
    }
    if latest is None:
        return UnitStatus(status="UNTESTED", can_test=True, reason="no attempt stored", **common)
    eff = effective_outcomes(run_rows, disposition_rows)[latest.run_id]
    common.update(latest_run_id=latest.run_id, latest_outcome=latest.outcome)
    if scrapped:
        return UnitStatus(
            status="SCRAPPED", can_test=False, reason="unit scrapped by a disposition", **common
        )
    if allowed is not None and counted >= allowed:
        reason = f"{counted} of {allowed} allowed attempts used; a quality retest disposition is required"
        return UnitStatus(status=eff, can_test=False, reason=reason, **common)
    left = "no limit" if allowed is None else f"{allowed - counted} attempt(s) left"
    return UnitStatus(status=eff, can_test=True, reason=left, **common)
