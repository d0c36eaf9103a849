"""The hash chain's canonical form: what exactly is hashed for a run and for an audit event.

Runs and audit events share one sequence (`seq`, 1, 2, 3, ... across both tables). Each row stores
`prev_hash` (the previous row's `row_hash`, or GENESIS) and
`row_hash = sha256(canonical_json({"table", "seq", "prev_hash", "content"}))`, where a run's content includes
its measurements and parameters in order. The same functions hash on write, in the bulk loader and in verify,
so any value read back differently from how it was written shows up as an alteration.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Mapping
from datetime import UTC, datetime
from typing import Any, Protocol
from uuid import UUID

GENESIS = "0" * 64

RUN_FIELDS = (
    "run_id",
    "serial",
    "product",
    "attempt",
    "station",
    "bay",
    "slot",
    "operator",
    "recipe_name",
    "recipe_version",
    "recipe_sha256",
    "software_version",
    "fixture_id",
    "started_at",
    "ended_at",
    "outcome",
    "failure_code",
    "failure_message",
    "mcap_path",
    "mcap_sha256",
    "mcap_size",
    "stored_at",
)
MEASUREMENT_FIELDS = ("name", "value", "unit", "low", "high", "outcome")
PARAMETER_FIELDS = ("name", "source", "value", "sigma", "unit")
AUDIT_FIELDS = ("event_id", "at", "actor", "action", "target_table", "target_id", "before", "after")
# Optional run fields (added after records existed): hashed only when set, so older rows keep their hash.
RUN_OPTIONAL_FIELDS = ("fixture_model_version",)
FIXTURE_MODEL_FIELDS = (
    "model_id", "fixture_id", "version", "model", "made_by", "made_at", "recording_path", "recording_sha256",
)
FIXTURE_CHECK_FIELDS = (
    "check_id", "fixture_id", "model_version", "at", "made_by", "passed", "residuals", "recording_path",
)
FLOAT_FIELDS = frozenset({"value", "low", "high", "sigma"})
INT_FIELDS = frozenset({"attempt", "slot", "mcap_size", "fixture_model_version", "version", "model_version"})


class Fields(Protocol):
    """A row read by field name: a dict, or a SQLAlchemy RowMapping (whose keys may also be columns, so it is
    no Mapping[str, Any])."""

    def __getitem__(self, key: str, /) -> Any: ...

    def get(self, key: str, /) -> Any: ...


def ts(value: datetime) -> str:
    """Microsecond UTC text: both engines keep microseconds, so this survives the round trip exactly."""
    return value.astimezone(UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def norm(name: str, value: Any) -> Any:
    """One field in its canonical (JSON) form."""
    return _conv(name)(value)


def canonical_json(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)


def sha256_hex(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _f(x: Any) -> float | None:
    # + 0.0 turns -0.0 into 0.0: SQLite stores integral REALs as integers and loses the sign of zero.
    return None if x is None else float(x) + 0.0


def _i(x: Any) -> int | None:
    return None if x is None else int(x)


def _u(x: Any) -> str | None:
    return None if x is None else str(x)


def _t(x: Any) -> str | None:
    return None if x is None else ts(x)


def _s(x: Any) -> Any:
    if isinstance(x, UUID):
        return str(x)
    return ts(x) if isinstance(x, datetime) else x


def _conv(name: str):
    if name in FLOAT_FIELDS:
        return _f
    if name in INT_FIELDS:
        return _i
    if name == "passed":
        return bool
    if name in ("run_id", "event_id", "model_id", "check_id"):
        return _u
    if name in ("started_at", "ended_at", "stored_at", "at", "made_at"):
        return _t
    return _s


# Per-field converters, resolved once: the bulk loader hashes a million runs through these.
_RUN_CONV = tuple((f, _conv(f)) for f in RUN_FIELDS)
_AUDIT_CONV = tuple((f, _conv(f)) for f in AUDIT_FIELDS)
_FIXTURE_MODEL_CONV = tuple((f, _conv(f)) for f in FIXTURE_MODEL_FIELDS)
_FIXTURE_CHECK_CONV = tuple((f, _conv(f)) for f in FIXTURE_CHECK_FIELDS)


def run_content(run: Fields, measurements: Iterable[Fields], parameters: Iterable[Fields]) -> dict[str, Any]:
    content = {f: conv(run.get(f)) for f, conv in _RUN_CONV}
    for f in RUN_OPTIONAL_FIELDS:
        if run.get(f) is not None:
            content[f] = norm(f, run[f])
    content["measurements"] = [
        {
            "name": m["name"],
            "value": _f(m["value"]),
            "unit": m["unit"],
            "low": _f(m["low"]),
            "high": _f(m["high"]),
            "outcome": m["outcome"],
        }
        for m in measurements
    ]
    content["parameters"] = [
        {
            "name": p["name"],
            "source": p["source"],
            "value": _f(p["value"]),
            "sigma": _f(p["sigma"]),
            "unit": p["unit"],
        }
        for p in parameters
    ]
    return content


def audit_content(event: Fields) -> dict[str, Any]:
    return {f: conv(event.get(f)) for f, conv in _AUDIT_CONV}


def fixture_model_content(row: Fields) -> dict[str, Any]:
    return {f: conv(row.get(f)) for f, conv in _FIXTURE_MODEL_CONV}


def fixture_check_content(row: Fields) -> dict[str, Any]:
    return {f: conv(row.get(f)) for f, conv in _FIXTURE_CHECK_CONV}


def disposition_content(d: dict) -> dict:
    """What a disposition's audit event records (the store writes it; verify compares the dispositions table
    against it). Here with the other contents, so that verify need not import the store."""
    keys = (
        "disposition_id",
        "run_id",
        "serial",
        "kind",
        "actor",
        "justification",
        "new_outcome",
        "details",
        "at",
    )
    out: dict[str, Any] = {k: d.get(k) for k in keys}
    for k in ("disposition_id", "run_id"):
        out[k] = str(out[k])
    out["at"] = ts(out["at"])
    return out


def row_hash(table: str, seq: int, prev_hash: str, content: Mapping[str, Any]) -> str:
    return sha256_hex(
        canonical_json({"table": table, "seq": int(seq), "prev_hash": prev_hash, "content": content})
    )


def head_digest(seq: int, hash_: str) -> str:
    """The text kept outside the database: enough to prove later that the chain still contains this row."""
    return f"{int(seq)}:{hash_}"
