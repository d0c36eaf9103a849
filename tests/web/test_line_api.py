"""The line's API against a live dashboard: a scripted station posts real StationReport JSON over HTTP with a
technician's API token, carries out the commands in the answers and acknowledges them."""

from __future__ import annotations

import contextlib
import json
import queue
import threading
import time
import uuid

import httpx
import pytest

from tests.web.conftest import login
from tests.web.live import live_dashboard
from tests.web.live import station_token as live_station_token
from web.line_models import Command, StationReport


class ScriptedStation:
    """A station service in miniature: posts its bays' status, runs the commands it gets back (start makes the
    bay run with the given serials and operator), acknowledges each in its next report."""

    def __init__(self, base: str, token: str, name: str = "st1", bays=("A",), plate_size: int = 8) -> None:
        self.name = name
        self.client = httpx.Client(base_url=base, headers={"Authorization": f"Bearer {token}"}, timeout=10)
        self.bays = {b: {"bay": b, "state": "idle", "plate_size": plate_size} for b in bays}
        self.acks: list[dict] = []
        self.received: list[dict] = []
        self.refuse: set[str] = set()  # command types answered with ok=False
        self.lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def body(self) -> dict:
        with self.lock:
            body = {"station": self.name, "version": "scripted-1", "time": time.time(), "heartbeat_s": 0.2,
                    "bays": [dict(b) for b in self.bays.values()], "acks": list(self.acks)}
        StationReport.model_validate(body)  # the test speaks the contract, nothing looser
        return body

    def report(self) -> list[dict]:
        with self.lock:
            body = self.body()
            r = self.client.post(f"/api/v1/stations/{self.name}/report", json=body)
            r.raise_for_status()
            self.acks = [a for a in self.acks if a not in body["acks"]]
            commands = r.json()["commands"]
            for c in commands:
                self.received.append(c)
                self.execute(c)
            return commands

    def execute(self, c: dict) -> None:
        b = self.bays[c["bay"]]
        if c["type"] in self.refuse:
            self.acks.append({"id": c["id"], "ok": False, "message": f"refused {c['type']} (scripted)"})
            return
        if c["type"] == "start":
            b.update(state="running", operator=c["operator"], run_uid=uuid.uuid4().hex[:12], recipe="standard",
                     slots=[{"slot": i + 1, "serial": s} for i, s in enumerate(c["serials"]) if s],
                     step={"index": 0, "count": 6, "label": "home the gimbal"}, progress=0.0, elapsed_s=0.0,
                     expected_s=120.0, changed_at=time.time())
        elif c["type"] in ("abort", "stop"):
            b.update(state="idle", step=None, changed_at=time.time(),
                     slots=[{**s, "outcome": "ABORTED", "failure_code": "ABORTED", "reason": "aborted"}
                            for s in b.get("slots", [])])
        elif c["type"] == "pause":
            b.update(state="paused")
        elif c["type"] == "resume":
            b.update(state="running")
        self.acks.append({"id": c["id"], "ok": True, "message": f"{c['type']} done"})

    def set_bay(self, bay: str = "A", **fields) -> None:
        with self.lock:
            self.bays[bay].update(fields, changed_at=time.time())

    def start_heartbeat(self, period_s: float = 0.2) -> ScriptedStation:
        def beat():
            while not self._stop.wait(period_s):
                with contextlib.suppress(httpx.HTTPError):  # the dashboard is shutting down
                    self.report()

        self._stop.clear()
        self._thread = threading.Thread(target=beat, daemon=True, name=f"station-{self.name}")
        self._thread.start()
        return self

    def stop_heartbeat(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5)

    def close(self) -> None:
        self.stop_heartbeat()
        self.client.close()


def station_token(app, station: str = "st1") -> str:
    return live_station_token(app.state.store, station)


def person_token(app, username: str) -> str:
    return app.state.store.create_api_token(username, "a person's automation", actor="test")


