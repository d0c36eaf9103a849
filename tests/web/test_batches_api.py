"""The line's batch queue through the live API: submit, dispatch to idle bays in station reports, follow
acknowledgements and finished units, retry station faults, cancel; persisted across a dashboard restart."""

from __future__ import annotations

import time

import httpx

from db.batches import BatchQueue
from tests.db.helpers import make_record
from tests.web.conftest import login
from tests.web.live import live_dashboard, station_token


def station_client(base: str, store) -> httpx.Client:
    token = station_token(store, "st1")
    return httpx.Client(base_url=base, headers={"Authorization": f"Bearer {token}"}, timeout=10)


def report(st: httpx.Client, bays: dict[str, str], acks=(), finished=(), holding=()) -> list[dict]:
    body = {"station": "st1", "time": time.time(), "heartbeat_s": 1.0, "acks": list(acks),
            "finished": list(finished),
            "bays": [{"bay": b, "state": s, "plate_size": 4, "holding": b in holding,
                      "accepts_batch": s == "idle" and b not in holding} for b, s in bays.items()]}
    r = st.post("/api/v1/stations/st1/report", json=body)
    assert r.status_code == 200, r.text
    return r.json()["commands"]


def test_a_batch_is_dispatched_to_idle_bays_and_followed_to_its_records(dashboard):
    base, app = dashboard
    tess = login(base, "tess")
    serials = [f"NTB{i:07d}" for i in range(1, 11)]
    r = tess.post("/api/v1/batches", json={"serials": serials, "note": "lot 7"})
    assert r.status_code == 201, r.text
    batch = r.json()
    assert batch["total"] == 10 and batch["counts"]["queued"] == 10 and batch["created_by"] == "tess"
    st = station_client(base, app.state.store)
    cmds = report(st, {"A": "idle", "B": "idle", "C": "running"})
    starts = {c["bay"]: c for c in cmds if c["type"] == "start"}
    assert set(starts) == {"A", "B"}  # the running bay gets nothing
    assert starts["A"]["serials"] == serials[:4] and starts["B"]["serials"] == serials[4:8]
    assert {c["batch_id"] for c in starts.values()} == {batch["batch_id"]}
    a, b = starts["A"], starts["B"]
    # A starts; B refuses (e.g. the operator had just started a plate by hand)
    cmds = report(st, {"A": "running", "B": "running", "C": "running"},
                  acks=[{"id": a["id"], "ok": True}, {"id": b["id"], "ok": False, "message": "bay-B is running"}])
    assert cmds == []
    got = tess.get(f"/api/v1/batches/{batch['batch_id']}").json()
    assert got["counts"] == {"queued": 6, "assigned": 4, "done": 0, "refused": 0, "cancelled": 0}
    refused = next(i for i in got["items"] if i["serial"] == serials[4])
    assert refused["state"] == "queued" and refused["tries"] == 1 and "bay-B is running" in refused["message"]
    # the station's records reach the central store, then it reports the plate finished
    run_ids = {s: str(app.state.store.write_run(make_record(s, o, station="st1")).run_id)
               for s, o in zip(serials[:4], ["PASS", "FAIL", "PASS", "INTERRUPTED"], strict=True)}
    fin = [{"batch_id": batch["batch_id"], "command_id": a["id"], "bay": "A", "serial": s, "outcome": o,
            "run_id": run_ids[s]} for s, o in zip(serials[:4], ["PASS", "FAIL", "PASS", "INTERRUPTED"], strict=True)]
    report(st, {"A": "running", "B": "running", "C": "running"}, finished=fin)
    got = tess.get(f"/api/v1/batches/{batch['batch_id']}").json()
    by = {i["serial"]: i for i in got["items"]}
    assert [by[s]["state"] for s in serials[:4]] == ["done", "done", "done", "queued"]
    assert by[serials[1]]["outcome"] == "FAIL" and by[serials[0]]["run_id"] == run_ids[serials[0]]
    assert by[serials[3]]["outcome"] == "INTERRUPTED"  # a station fault: back in the queue for a retest
    # the same finished units reported again (at-least-once delivery) change nothing
    report(st, {"A": "running", "B": "running", "C": "running"}, finished=fin)
    assert tess.get(f"/api/v1/batches/{batch['batch_id']}").json()["counts"]["done"] == 3
    # queue order: the retried units come in their original order
    cmds = report(st, {"A": "idle", "B": "running", "C": "running"})
    assert cmds[0]["serials"] == [serials[3], serials[4], serials[5], serials[6]]
    r = tess.post(f"/api/v1/batches/{batch['batch_id']}/cancel")
    assert r.status_code == 200 and r.json()["counts"]["cancelled"] == 3  # the three still queued
    listed = tess.get("/api/v1/batches").json()
    assert [x["batch_id"] for x in listed] == [batch["batch_id"]]
    assert listed[0].get("items") is None  # the list gives counts, not every unit


