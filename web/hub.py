"""The line hub: the dashboard's picture of every station and bay, fed by the stations' reports.

Contract with the station service (the JSON models are in web/line_models.py):
- a station reports its status (StationReport) at least every `heartbeat_s`, and at once on a change;
- the answer (ReportAnswer) carries the commands queued for it, each with an id; the station says in a
  later report what became of each (`acks`);
- a station silent for `offline_after_s` shows offline, and so do its bays.
The demo calls `report` in-process; remote stations POST the same JSON to /api/v1/stations/{name}/report."""

from __future__ import annotations

import time


class LineHub:
    def __init__(self, offline_after_s: float = 3.0, clock=time.time) -> None:
        self.offline_after_s = offline_after_s
        self.clock = clock
        self.stations: dict[str, dict] = {}

    def station_count(self) -> int:
        return len(self.stations)