class SSE:
    """Reads the line's event stream on a thread; `next(pred, timeout)` returns the first snapshot matching."""

    def __init__(self, client: httpx.Client) -> None:
        self.events: queue.Queue = queue.Queue()
        self.comments: queue.Queue = queue.Queue()
        self.client = client
        self.headers: dict = {}
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        try:
            with self.client.stream("GET", "/api/v1/line/stream", timeout=httpx.Timeout(10, read=60)) as r:
                self.headers = dict(r.headers)
                data: list[str] = []
                for line in r.iter_lines():
                    if line.startswith(":"):
                        self.comments.put((time.monotonic(), line))
                    elif line.startswith("data:"):
                        data.append(line[5:].strip())
                    elif line == "" and data:
                        self.events.put((time.monotonic(), json.loads("".join(data))))
                        data = []
        except (httpx.HTTPError, RuntimeError):
            pass  # the client was closed under us at the end of the test

    def next(self, pred, timeout: float = 5.0) -> tuple[float, dict]:
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError("no matching event in time")
            try:
                t, ev = self.events.get(timeout=left)
            except queue.Empty:
                continue
            if pred(ev):
                return t, ev


def bay_of(view: dict, station: str = "st1", bay: str = "A") -> dict | None:
    for s in view["stations"]:
        if s["station"] == station:
            return next((b for b in s["bays"] if b["bay"] == bay), None)
    return None


OFFLINE_AFTER_S = 0.6  # for the tests of going offline (marked `offline_after`)


@pytest.fixture
def line(web_store, request):
    """A dashboard and a scripted station on it. Its stations go offline after 30 s of silence, or after 0.6 s
    for a test marked `offline_after`: a script of a dozen requests takes longer than 0.6 s on a loaded host
    (its station then went offline mid-test and a start was refused with 409)."""
    short = request.node.get_closest_marker("offline_after") is not None
    with live_dashboard(web_store, offline_after_s=OFFLINE_AFTER_S if short else 30.0) as (base, app):
        st = ScriptedStation(base, station_token(app))
        yield base, app, st
        st.close()
        app.state.hub.close()  # ends the event streams, or the server waits for them


def test_report_answer_round_trip(line):
    base, app, st = line
    assert st.report() == []
    olga = login(base, "olga")
    view = olga.get("/api/v1/line").json()
    s = view["stations"][0]
    assert (s["station"], s["online"], s["reporter"], s["version"]) == ("st1", True, "svc.st1", "scripted-1")
    b = bay_of(view)
    assert (b["state"], b["reported_state"], b["plate_size"], b["commands"]) == ("idle", "idle", 8, [])
    assert view["serial_pattern"] == app.state.store.policy.serial_pattern
    assert view["summary"]["units"] == 0 and view["summary"]["first_pass_yield"] is None


def test_the_stations_recordings_disk_use_reaches_the_line_view(line):
    base, _, st = line
    olga = login(base, "olga")
    st.report()
    assert olga.get("/api/v1/line").json()["stations"][0]["recordings"] is None  # a station that says nothing
    use = {"files": 12, "bytes": 206_000_000, "max_age_days": None, "max_total_mb": 200.0}
    body = st.body() | {"recordings": use}
    StationReport.model_validate(body)
    st.client.post(f"/api/v1/stations/{st.name}/report", json=body).raise_for_status()
    assert olga.get("/api/v1/line").json()["stations"][0]["recordings"] == use
    bad = st.body() | {"recordings": {"files": -1, "bytes": 0}}
    assert st.client.post(f"/api/v1/stations/{st.name}/report", json=bad).status_code == 422