def test_bad_batches_are_refused_with_the_reason(dashboard):
    base, _ = dashboard
    tess = login(base, "tess")
    assert tess.post("/api/v1/batches", json={"serials": ["NTB0000001", "NTB0000002"]}).status_code == 201
    cases = [({"serials": ["NTB0000002", "NTB0000003"]}, "already queued"),
             ({"serials": ["ok0001", "bad serial"]}, "does not match"),
             ({"serials": ["NTB0000009", "NTB0000009"]}, "repeated"),
             ({"serials": ["NTB0000009"], "csv": "NTB0000010"}, "either"),
             ({}, "either"),
             ({"csv": "serial\n\n"}, "at least one"),
             ({"serials": ["NTB1"], "note": "x" * 501}, "note")]
    for body, words in cases:
        r = tess.post("/api/v1/batches", json=body)
        assert r.status_code == 422 and words in r.text, (body, r.status_code, r.text)
    r = tess.post("/api/v1/batches", json={"csv": "serial,lot\nNTC0000001,7\nNTC0000002,7\n"})
    assert r.status_code == 201 and r.json()["total"] == 2  # the header line is skipped
    assert tess.get("/api/v1/batches/not-a-uuid").status_code == 404
    assert tess.get("/api/v1/batches/00000000-0000-0000-0000-000000000000").status_code == 404
    assert tess.post("/api/v1/batches/00000000-0000-0000-0000-000000000000/cancel").status_code == 404
    olga = login(base, "olga")  # operators see the queue but do not feed it
    assert olga.get("/api/v1/batches").status_code == 200
    assert olga.post("/api/v1/batches", json={"serials": ["NTD0000001"]}).status_code == 403


def test_the_queue_survives_a_dashboard_restart_and_unacknowledged_starts_return(web_store):
    with live_dashboard(web_store) as (base, _):
        assert login(base, "tess").post("/api/v1/batches", json={"serials": ["NTR0000001", "NTR0000002"]}).is_success
    with live_dashboard(web_store) as (base, _):
        st = station_client(base, web_store)
        cmds = report(st, {"A": "idle"})
        assert cmds[0]["serials"] == ["NTR0000001", "NTR0000002"]
    # the station died before acknowledging: after the timeout the units are handed out again
    q = BatchQueue(web_store, ack_timeout_s=0.0)
    time.sleep(0.01)
    assert q.expire_unacknowledged() == 2
    assert q.claim("st2", "A", 8, "c2") == ["NTR0000001", "NTR0000002"]


def test_an_operators_abort_is_not_requeued_and_a_held_bay_gets_no_plate(dashboard):
    """A unit a person aborted is done (ABORTED) until someone re-queues it; a fault's ABORTED (an e-stop,
    a shutdown) still goes back by itself. A bay holding the operator's plate is given nothing, even if it
    (wrongly) said it accepts batch work."""
    base, app = dashboard
    tess = login(base, "tess")
    serials = [f"NTA{i:07d}" for i in range(1, 5)]
    batch = tess.post("/api/v1/batches", json={"serials": serials}).json()
    st = station_client(base, app.state.store)
    (start,) = report(st, {"A": "idle"})
    report(st, {"A": "running"}, acks=[{"id": start["id"], "ok": True}])
    fin = [{"batch_id": batch["batch_id"], "command_id": start["id"], "bay": "A", "serial": s, "outcome": "ABORTED",
            "run_id": None, "operator_abort": s != serials[3]} for s in serials]
    report(st, {"A": "running"}, finished=fin)
    by = {i["serial"]: i for i in tess.get(f"/api/v1/batches/{batch['batch_id']}").json()["items"]}
    assert [by[s]["state"] for s in serials] == ["done", "done", "done", "queued"], by
    assert "re-queue" in by[serials[0]]["message"]
    # the operator holds her aborted plate: the bay says idle, and still gets no plate
    body = {"station": "st1", "time": time.time(), "heartbeat_s": 1.0,
            "bays": [{"bay": "A", "state": "idle", "plate_size": 4, "holding": True, "accepts_batch": True}]}
    r = st.post("/api/v1/stations/st1/report", json=body)
    assert r.status_code == 200 and r.json()["commands"] == [], r.text
    assert report(st, {"A": "idle"}, holding={"A"}) == []
    # she clears it: the fault's unit goes out again, the aborted ones only once someone re-queues them
    (again,) = report(st, {"A": "idle"})
    assert again["serials"] == [serials[3]]
    olga = login(base, "olga")
    assert olga.post(f"/api/v1/batches/{batch['batch_id']}/requeue").status_code == 403  # operators may not
    r = tess.post(f"/api/v1/batches/{batch['batch_id']}/requeue")
    assert r.status_code == 200 and r.json()["counts"]["queued"] == 3, r.text
    assert tess.post("/api/v1/batches/00000000-0000-0000-0000-000000000000/requeue").status_code == 404
