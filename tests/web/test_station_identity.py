"""Station identity (issue 13): only a station account reports, and only as the one station it is bound to. A
technician, an admin or another station cannot collect a station's commands, answer for it, invent a station,
claim its plates or report them finished; a finished unit counts only for a plate given to that station and a
run the central records hold. Each attempt is refused and audited. Over SQLite and PostgreSQL, on a live
dashboard, with real HTTP."""

from __future__ import annotations

import json
import time
import uuid

import httpx
import pytest
import sqlalchemy as sa

from db.schema import audit_events, batch_items
from db.store import RecordStore
from tests.db.helpers import make_record
from tests.web.conftest import bearer, login
from tests.web.live import live_dashboard, station_token


def body(station: str, bays: dict[str, str] | None = None, acks=(), finished=()) -> dict:
    bays = bays or {"A": "running"}
    return {"station": station, "time": time.time(), "heartbeat_s": 1.0, "acks": list(acks),
            "finished": list(finished),
            "bays": [{"bay": b, "state": s, "plate_size": 2, "accepts_batch": True} for b, s in bays.items()]}


def post(client: httpx.Client, path_station: str, payload: dict) -> httpx.Response:
    return client.post(f"/api/v1/stations/{path_station}/report", json=payload)


def refusals(store) -> list[dict]:
    with store.engine.connect() as conn:
        rows = conn.execute(sa.select(audit_events.c.actor, audit_events.c.target_id, audit_events.c.after)
                            .where(audit_events.c.action == "station.refused").order_by(audit_events.c.seq)).all()
    return [{"actor": r.actor, "station": r.target_id, **json.loads(r.after)} for r in rows]


@pytest.fixture
def line(db_url):
    store = RecordStore(db_url)
    try:
        with live_dashboard(store) as (base, app):
            clients = {"st-a": bearer(base, station_token(store, "st-a")),
                       "st-b": bearer(base, station_token(store, "st-b")),
                       "tess-token": bearer(base, store.create_api_token("tess", "automation", actor="test")),
                       "admin-token": bearer(base, store.create_api_token("ada", "automation", actor="test"))}
            yield base, app, store, clients
            for c in clients.values():
                c.close()
    finally:
        store.close()


def test_no_one_but_the_bound_station_reports_as_it(line):
    base, app, store, c = line
    tess = login(base, "tess")  # a technician's browser session
    attempts = [(c["tess-token"], "st-a", body("st-a")), (c["admin-token"], "st-a", body("st-a")),
                (tess, "st-a", body("st-a")), (c["st-b"], "st-a", body("st-a")),
                (c["st-b"], "st-b", body("st-a")),  # its own URL, another station's report
                (c["st-a"], "st-new", body("st-new"))]  # inventing a station
    for client, path_station, payload in attempts:
        r = post(client, path_station, payload)
        assert r.status_code == 403, (path_station, r.status_code, r.text)
    assert app.state.hub.station_count() == 0
    got = refusals(store)
    # one account's same refusal within a minute is logged, not chained again (tess's token then her session,
    # st-b's two ways of posting as st-a)
    assert [(e["actor"], e["station"], e["what"]) for e in got] == [
        ("tess", "st-a", "report"), ("ada", "st-a", "report"), ("svc.st-b", "st-a", "report"),
        ("svc.st-a", "st-new", "report")]
    assert "a technician, not a station account" in got[0]["why"] and "bound to station st-b" in got[2]["why"]
    assert post(c["st-a"], "st-a", body("st-a")).status_code == 200
    assert [s["station"] for s in app.state.hub.snapshot()["stations"]] == ["st-a"]
    assert store.verify().ok  # the refusals are in the hash chain


def test_a_station_account_never_logs_in_and_stays_a_station(line):
    base, _app, store, _c = line
    admin = login(base, "ada")
    r = admin.post("/api/v1/users", json={"username": "st-c", "role": "station", "station": "st-c",
                                          "password": "a-long-password-1"})
    assert r.status_code == 201 and r.json()["station"] == "st-c"
    assert admin.post("/api/v1/users", json={"username": "st-d", "role": "station",
                                             "password": "a-long-password-1"}).status_code == 422  # no station
    assert admin.post("/api/v1/users", json={"username": "op2", "role": "operator", "station": "st-a",
                                             "password": "a-long-password-1"}).status_code == 422
    # right password, still no session: a person cannot sit behind a station's account
    r = httpx.post(f"{base}/api/v1/session", json={"username": "st-c", "password": "a-long-password-1"})
    assert r.status_code == 401
    assert admin.put("/api/v1/users/st-c/role", json={"role": "technician"}).status_code == 409
    assert admin.put("/api/v1/users/tess/role", json={"role": "station"}).status_code == 409
    assert store.get_user("tess")["role"] == "technician"
    with pytest.raises(ValueError, match="station"):
        store.set_user_role("svc.st-a", "admin", actor="test")