def test_summary_counts_todays_units_first_pass_yield_and_units_per_hour(line):
    from datetime import UTC, datetime, timedelta

    from tests.db.helpers import make_record

    base, app, _st = line
    store = app.state.store
    now = datetime.now(UTC)
    for serial, outcome, ago_min in (("NTA-1", "PASS", 5), ("NTA-2", "FAIL", 10), ("NTA-3", "PASS", 90)):
        store.write_run(make_record(serial, outcome, started_at=now - timedelta(minutes=ago_min),
                                    ended_at=now - timedelta(minutes=ago_min - 1)))
    store.write_run(make_record("NTA-2", "PASS", attempt=2, started_at=now - timedelta(minutes=2),
                                ended_at=now - timedelta(minutes=1)))
    store.write_run(make_record("NTA-OLD", "PASS", started_at=now - timedelta(days=2),
                                ended_at=now - timedelta(days=2)))
    s = login(base, "olga").get("/api/v1/line").json()["summary"]
    local_midnight = datetime.now().astimezone().replace(hour=0, minute=0, second=0, microsecond=0)
    today = [m for m in (5, 10, 90, 2) if now - timedelta(minutes=m) >= local_midnight]
    if len(today) == 4:  # not just after midnight, when some of these belong to yesterday
        assert (s["units"], s["runs"], s["first_pass"]) == (3, 4, 2)
        assert s["first_pass_yield"] == pytest.approx(2 / 3)
    # units, like the day's: NTA-1 and NTA-2 started in the last 60 minutes; NTA-2's retest is not a unit more
    assert s["units_per_hour"] == 2
    if len(today) == 4:  # and per bay (make_record's), counted the same way
        assert s["bays"] == [{"station": "ST-01", "bay": "BAY-A", "units": 3, "first_pass": 2,
                              "first_pass_yield": pytest.approx(2 / 3), "units_per_hour": 2}]
    # cached for a moment, then fresh
    store.write_run(make_record("NTA-4", "PASS", started_at=now, ended_at=now))
    assert login(base, "olga").get("/api/v1/line").json()["summary"]["units_per_hour"] == 2
    time.sleep(app.state.hub.summary_ttl_s)
    assert login(base, "olga").get("/api/v1/line").json()["summary"]["units_per_hour"] == 3


def test_a_broken_dispatcher_does_not_cut_the_station_off(line):
    base, app, st = line
    st.report()

    def broken(report):
        raise RuntimeError("queue down")

    app.state.hub.dispatchers.append(broken)
    olga = login(base, "olga")
    c = olga.post("/api/v1/stations/st1/bays/A/commands", json={"type": "start", "serials": ["SN-1"]}).json()
    assert [x["id"] for x in st.report()] == [c["id"]]


def test_report_needs_the_permission_and_a_matching_station(line):
    base, app, st = line
    body = st.body()
    assert st.client.post("/api/v1/stations/other/report", json=body).status_code == 403  # not its station
    assert st.client.post("/api/v1/stations/st1/report", json={**body, "extra": 1}).status_code == 422
    operator = httpx.post(f"{base}/api/v1/stations/st1/report", json=body,
                          headers={"Authorization": f"Bearer {person_token(app, 'olga')}"})
    assert operator.status_code == 403
    assert httpx.post(f"{base}/api/v1/stations/st1/report", json=body).status_code == 401
    assert app.state.hub.station_count() == 0


def test_command_is_queued_delivered_and_acknowledged(line):
    base, _app, st = line
    st.report()
    olga = login(base, "olga")
    r = olga.post("/api/v1/stations/st1/bays/A/commands", json={"type": "start", "serials": ["SN-001", None, "SN-003"]})
    assert r.status_code == 202, r.text
    c = r.json()
    assert (c["status"], c["operator"], c["serials"], c["type"]) == ("queued", "olga", ["SN-001", None, "SN-003"],
                                                                    "start")
    got = st.report()
    assert [x["id"] for x in got] == [c["id"]]
    Command.model_validate(got[0])
    assert got[0]["operator"] == "olga" and got[0]["serials"] == ["SN-001", None, "SN-003"]
    assert olga.get(f"/api/v1/commands/{c['id']}").json()["status"] == "delivered"
    assert st.report() == []  # delivered once only
    done = olga.get(f"/api/v1/commands/{c['id']}").json()
    assert (done["status"], done["message"]) == ("ok", "start done")
    b = bay_of(olga.get("/api/v1/line").json())
    assert b["state"] == "running" and b["operator"] == "olga" and b["commands"][0]["id"] == c["id"]

    st.refuse.add("abort")
    a = olga.post("/api/v1/stations/st1/bays/A/commands", json={"type": "abort", "reason": "wrong plate"}).json()
    st.report()
    st.report()
    a = olga.get(f"/api/v1/commands/{a['id']}").json()
    assert (a["status"], a["message"], a["reason"]) == ("failed", "refused abort (scripted)", "wrong plate")
    assert olga.get("/api/v1/commands/nope").status_code == 404


