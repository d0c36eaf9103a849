"""The in-flight journal: a small file per bay written before a plate starts and removed once its records
are stored. A station killed mid-cycle leaves the file behind; at the next start the service records those
units as INTERRUPTED (with the partial recording, which the MCAP stream reader can still read), so every
attempt has a record and the units can be tested again."""

from __future__ import annotations

import datetime as dt
import json
import logging
import os
import uuid
from pathlib import Path

log = logging.getLogger(__name__)


class Journal:
    def __init__(self, directory: Path) -> None:
        self.dir = directory
        self.dir.mkdir(parents=True, exist_ok=True)

    def _path(self, bay: str) -> Path:
        return self.dir / f"{bay}.inflight.json"

    def begin(self, bay: str, entry: dict) -> None:
        self._write(bay, entry)

    def update(self, bay: str, **fields) -> None:
        path = self._path(bay)
        if path.exists():
            self._write(bay, json.loads(path.read_text()) | fields)

    def end(self, bay: str) -> None:
        self._path(bay).unlink(missing_ok=True)

    def leftovers(self) -> list[dict]:
        out = []
        for path in sorted(self.dir.glob("*.inflight.json")):
            try:
                out.append(json.loads(path.read_text()) | {"_path": str(path)})
            except (OSError, ValueError) as exc:  # a torn write: keep the file for a human, say so
                log.error("in-flight journal %s is unreadable (%s); left in place", path, exc)
        return out

    def _write(self, bay: str, entry: dict) -> None:
        tmp = self._path(bay).with_suffix(".tmp")
        with open(tmp, "w") as f:
            json.dump(entry, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self._path(bay))  # atomic: the journal is either the old entry or the new one


def interrupted_records(entry: dict, runs_dir: Path, now: dt.datetime | None = None) -> list:
    """The records of a plate that never finished: one INTERRUPTED attempt per scanned unit."""
    from db.models import RunRecord

    now = now or dt.datetime.now(dt.UTC)
    mcap = _partial_recording(runs_dir, entry.get("run_uid"))
    out = []
    for slot, serial in enumerate(entry["serials"], start=1):
        if not serial:
            continue
        out.append(RunRecord(
            run_id=uuid.uuid5(uuid.NAMESPACE_URL, f"interrupted:{entry['plate_id']}:{slot}"),  # idempotent
            serial=serial, station=entry["station"], bay=entry["bay"], slot=slot, operator=entry["operator"],
            recipe_name=entry["recipe_name"], recipe_version=entry["recipe_version"],
            recipe_sha256=entry["recipe_sha256"], software_version=entry["software_version"],
            fixture_id=entry["fixture_id"], started_at=dt.datetime.fromtimestamp(entry["started"], dt.UTC),
            ended_at=now, outcome="INTERRUPTED", failure_code="STATION_STOPPED",
            failure_message="the station stopped during the cycle (killed or lost power); recorded at its "
                            "next start — the unit kept its previous calibration unless it was saved",
            mcap_path=str(mcap) if mcap else None, mcap_size=mcap.stat().st_size if mcap else None))
    return out


def _partial_recording(runs_dir: Path, run_uid: str | None) -> Path | None:
    if not run_uid:
        return None
    found = sorted(runs_dir.glob(f"*_{run_uid[:8]}.mcap"))
    return found[-1] if found else None
