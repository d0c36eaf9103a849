"""Recordings retention: the policy `station serve` applies (`[retention]` in station.toml: max_age_days,
max_total_mb, interval_s; station/service/service.py runs it at start and every interval_s). The oldest
recordings go first; records never do. Each removal is first audited in the records store
(`recording.removed`, with the file's name, size and SHA-256, in the hash chain), then written to
`removed.jsonl` beside the recordings (the dashboard reads it to say why a run's recording is gone), then the
file is deleted. See docs/operations.md."""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import logging
import time
from collections.abc import Collection
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)

REMOVED_LOG = "removed.jsonl"
ACTION = "recording.removed"
# a file written to within this long may be a plate's recording in progress (the recorder flushes every second)
BUSY_S = 600.0


@dataclass(frozen=True)
class RetentionPolicy:
    max_age_days: float | None = None
    max_total_mb: float | None = None

    @property
    def active(self) -> bool:
        return self.max_age_days is not None or self.max_total_mb is not None

    def as_dict(self) -> dict:
        return {"max_age_days": self.max_age_days, "max_total_mb": self.max_total_mb}


def recordings(runs_dir: Path) -> list[Path]:
    """The recordings under `runs_dir`, oldest first (by modification time, then name)."""
    files = [p for p in runs_dir.glob("*.mcap") if p.is_file()]
    return sorted(files, key=lambda p: (p.stat().st_mtime, p.name))


def disk_use(runs_dir: Path, policy: RetentionPolicy | None = None) -> dict:
    files = recordings(runs_dir) if runs_dir.is_dir() else []
    return {"files": len(files), "bytes": sum(p.stat().st_size for p in files),
            **(policy or RetentionPolicy()).as_dict()}


def due(files: list[Path], policy: RetentionPolicy, now: float, keep: Collection[str]) -> list[tuple[Path, str]]:
    """The files the policy removes, oldest first, each with why ("age" or "size")."""
    candidates = [p for p in files if now - p.stat().st_mtime > BUSY_S
                  and not any(p.stem.endswith("_" + k) for k in keep)]
    out: list[tuple[Path, str]] = []
    if policy.max_age_days is not None:
        cutoff = now - policy.max_age_days * 86400
        out += [(p, "age") for p in candidates if p.stat().st_mtime < cutoff]
    if policy.max_total_mb is not None:
        gone = {p for p, _ in out}
        total = sum(p.stat().st_size for p in files if p not in gone)
        for p in candidates:
            if total <= policy.max_total_mb * 1e6:
                break
            if p not in gone:
                out.append((p, "size"))
                total -= p.stat().st_size
    return out


def sha256_of(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def apply_retention(runs_dir: Path, policy: RetentionPolicy, store, actor: str, keep: Collection[str] = (),
                    now: float | None = None) -> list[dict]:
    """Remove what the policy says, each removal audited in `store` (a RecordStore's `record_event`) before the
    file goes; a removal whose audit event cannot be written is not made. `keep`: run-uid prefixes (the
    files' name ends) of plates in progress. Returns the removals."""
    if not policy.active or not runs_dir.is_dir():
        return []
    now = time.time() if now is None else now
    done = []
    for path, why in due(recordings(runs_dir), policy, now, keep):
        st = path.stat()
        entry = {"file": path.name, "path": str(path), "size": st.st_size, "sha256": sha256_of(path),
                 "modified_at": _iso(st.st_mtime), "removed_at": _iso(now), "reason": why,
                 "policy": policy.as_dict()}
        try:
            eid = store.record_event(actor, ACTION, "recordings", path.name, before=entry,
                                     after={"reason": why, "policy": policy.as_dict()})
        except Exception:
            log.exception("retention: could not audit the removal of %s; it stays", path.name)
            continue
        entry["audit_event_id"] = str(eid)
        with open(runs_dir / REMOVED_LOG, "a") as f:
            f.write(json.dumps(entry) + "\n")
        path.unlink()
        log.info("retention: removed %s (%d bytes, %s, sha256 %s)", path.name, st.st_size, why, entry["sha256"])
        done.append(entry)
    return done


def removed_entry(path: Path) -> dict | None:
    """What `removed.jsonl` beside `path` says of its removal, if the retention policy removed it."""
    log_file = path.parent / REMOVED_LOG
    try:
        lines = log_file.read_text().splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        try:
            e = json.loads(line)
        except ValueError:
            continue
        if e.get("file") == path.name:
            return e
    return None


def _iso(t: float) -> str:
    return dt.datetime.fromtimestamp(t, dt.UTC).isoformat(timespec="seconds")