def test_the_operator_is_the_login_never_the_body(line):
    base, _app, st = line
    st.report()
    olga = login(base, "olga")
    body = {"type": "start", "serials": ["SN-1"], "operator": "ada"}
    r = olga.post("/api/v1/stations/st1/bays/A/commands", json=body)
    assert r.status_code == 422


def test_commands_are_validated(line):
    base, _app, st = line
    st.report()
    olga, tess, quinn = login(base, "olga"), login(base, "tess"), login(base, "quinn")

    def post(client, type, station="st1", bay="A", **kw):
        return client.post(f"/api/v1/stations/{station}/bays/{bay}/commands", json={"type": type, **kw})

    assert post(olga, "start", station="nope", serials=["SN-1"]).status_code == 404
    assert "no bay 'Z'" in post(olga, "start", bay="Z", serials=["SN-1"]).json()["detail"]
    assert post(olga, "start", serials=[f"SN-{i}" for i in range(9)]).status_code == 422  # plate of 8
    assert "slot 1 and slot 2" in post(olga, "start", serials=["SN-1", "SN-1"]).json()["detail"]
    bad = post(olga, "start", serials=["SN-1", "bad serial"])
    assert bad.status_code == 422 and "slot 2" in bad.json()["detail"] and "pattern" in bad.json()["detail"]
    assert post(olga, "start", serials=[None, "  "]).status_code == 422
    assert post(olga, "start", serials=[]).status_code == 422
    assert post(olga, "launch", serials=["SN-1"]).status_code == 422
    assert "it is idle" in post(olga, "abort").json()["detail"]
    assert post(olga, "abort").status_code == 409
    assert post(olga, "pause").json()["detail"] == "the operator role may not pause a run (needs run.pause)"
    assert post(quinn, "start", serials=["SN-1"]).status_code == 403
    assert post(quinn, "abort").status_code == 403
    assert post(olga, "start", serials=["SN-1"]).status_code == 202
    assert "already queued" in post(olga, "start", serials=["SN-2"]).json()["detail"]  # no double start
    st.report()
    assert "already delivered" in post(olga, "start", serials=["SN-2"]).json()["detail"]
    st.report()  # the station now says it is running
    assert "it is running" in post(olga, "start", serials=["SN-2"]).json()["detail"]
    assert post(olga, "abort", serials=["SN-1"]).status_code == 422  # serials only with start
    assert post(olga, "pause").status_code == 403
    assert post(tess, "pause").status_code == 202
    st.report()
    st.report()
    assert post(tess, "pause").status_code == 409  # paused already
    assert post(tess, "resume").status_code == 202
    # a browser without the CSRF header is refused before any of this
    no_csrf = httpx.Client(base_url=base, cookies=olga.cookies)
    assert no_csrf.post("/api/v1/stations/st1/bays/A/commands", json={"type": "abort"}).status_code == 403


def test_dispatchers_add_work_to_the_answer(line):
    base, app, st = line
    seen = []

    def batch_queue(report: StationReport) -> list[Command]:
        seen.append(report.station)
        idle = [b for b in report.bays if b.state == "idle" and b.accepts_batch]
        return [Command(id=f"b-{len(seen)}", type="start", bay=b.bay, serials=["SN-B1"], batch_id="batch-7")
                for b in idle]

    async def alarms(report: StationReport) -> list[Command]:  # coroutine dispatchers are awaited
        return []

    st.report()
    olga = login(base, "olga")
    mine = olga.post("/api/v1/stations/st1/bays/A/commands", json={"type": "start", "serials": ["SN-O1"]}).json()
    app.state.hub.dispatchers += [batch_queue, alarms]
    # the operator's start is in flight: the batch queue must not give the same bay a second plate
    assert [c["id"] for c in st.report()] == [mine["id"]]
    st.set_bay(state="idle")  # that plate is done; this report acknowledges its start
    got = st.report()
    assert [(c["id"], c["batch_id"], c["serials"], c["operator"]) for c in got] == [
        ("b-2", "batch-7", ["SN-B1"], None)]
    assert st.report() == []  # now running: the dispatcher gives nothing
    c = olga.get("/api/v1/commands/b-2").json()
    assert (c["status"], c["batch_id"]) == ("ok", "batch-7")
    assert seen == ["st1"] * 3


