"""The line hub: the dashboard's picture of every station and bay, fed by the stations' reports.

Contract with the station service (the JSON models are in web/line_models.py):
- a station reports its status (StationReport) at least every `heartbeat_s`, and at once on a change;
- the answer (ReportAnswer) carries the commands queued for it, each with an id; the station says in a
  later report what became of each (`acks`);
- a station silent for `offline_after_s` shows offline, and so do its bays.
The demo calls `report` in-process; remote stations POST the same JSON to /api/v1/stations/{name}/report.

A command's life: queued (accepted by `command`) -> delivered (in a report's answer) -> ok | failed (the
station's ack, with its message). A queued command whose station goes offline fails at once, and a delivered
one never acknowledged fails after `ack_timeout_s`: a start must not wake up minutes later on a line that
has moved on.

The hub may be fed from another thread's event loop (the demo's station), so its state sits behind a lock
and change notifications reach each listener's own loop with call_soon_threadsafe."""

from __future__ import annotations

import asyncio
import inspect
import logging
import threading
import time
import uuid
from collections import OrderedDict
from collections.abc import Callable
from datetime import datetime, timedelta

from web.line_models import Command, ReportAnswer, StationReport

# which bay states each command may be given in; everything else is refused with 409
ALLOWED_IN: dict[str, frozenset[str]] = {
    "start": frozenset({"idle"}),
    "abort": frozenset({"loading", "running", "paused", "stopping"}),
    "stop": frozenset({"running", "paused"}),
    "pause": frozenset({"running"}),
    "resume": frozenset({"paused"}),
    "reset": frozenset({"faulted"}),
    "clear": frozenset({"idle", "faulted"}),
}
OPEN = ("queued", "delivered")
log = logging.getLogger(__name__)
KEEP_COMMANDS = 2000  # finished commands remembered for GET /commands/{id}


class CommandError(Exception):
    """A command the hub refuses; `status` is the HTTP status the API answers with."""

    status = 422

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class NotFound(CommandError):
    status = 404


class Conflict(CommandError):
    status = 409


class Invalid(CommandError):
    status = 422