def test_commands_and_their_replies_belong_to_their_station(line):
    base, _app, store, c = line
    assert post(c["st-a"], "st-a", body("st-a", {"A": "running"})).status_code == 200
    olga = login(base, "olga")
    cmd = olga.post("/api/v1/stations/st-a/bays/A/commands", json={"type": "abort"}).json()
    # st-b cannot collect st-a's command by posting as st-a
    assert post(c["st-b"], "st-a", body("st-a")).status_code == 403
    assert olga.get(f"/api/v1/commands/{cmd['id']}").json()["status"] == "queued"
    got = post(c["st-a"], "st-a", body("st-a")).json()["commands"]
    assert [x["id"] for x in got] == [cmd["id"]]
    # st-b answers for it in its own report: ignored, audited
    fake = {"id": cmd["id"], "ok": False, "message": "refused (not really)"}
    assert post(c["st-b"], "st-b", body("st-b", acks=[fake])).status_code == 200
    assert olga.get(f"/api/v1/commands/{cmd['id']}").json()["status"] == "delivered"
    assert [(e["actor"], e["what"]) for e in refusals(store)][-1] == ("svc.st-b", "ack")
    assert post(c["st-a"], "st-a", body("st-a", acks=[{"id": cmd["id"], "ok": True}])).status_code == 200
    assert olga.get(f"/api/v1/commands/{cmd['id']}").json()["status"] == "ok"


def _item(store, serial: str) -> dict:
    with store.engine.connect() as conn:
        return dict(conn.execute(sa.select(batch_items).where(batch_items.c.serial == serial)).mappings().one())


def _fin(cmd: dict, serial: str, run_id, outcome: str = "PASS", bay: str = "A") -> dict:
    return {"batch_id": cmd["batch_id"], "command_id": cmd["id"], "bay": bay, "serial": serial,
            "outcome": outcome, "run_id": None if run_id is None else str(run_id)}


def test_plates_are_finished_only_by_their_station_with_real_runs(line):
    base, app, store, c = line
    dispatcher = app.state.hub.dispatchers[0]
    s1, s2 = "NTI0000001", "NTI0000002"
    assert login(base, "tess").post("/api/v1/batches", json={"serials": [s1, s2]}).status_code == 201
    # st-b cannot claim st-a's plate by reporting as st-a
    assert post(c["st-b"], "st-a", body("st-a", {"A": "idle"})).status_code == 403
    assert _item(store, s1)["state"] == "queued"
    (cmd,) = post(c["st-a"], "st-a", body("st-a", {"A": "idle"})).json()["commands"]
    assert cmd["serials"] == [s1, s2] and _item(store, s1)["station"] == "st-a"
    post(c["st-a"], "st-a", body("st-a", acks=[{"id": cmd["id"], "ok": True}]))

    # st-b reports st-a's units finished PASS, with a run that exists (its own) and one that does not
    own = store.write_run(make_record(s1, "PASS", station="st-b")).run_id
    assert post(c["st-b"], "st-b", body("st-b", finished=[_fin(cmd, s1, own), _fin(cmd, s2, uuid.uuid4())])
                ).status_code == 200
    assert _item(store, s1)["state"] == _item(store, s2)["state"] == "assigned"
    assert [(e["actor"], e["what"]) for e in refusals(store)][-2:] == [("station:st-b", "finished")] * 2

    # st-a itself: a made-up run id waits for forwarding, then is refused and the unit goes back to the queue
    made_up = uuid.uuid4()
    post(c["st-a"], "st-a", body("st-a", finished=[_fin(cmd, s2, made_up)]))
    assert _item(store, s2)["state"] == "assigned" and dispatcher.waiting
    dispatcher.run_wait_s = 0.0
    post(c["st-a"], "st-a", body("st-a"))
    item = _item(store, s2)
    assert item["state"] == "queued" and "refused" in item["message"] and not dispatcher.waiting
    assert str(made_up) in refusals(store)[-1]["why"]

    # st-a with st-b's run of the same serial, and with a run of another serial: refused at once
    other = store.write_run(make_record("NTI0000099", "PASS", station="st-a")).run_id
    post(c["st-a"], "st-a", body("st-a", finished=[_fin(cmd, s1, own)]))
    assert _item(store, s1)["state"] == "queued"
    assert "at station st-b" in refusals(store)[-1]["why"]
    (cmd,) = post(c["st-a"], "st-a", body("st-a", {"A": "idle"})).json()["commands"]
    post(c["st-a"], "st-a", body("st-a", acks=[{"id": cmd["id"], "ok": True}],
                                 finished=[_fin(cmd, s1, other)]))
    assert _item(store, s1)["state"] == "queued"

    # the real thing: a run forwarded a moment after the report is waited for, then counts
    (cmd,) = post(c["st-a"], "st-a", body("st-a", {"A": "idle"})).json()["commands"]
    dispatcher.run_wait_s = 600.0
    rec = make_record(s1, "FAIL", station="st-a")
    post(c["st-a"], "st-a", body("st-a", acks=[{"id": cmd["id"], "ok": True}],
                                 finished=[_fin(cmd, s1, rec.run_id, "FAIL")]))
    assert _item(store, s1)["state"] == "assigned"
    store.write_run(rec)
    post(c["st-a"], "st-a", body("st-a"))
    done = _item(store, s1)
    assert (done["state"], done["outcome"], done["run_id"]) == ("done", "FAIL", str(rec.run_id))
    n = len(refusals(store))
    post(c["st-a"], "st-a", body("st-a", finished=[_fin(cmd, s1, rec.run_id, "FAIL")]))  # at-least-once
    assert len(refusals(store)) == n and _item(store, s1)["state"] == "done"