@pytest.mark.offline_after
def test_station_goes_offline_after_offline_after_s(line):
    base, _app, st = line
    olga = login(base, "olga")  # first: its password hashing may take longer than 0.6 s on a loaded host
    st.report()
    view = olga.get("/api/v1/line").json()
    assert view["stations"][0]["online"] is True, view["stations"][0]
    c = olga.post("/api/v1/stations/st1/bays/A/commands", json={"type": "start", "serials": ["SN-1"]}).json()
    deadline = time.monotonic() + 10.0
    while (view := olga.get("/api/v1/line").json())["stations"][0]["online"]:  # silent from here on
        assert time.monotonic() < deadline, "still online after 10 s of silence"
        time.sleep(0.05)
    s, b = view["stations"][0], bay_of(view)
    assert s["online"] is False and s["age_s"] >= 0.6
    assert (b["state"], b["reported_state"]) == ("offline", "idle")
    r = olga.post("/api/v1/stations/st1/bays/A/commands", json={"type": "start", "serials": ["SN-2"]})
    assert r.status_code == 409 and "offline" in r.json()["detail"]
    # the start queued before it went silent must not run when it comes back
    c = olga.get(f"/api/v1/commands/{c['id']}").json()
    assert c["status"] == "failed" and "offline" in c["message"]
    assert st.report() == []
    assert bay_of(olga.get("/api/v1/line").json())["state"] == "idle"


@pytest.mark.offline_after
def test_sse_delivers_a_change_within_a_second(line):
    base, _app, st = line
    st.report()
    olga = login(base, "olga")
    sse = SSE(olga)
    _, first = sse.next(lambda ev: bay_of(ev) is not None)
    assert sse.headers["content-type"].startswith("text/event-stream")
    assert first["serial_pattern"] and "summary" in first
    st.start_heartbeat(0.2)
    worst = 0.0
    for i in range(1, 5):
        label = f"step {i}"
        st.set_bay(state="running", step={"index": i, "count": 6, "label": label}, progress=i / 6)
        t0 = time.monotonic()
        st.report()
        t, _ = sse.next(lambda ev, label=label: ((bay_of(ev) or {}).get("step") or {}).get("label") == label,
                        timeout=2)
        worst = max(worst, t - t0)
    assert worst < 1.0, f"a change took {worst:.3f} s to reach the stream"
    # silence: the offline transition is announced without anyone reporting
    st.stop_heartbeat()
    t_last = time.monotonic()
    t, _ev = sse.next(lambda ev: bay_of(ev)["state"] == "offline", timeout=3)
    assert 0.5 <= t - t_last < 0.6 + 1.0
    olga.close()


def test_sse_sends_keep_alive_comments(line, monkeypatch):
    import web.api.line as line_api

    monkeypatch.setattr(line_api, "KEEPALIVE_S", 0.3)
    base, _app, _st = line
    sse = SSE(login(base, "olga"))
    sse.next(lambda ev: True)
    _t, comment = sse.comments.get(timeout=3)
    assert comment == ": keep-alive"


def test_streams_end_after_their_lifetime_and_on_close(line, monkeypatch):
    import web.api.line as line_api

    monkeypatch.setattr(line_api, "STREAM_MAX_S", 0.5)
    base, app, _st = line
    short = SSE(login(base, "olga"))
    short.next(lambda ev: True)
    short._thread.join(3)
    assert not short._thread.is_alive()  # the server ended it; a browser's EventSource reconnects
    monkeypatch.setattr(line_api, "STREAM_MAX_S", 60.0)
    long = SSE(login(base, "olga"))
    long.next(lambda ev: True)
    app.state.hub.close()
    long._thread.join(3)
    assert not long._thread.is_alive()


def test_stream_and_line_need_a_login(line):
    base, _app, _st = line
    assert httpx.get(f"{base}/api/v1/line").status_code == 401
    assert httpx.get(f"{base}/api/v1/line/stream").status_code == 401
    assert login(base, "quinn").get("/api/v1/line").status_code == 200
