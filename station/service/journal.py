"""The in-flight journal: a small file per bay written before a plate starts and removed once its records
are stored. A station killed mid-cycle leaves the file behind; at the next start (`station serve` or
`station run` on the same data directory) those units are recorded as INTERRUPTED (with the partial recording,
which the MCAP stream reader can still read), so every attempt has a record and the units can be tested again,
and the units still on their ports are rebooted so their RAM holds their stored calibration again.

While a plate runs its process holds a POSIX lock on the bay's lock file: the kernel drops it when the process
dies however it dies, so a journal whose lock can be taken is a dead run's, and one still locked is a live
run's (another `station run` on the same data directory) and is left alone. POSIX locks belong to the process,
not to the open file, so a second Journal in the same process (a service restarted in a test) takes over."""

from __future__ import annotations

import asyncio
import contextlib
import datetime as dt
import fcntl
import json
import logging
import os
import uuid
from pathlib import Path

log = logging.getLogger(__name__)


class JournalBusy(RuntimeError):
    """Another live process is running a plate on this bay with the same data directory."""


class Journal:
    def __init__(self, directory: Path) -> None:
        self.dir = directory
        self.dir.mkdir(parents=True, exist_ok=True)
        self._locks: dict[str, int] = {}  # bay -> the fd holding its lock

    def _path(self, bay: str) -> Path:
        return self.dir / f"{bay}.inflight.json"

    def begin(self, bay: str, entry: dict) -> None:
        if not self._lock(bay):
            raise JournalBusy(f"bay {bay} is running a plate in another process on {self.dir.parent} "
                              f"(pid {self._holder(bay)})")
        self._write(bay, entry | {"pid": os.getpid()})

    def update(self, bay: str, **fields) -> None:
        path = self._path(bay)
        if path.exists():
            self._write(bay, json.loads(path.read_text()) | fields)

    def end(self, bay: str) -> None:
        self._path(bay).unlink(missing_ok=True)
        self.release(bay)

    def release(self, bay: str) -> None:
        """Let go of the bay's lock and keep its entry (for the next start)."""
        fd = self._locks.pop(bay, None)
        if fd is not None:
            os.close(fd)  # closing drops the lock; the lock file stays (unlinking it would race a locker)

    def entries(self) -> list[dict]:
        """Every entry on disk, live or left over, without taking a lock (what retention must not remove)."""
        out = []
        for path in sorted(self.dir.glob("*.inflight.json")):
            with contextlib.suppress(OSError, ValueError):
                out.append(json.loads(path.read_text()))
        return out

    def leftovers(self) -> list[dict]:
        """The entries of plates that no live process is running; their locks are held until `end`/`release`."""
        out = []
        for path in sorted(self.dir.glob("*.inflight.json")):
            bay = path.name.removesuffix(".inflight.json")
            if not self._lock(bay):
                log.info("in-flight journal %s belongs to a live run (pid %s); left alone", path, self._holder(bay))
                continue
            try:
                out.append(json.loads(path.read_text()) | {"_path": str(path)})
            except (OSError, ValueError) as exc:  # a torn write: keep the file for a human, say so
                log.error("in-flight journal %s is unreadable (%s); left in place", path, exc)
                self.release(bay)
        return out

    def _lock(self, bay: str) -> bool:
        if bay in self._locks:
            return True
        fd = os.open(self.dir / f"{bay}.lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:  # EAGAIN or EACCES: another process holds it
            os.close(fd)
            return False
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self._locks[bay] = fd
        return True

    def _holder(self, bay: str) -> str:
        with contextlib.suppress(OSError):
            return (self.dir / f"{bay}.lock").read_text().strip() or "?"
        return "?"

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
        if not serial or not entry.get("record", True) or entry.get("recorded"):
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


async def restore_units(entry: dict, time_scale: float = 1.0) -> list[str]:
    # time_scale 1 by default even on a fast simulator: a few seconds at a start, and sure answers under load
    """Reboot the units of an interrupted plate that are still on their ports: RAM from NVM, so each is back on
    the calibration it had before the plate (or the one it saved). A port whose unit does not identify as the
    serial the journal names is left alone: it may be another unit, or not a unit at all."""
    if entry.get("sim"):
        return []  # an in-process simulated bay: its units died with the process
    pairs = [(p, s) for p, s in zip(entry.get("ports") or [], entry.get("serials") or [], strict=False) if p and s]
    return list(await asyncio.gather(*(_reboot(port, serial, time_scale) for port, serial in pairs)))


async def _reboot(port: str, serial: str, time_scale: float) -> str:
    from station.devices.unit import UnitDriver, UnitLinkLost

    drv = UnitDriver(port, timeout_s=1.0, retries=1, time_scale=time_scale)
    try:
        await drv.open()
        ident = await _patiently(drv.identify)
        if ident.serial != serial:
            return f"{port}: left alone, it holds {ident.serial}, not {serial}"
        await _patiently(drv.reboot)
        return f"{serial} on {port}: rebooted to its stored calibration"
    except UnitLinkLost as exc:
        return f"{serial} on {port}: not rebooted ({exc})"
    except Exception as exc:  # not a unit, another process's port: say so, the others go on
        return f"{serial} on {port}: not rebooted ({type(exc).__name__}: {exc})"
    finally:
        with contextlib.suppress(Exception):
            await drv.close()


async def _patiently(command, patience_s: float = 10.0):
    """A unit the dead process left streaming has a backlog on its line, answers to that process's commands
    among the samples, and those can match this driver's first sequence numbers: ask again until it clears."""
    from station.devices.unit import UnitError, UnitLinkLost

    loop = asyncio.get_running_loop()
    deadline = loop.time() + patience_s
    while True:
        try:
            return await command()
        except UnitLinkLost:
            raise
        except UnitError:
            if loop.time() >= deadline:
                raise
            await asyncio.sleep(0.1)


async def recover(journal: Journal, writer, runs_dir: Path, time_scale: float = 1.0) -> list[str]:
    """At a start: every plate the last process did not finish gets its INTERRUPTED records and its units
    rebooted. Returns one line per plate and unit for the operator. Without a writer (`--no-records`) the
    records wait in the journal for a start that has one."""
    lines = []
    for entry in journal.leftovers():
        bay = entry.get("bay", "?")
        for line in await restore_units(entry, time_scale):
            lines.append(f"{bay}: {line}")
        records = interrupted_records(entry, runs_dir)
        if records and writer is None:
            journal.update(bay, ports=[])  # rebooted once is enough
            journal.release(bay)
            lines.append(f"{bay}: {len(records)} interrupted unit(s) not recorded yet (no records store this time)")
            continue
        for rec in records:
            writer.write_run(rec)  # idempotent by run_id: a crash here and a second recovery store it once
        if records:
            lines.append(f"{bay}: the plate started {_hhmm(entry.get('started'))} was interrupted; "
                         f"{len(records)} unit(s) recorded INTERRUPTED")
        journal.end(bay)
    return lines


def _hhmm(ts) -> str:
    return dt.datetime.fromtimestamp(ts, dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC") if ts else "?"
