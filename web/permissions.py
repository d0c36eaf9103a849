"""Who may do what: one table, read by every route. Deny by default: a permission not listed for a role is
refused, and a route that names no permission cannot be reached by anyone but an admin."""

from __future__ import annotations

# Permissions name an action on a resource. Reads are split from writes so quality can read everything
# and still only append dispositions.
PERMISSIONS: dict[str, str] = {
    "line.read": "see the line status, stations, bays and alarms",
    "run.start": "start a plate run on a bay (operator's screen, automation)",
    "run.control": "abort or stop the run in hand",
    "run.pause": "pause and resume a run (maintenance)",
    "batch.submit": "queue a batch of serial numbers for the line",
    "batch.read": "see the batch queue",
    "records.read": "search records, see a unit's history, download recordings, export",
    "analytics.read": "yield, Pareto, control charts, Cpk",
    "disposition.add": "append a disposition (override, retest, scrap, correction) with a justification",
    "audit.read": "read the audit trail and verify the hash chain",
    "users.manage": "create users, change roles, disable users, issue and revoke API tokens",
    "station.report": "a station service: report its own station's status, receive its commands and work",
}

_OPERATOR = {"line.read", "run.start", "run.control", "records.read", "batch.read"}
ROLE_PERMISSIONS: dict[str, frozenset[str]] = {
    "operator": frozenset(_OPERATOR),
    "technician": frozenset(_OPERATOR | {"run.pause", "batch.submit", "analytics.read"}),
    "quality": frozenset({"line.read", "batch.read", "records.read", "analytics.read", "audit.read",
                          "disposition.add"}),
    # people never report as a station: only a station account, and only as the station it is bound to
    "admin": frozenset(PERMISSIONS) - {"station.report"},
    "station": frozenset({"station.report"}),
}


def allowed(role: str | None, permission: str) -> bool:
    return permission in ROLE_PERMISSIONS.get(role or "", frozenset())