class LineHub:
    def __init__(self, offline_after_s: float = 3.0, clock=time.time, ack_timeout_s: float = 30.0,
                 summary_ttl_s: float = 2.0) -> None:
        self.offline_after_s = offline_after_s
        self.clock = clock
        self.ack_timeout_s = ack_timeout_s
        self.summary_ttl_s = summary_ttl_s
        self.stations: dict[str, dict] = {}  # name -> {"report": dict, "received": float, "reporter": str}
        self.commands: OrderedDict[str, dict] = OrderedDict()  # id -> tracking record, oldest first
        self.dispatchers: list[Callable] = []  # dispatcher(report) -> list[Command] (or an awaitable of it)
        self.version = 0
        self.closed = False  # set by close(): event streams end so the server can shut down
        self._lock = threading.RLock()
        self._listeners: set[tuple[asyncio.AbstractEventLoop, asyncio.Event]] = set()
        self._online: dict[str, bool] = {}  # the online state last announced, per station
        self._watchdogs: dict[asyncio.AbstractEventLoop, asyncio.Task] = {}
        self._summary: tuple[float, dict] | None = None

    def station_count(self) -> int:
        return len(self.stations)

    # -- reports ------------------------------------------------------------------------------------------

    async def report(self, report: StationReport, reporter: str) -> ReportAnswer:
        """Take a station's status; answer with the commands waiting for it and the dispatchers' work."""
        self.ensure_watchdog()
        now = self.clock()
        with self._lock:
            self.stations[report.station] = {"report": report.model_dump(), "received": now, "reporter": reporter}
            self._online[report.station] = True
            for ack in report.acks:
                c = self.commands.get(ack.id)
                if c is not None and c["station"] == report.station and c["status"] in OPEN:
                    c.update(status="ok" if ack.ok else "failed", message=ack.message, done_at=now)
            out = []
            for c in self.commands.values():
                if c["station"] == report.station and c["status"] == "queued":
                    c.update(status="delivered", delivered_at=now)
                    out.append(_command(c))
            # a bay with a start already in flight is not idle for the dispatchers, or it would get two plates
            busy = {c["bay"] for c in self.commands.values()
                    if c["station"] == report.station and c["type"] == "start" and c["status"] in OPEN}
        for dispatch in list(self.dispatchers):
            view = _masked(report, busy)
            try:
                if inspect.iscoroutinefunction(dispatch) or inspect.iscoroutinefunction(type(dispatch).__call__):
                    got = await dispatch(view)
                else:  # a plain function may query a database: keep it off the event loop
                    got = await asyncio.to_thread(dispatch, view)
            except Exception:  # one broken dispatcher must not cut the station off from its commands
                log.exception("line hub: dispatcher %r failed on %s's report", dispatch, report.station)
                continue
            for cmd in got or ():
                with self._lock:
                    self._track(report.station, cmd, status="delivered", delivered_at=now)
                out.append(cmd)
                if cmd.type == "start":
                    busy.add(cmd.bay)
        self._expire(now)
        self._changed()
        return ReportAnswer(commands=out)

    # -- commands -----------------------------------------------------------------------------------------

    def command(self, station: str, bay: str, type: str, serials: list[str | None] | None = None,
                operator: str | None = None, reason: str | None = None, batch_id: str | None = None,
                check_serial: Callable[[str], object] | None = None) -> Command:
        """Queue a command for a bay, after checking it can be carried out now. Raises NotFound (404),
        Conflict (409) or Invalid (422). `check_serial` (the store's pattern check) raises ValueError."""
        if type not in ALLOWED_IN:
            raise Invalid(f"unknown command {type!r}: one of {', '.join(ALLOWED_IN)}")
        serials = list(serials or [])
        if serials and type != "start":
            raise Invalid(f"serial numbers only go with start, not {type}")
        with self._lock:
            st = self.stations.get(station)
            if st is None:
                raise NotFound(f"no station {station!r} has reported to this dashboard")
            if not self._is_online(st, self.clock()):
                raise Conflict(f"station {station} is offline (no report for {self._age(st):.0f} s)")
            b = next((b for b in st["report"]["bays"] if b["bay"] == bay), None)
            if b is None:
                names = ", ".join(x["bay"] for x in st["report"]["bays"]) or "none"
                raise NotFound(f"station {station} has no bay {bay!r} (bays: {names})")
            if b["state"] not in ALLOWED_IN[type]:
                want = " or ".join(sorted(ALLOWED_IN[type]))
                raise Conflict(f"cannot {type} bay {station}/{bay}: it is {b['state']} (must be {want})")
            if type == "start":
                self._check_start(b, serials, check_serial)
                pending = [c for c in self.commands.values() if c["station"] == station and c["bay"] == bay
                           and c["type"] == "start" and c["status"] in OPEN]
                if pending:
                    raise Conflict(f"a start for bay {station}/{bay} is already {pending[0]['status']} "
                                   f"(command {pending[0]['id']})")
            cmd = Command(id=uuid.uuid4().hex[:16], type=type, bay=bay, serials=serials if type == "start" else [],
                          operator=operator, batch_id=batch_id, reason=reason)
            self._track(station, cmd, status="queued")
        self._changed()
        return cmd

    @staticmethod
    def _check_start(bay: dict, serials: list, check_serial) -> None:
        if len(serials) > bay["plate_size"]:
            raise Invalid(f"{len(serials)} serial numbers for a plate of {bay['plate_size']} slots")
        given = [s.strip() if isinstance(s, str) else None for s in serials]
        given = [s or None for s in given]
        if not any(given):
            raise Invalid("no serial numbers: scan at least one unit")
        seen: dict[str, int] = {}
        for i, s in enumerate(given, 1):
            if s is None:
                continue
            if s in seen:
                raise Invalid(f"serial {s} is in slot {seen[s]} and slot {i}")
            seen[s] = i
            if check_serial is not None:
                try:
                    check_serial(s)
                except ValueError as exc:
                    raise Invalid(f"slot {i}: {exc}") from exc
        serials[:] = given

    def _track(self, station: str, cmd: Command, status: str, delivered_at: float | None = None) -> None:
        now = self.clock()
        self.commands[cmd.id] = {**cmd.model_dump(), "station": station, "status": status, "message": "",
                                 "created_at": now, "delivered_at": delivered_at, "done_at": None}
        while len(self.commands) > KEEP_COMMANDS:
            oldest = next(iter(self.commands))
            if self.commands[oldest]["status"] in OPEN:
                break  # never forget a command still in flight
            del self.commands[oldest]

    def get_command(self, command_id: str) -> dict | None:
        with self._lock:
            c = self.commands.get(command_id)
            return dict(c) if c else None

    def _expire(self, now: float) -> bool:
        """Fail the commands that can no longer be carried out; True when any changed."""
        changed = False
        with self._lock:
            for c in self.commands.values():
                if c["status"] == "queued":
                    st = self.stations.get(c["station"])
                    if st is None or not self._is_online(st, now):
                        c.update(status="failed", done_at=now,
                                 message="the station went offline before it collected the command")
                        changed = True
                elif c["status"] == "delivered" and now - c["delivered_at"] > self.ack_timeout_s:
                    c.update(status="failed", done_at=now,
                             message=f"the station did not acknowledge the command within {self.ack_timeout_s:g} s")
                    changed = True
        return changed

    # -- the picture --------------------------------------------------------------------------------------

    def _age(self, st: dict) -> float:
        return max(0.0, self.clock() - st["received"])

    def _is_online(self, st: dict, now: float) -> bool:
        return now - st["received"] <= self.offline_after_s

    def snapshot(self) -> dict:
        """Every station and bay as the UI shows them: an offline station's bays read "offline" (their last
        reported state stays in `reported_state`), each bay with its recent commands."""
        now = self.clock()
        with self._lock:
            recent: dict[tuple[str, str], list[dict]] = {}
            for c in reversed(self.commands.values()):
                lst = recent.setdefault((c["station"], c["bay"]), [])
                if len(lst) < 5:
                    lst.append(dict(c))
            stations = []
            for name in sorted(self.stations):
                st = self.stations[name]
                r = st["report"]
                online = self._is_online(st, now)
                bays = []
                for b in r["bays"]:
                    view = {**b, "reported_state": b["state"], "commands": recent.get((name, b["bay"]), [])}
                    if not online:
                        view["state"] = "offline"
                    bays.append(view)
                stations.append({
                    "station": name, "online": online, "version": r["version"], "reporter": st["reporter"],
                    "received_at": st["received"], "age_s": round(max(0.0, now - st["received"]), 3),
                    "station_time": r["time"], "heartbeat_s": r["heartbeat_s"],
                    "forward_pending": r["forward_pending"], "forward_error": r["forward_error"], "bays": bays,
                    "recordings": r.get("recordings"),
                })
            return {"version": self.version, "time": now, "offline_after_s": self.offline_after_s,
                    "stations": stations}

    def summary(self, store, ttl_s: float | None = None) -> dict:
        """Today's units, first-pass yield and units per hour (units whose first attempt started in the last 60
        minutes), for the line and per bay,
        from the records store; cached for `summary_ttl_s` because every screen on the line asks on every change."""
        ttl = self.summary_ttl_s if ttl_s is None else ttl_s
        now = self.clock()
        cached = self._summary
        if cached is not None and now - cached[0] < ttl:
            return cached[1]
        import sqlalchemy as sa

        from db.queries import RunFilter, yields
        from db.schema import runs

        local_now = datetime.fromtimestamp(now).astimezone()
        midnight = local_now.replace(hour=0, minute=0, second=0, microsecond=0)
        hour_ago = local_now - timedelta(hours=1)
        first = runs.alias("first")  # a unit counts where and when its first attempt started
        passed = sa.func.sum(sa.case((first.c.outcome == "PASS", 1), else_=0))
        with store.engine.connect() as conn:
            y = yields(conn, RunFilter(since=midnight))
            runs_today = conn.execute(sa.select(sa.func.count()).select_from(runs)
                                      .where(runs.c.started_at >= midnight)).scalar_one()
            # units, like `units` today: a unit's retest in the hour is not another unit
            last_hour = conn.execute(sa.select(sa.func.count()).select_from(runs)
                                     .where(runs.c.attempt == 1, runs.c.started_at >= hour_ago)).scalar_one()
            per_bay = conn.execute(
                sa.select(first.c.station, first.c.bay, sa.func.count().label("units"), passed.label("fp"),
                          sa.func.sum(sa.case((first.c.started_at >= hour_ago, 1), else_=0)).label("hour"))
                .where(first.c.attempt == 1, first.c.started_at >= midnight)
                .group_by(first.c.station, first.c.bay)).all()
        bays = [{"station": r.station, "bay": r.bay, "units": r.units, "first_pass": int(r.fp or 0),
                 "first_pass_yield": int(r.fp or 0) / r.units if r.units else None,
                 "units_per_hour": int(r.hour or 0)} for r in per_bay]
        out = {"date": midnight.date().isoformat(), "units": y["units"], "runs": runs_today,
               "first_pass": y["first_pass"], "first_pass_yield": y["first_pass_yield"],
               "units_per_hour": last_hour, "bays": bays, "computed_at": now}
        self._summary = (now, out)
        return out

    # -- change notification ------------------------------------------------------------------------------

    def _changed(self) -> None:
        with self._lock:
            self.version += 1
            listeners = list(self._listeners)
        for loop, event in listeners:
            try:
                loop.call_soon_threadsafe(event.set)
            except RuntimeError:  # that loop has closed; its listener is gone
                with self._lock:
                    self._listeners.discard((loop, event))

    def close(self) -> None:
        """End every event stream (uvicorn waits for open responses before it stops, and a stream never
        ends by itself): call it before stopping the server."""
        self.closed = True
        self._changed()

    async def wait_change(self, seen: int, timeout: float) -> int:
        """Wait until the version differs from `seen` (or `timeout` passes); returns the current version."""
        self.ensure_watchdog()
        loop = asyncio.get_running_loop()
        event = asyncio.Event()
        key = (loop, event)
        with self._lock:
            if self.version != seen or self.closed:
                return self.version
            self._listeners.add(key)
        try:
            await asyncio.wait_for(event.wait(), timeout)
        except TimeoutError:
            pass
        finally:
            with self._lock:
                self._listeners.discard(key)
        return self.version

    def check(self) -> bool:
        """Announce stations that went offline (or back) since the last look, and expire commands."""
        now = self.clock()
        changed = self._expire(now)
        with self._lock:
            for name, st in self.stations.items():
                online = self._is_online(st, now)
                if self._online.get(name) != online:
                    self._online[name] = online
                    changed = True
        if changed:
            self._changed()
        return changed

    def ensure_watchdog(self, period_s: float = 0.2) -> None:
        """Start, once per running event loop, the periodic check that announces offline transitions."""
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:
            return
        with self._lock:
            task = self._watchdogs.get(loop)
            if task is not None and not task.done():
                return
            self._watchdogs = {lp: t for lp, t in self._watchdogs.items() if not t.done()}
            self._watchdogs[loop] = loop.create_task(self._watch(period_s), name="line-hub-watchdog")

    async def _watch(self, period_s: float) -> None:
        while True:
            await asyncio.sleep(period_s)
            self.check()


def _masked(report: StationReport, busy: set[str]) -> StationReport:
    """The report as dispatchers see it: an idle bay with a start in flight shows "loading"."""
    if not any(b.bay in busy and b.state == "idle" for b in report.bays):
        return report
    return report.model_copy(update={"bays": [
        b.model_copy(update={"state": "loading"}) if b.bay in busy and b.state == "idle" else b for b in report.bays]})


def _command(c: dict) -> Command:
    return Command(**{k: c[k] for k in Command.model_fields})
