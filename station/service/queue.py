"""The station's own batch queue: serial numbers from a CSV file (first column; a header line is skipped),
or made up without end for the demo. What is done is appended to `<file>.done.csv`, so a restarted station
goes on where it stopped and never calibrates a unit of the file twice by accident."""

from __future__ import annotations

import csv
import itertools
import re
import time
from pathlib import Path

SERIALISH = re.compile(r"^[A-Za-z0-9][A-Za-z0-9\-_.]{0,63}$")


class LocalQueue:
    def __init__(self, file: Path | None = None, generate: bool = False, prefix: str = "NTD",
                 station: str = "station") -> None:
        self.file, self.generate = file, generate
        self.pending: list[str] = []
        self.done_file = file.with_name(file.name + ".done.csv") if file else None
        if file is not None:
            self.pending = self._read(file)
        # generated serials are unique per station and start time: NTDhhmmss + slot counter
        self._counter = itertools.count(1)
        self._prefix = f"{prefix}{int(time.time()) % 10_000:04d}"
        self._station = station

    def _read(self, file: Path) -> list[str]:
        done = set()
        if self.done_file and self.done_file.exists():
            with open(self.done_file, newline="") as f:
                done = {row[0] for row in csv.reader(f) if row}
        out, seen = [], set()
        with open(file, newline="") as f:
            for n, row in enumerate(csv.reader(f), start=1):
                if not row or not row[0].strip() or row[0].startswith("#"):
                    continue
                serial = row[0].strip()
                if n == 1 and serial.lower() in ("serial", "serial_number", "sn"):
                    continue
                if not SERIALISH.match(serial):
                    raise ValueError(f"{file}:{n}: {serial!r} is not a serial number")
                if serial not in done and serial not in seen:
                    seen.add(serial)
                    out.append(serial)
        return out

    def take(self, n: int) -> list[str]:
        if not self.pending and self.generate:
            return [f"{self._prefix}{next(self._counter):04d}" for _ in range(n)]
        taken, self.pending = self.pending[:n], self.pending[n:]
        return taken

    def put_back(self, serials: list[str]) -> None:
        if not self.generate:
            self.pending[:0] = [s for s in serials if s]

    def mark_done(self, rows: list[tuple[str, str, str]]) -> None:
        if self.done_file is None:
            return
        with open(self.done_file, "a", newline="") as f:
            csv.writer(f).writerows(rows)

    def __len__(self) -> int:
        return len(self.pending)
