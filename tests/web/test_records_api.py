"""Records and audit API over real records of simulated plates (tests/web/records_data.py)."""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import time
import uuid
from pathlib import Path

import httpx
import pytest
from mcap.reader import make_reader

from station.cli.analyze import analyze_command
from station.recipes.words import explain, fmt_number
from station.recording.retention import BUSY_S, RetentionPolicy, apply_retention
from tests.web import records_data as rd
from tests.web.conftest import session
from tests.web.records_data import BAD_CODE, BAD_UNIT, FAIL_CODE, FAILING, SERIALS, store_copy_of

# the shared fixtures (module attributes, so pytest finds them here)
# the records fixtures, used by name
records_data, records_store, records_dashboard, quinn = (rd.records_data, rd.records_store, rd.records_dashboard,
                                                        rd.quinn)

MCAP_MAGIC = b"\x89MCAP"




@pytest.fixture
def olga(records_dashboard):
    with session(records_dashboard[0], "olga") as c:
        yield c


# -- search -------------------------------------------------------------------------------------------------

def test_search_by_serial_prefix_pages_newest_first(quinn):
    r = quinn.get("/api/v1/runs", params={"serial": "NTA007"})
    assert r.status_code == 200
    body = r.json()
    assert len(body["items"]) == 6 and not body["more"] and body["exact_unit"] is None
    started = [i["started_at"] for i in body["items"]]
    assert started == sorted(started, reverse=True)
    page1 = quinn.get("/api/v1/runs", params={"serial": "NTA007", "limit": 4}).json()
    assert page1["more"] and page1["next_offset"] == 4
    page2 = quinn.get("/api/v1/runs", params={"serial": "NTA007", "limit": 4, "offset": 4}).json()
    assert not page2["more"]
    ids = [i["run_id"] for i in page1["items"] + page2["items"]]
    assert len(set(ids)) == 6
    assert quinn.get("/api/v1/runs", params={"serial": "NTB"}).json()["items"] == []


def test_search_exact_serial_and_filters(quinn, olga):
    body = quinn.get("/api/v1/runs", params={"serial": FAILING}).json()
    assert body["exact_unit"] == FAILING and {i["attempt"] for i in body["items"]} == {1, 2}
    fails = quinn.get("/api/v1/runs", params={"outcome": "FAIL"}).json()["items"]
    assert sorted((i["serial"], i["attempt"], i["failure_code"]) for i in fails) == [
        (FAILING, 1, FAIL_CODE), (BAD_UNIT, 1, BAD_CODE), (BAD_UNIT, 2, BAD_CODE)]
    assert quinn.get("/api/v1/runs", params={"station": "nowhere"}).json()["items"] == []
    assert len(olga.get("/api/v1/runs").json()["items"]) == 6  # operators may read records


@pytest.mark.parametrize("params", [{"serial": "../etc"}, {"serial": "NT%"}, {"limit": 0}, {"limit": 201},
                                    {"offset": -1}, {"outcome": "MAYBE"}, {"since": "yesterday"},
                                    {"since": "2030-01-02T00:00:00Z", "until": "2030-01-01T00:00:00Z"},
                                    {"until": "0001-01-01T00:00:00"}])
def test_search_refuses_bad_input(quinn, params):
    assert quinn.get("/api/v1/runs", params=params).status_code == 422


def test_records_need_a_login(records_dashboard):
    base = records_dashboard[0]
    for path in ("/api/v1/runs", f"/api/v1/units/{FAILING}", "/api/v1/audit", "/api/v1/export.csv"):
        assert httpx.get(base + path).status_code == 401, path


# -- unit history and run record --------------------------------------------------------------------------

def test_unit_history_has_every_attempt_with_limits_parameters_and_status(quinn, records_data):
    r = quinn.get(f"/api/v1/units/{FAILING}")
    assert r.status_code == 200
    h = r.json()
    assert [a["attempt"] for a in h["attempts"]] == [1, 2]
    first, second = h["attempts"]
    assert (first["outcome"], first["failure_code"], second["outcome"]) == ("FAIL", FAIL_CODE, "PASS")
    m = next(m for m in first["measurements"] if m["name"] == FAIL_CODE)
    assert m["outcome"] == "FAIL" and m["low"] == -15.0 and m["high"] == 15.0 and abs(m["value"]) > 15
    assert FAIL_CODE in first["failing"] and second["failing"] == []
    pair = next(p for p in first["parameter_pairs"] if p["name"] == "gyro.bias.x")
    assert pair["unit_value"] is not None and pair["host_value"] is not None and pair["host_sigma"] > 0
    assert abs(pair["difference"] - (pair["host_value"] - pair["unit_value"])) < 1e-12
    assert h["status"]["status"] == "PASS" and h["status"]["attempts"] == 2
    assert first["recording"]["available"] and first["recording"]["download"].endswith("/recording")
    assert "audit" in first and h["can_dispose"] is True


def test_unit_history_for_an_operator_has_no_audit_and_no_dispose(olga):
    h = olga.get(f"/api/v1/units/{FAILING}").json()
    assert h["can_dispose"] is False and all("audit" not in a for a in h["attempts"])


def test_unit_history_unknown_and_bad_serial(quinn):
    r = quinn.get("/api/v1/units/NTA0000000")
    assert r.status_code == 404 and "NTA0000000" in r.json()["detail"]
    assert quinn.get("/api/v1/units/bad%20serial").status_code == 422


def test_run_record(quinn, records_data):
    run = records_data.run_of("NTA0070003", 1)
    rec = quinn.get(f"/api/v1/runs/{run['run_id']}").json()
    assert rec["serial"] == "NTA0070003" and rec["chain"]["seq"] == run["seq"]
    assert rec["artifacts"]["mcap"]["sha256"] == run["mcap_sha256"]
    assert len(rec["measurements"]) > 40 and rec["effective_outcome"] == "PASS"
    assert quinn.get(f"/api/v1/runs/{uuid.uuid4()}").status_code == 404
    assert quinn.get("/api/v1/runs/not-a-uuid").status_code == 422


# -- plots and the recording ------------------------------------------------------------------------------

def test_plots_come_from_the_recording(quinn, records_data):
    run = records_data.run_of(FAILING, 1)
    r = quinn.get(f"/api/v1/runs/{run['run_id']}/plots")
    assert r.status_code == 200
    p = r.json()
    assert p["serial"] == FAILING and not p["truncated"] and p["samples"] > 10_000
    assert len(p["faces"]) == 12
    for f in p["faces"]:  # the face's axis reads about ±1 g, the others about 0
        axis, sign = "xyz".index(f["face"][1]), -1 if f["face"][0] == "+" else 1
        assert abs(f["mean_g"][axis] - sign) < 0.1, f
    assert [t["axis"] for t in p["turns"]] == ["x", "y"]
    # the gyro-bias defect shows: the raw integral carries ~40 °/s of bias, the corrected one is a turn
    for t in p["turns"]:
        assert abs(t["bias_dps"]) > 15 and 300 < abs(t["bias_corrected_deg"]) < 400
    assert abs(abs(p["verify_turns"][0]["integral_deg"]) - 360) < 1
    poses = {v["pose"] for v in p["verify"]}
    assert {"level", "roll_p30", "pitch_m30"} <= poses
    assert 100 < len(p["trace"]["t"]) <= 1500


def test_download_the_plates_whole_recording(quinn, records_data):
    run = records_data.run_of(FAILING, 2)
    r = quinn.get(f"/api/v1/runs/{run['run_id']}/recording", params={"plate": "true"})
    assert r.status_code == 200 and r.content.startswith(MCAP_MAGIC)
    assert len(r.content) == run["mcap_size"]
    assert hashlib.sha256(r.content).hexdigest() == run["mcap_sha256"] == r.headers["x-recording-sha256"]
    assert "attachment" in r.headers["content-disposition"]


def _messages(data: bytes, topics=None) -> list[tuple[str, int, bytes]]:
    with io.BytesIO(data) as f:  # the seeking reader: the summary, the chunk indexes and every chunk's CRC
        return [(ch.topic, m.log_time, m.data)
                for _, ch, m in make_reader(f, validate_crcs=True).iter_messages(topics=topics)]


def test_a_units_download_is_its_own_cut_of_the_plate_file(quinn, records_data, capsys, tmp_path):
    run = records_data.run_of(FAILING, 1)
    r = quinn.get(f"/api/v1/runs/{run['run_id']}/recording")
    assert r.status_code == 200 and r.content.startswith(MCAP_MAGIC) and r.content[-8:] == r.content[:8]  # footer magic
    assert hashlib.sha256(r.content).hexdigest() == r.headers["x-recording-sha256"]
    assert r.headers["x-plate-recording-sha256"] == run["mcap_sha256"]
    assert FAILING in r.headers["content-disposition"] and "attachment" in r.headers["content-disposition"]
    plate = Path(run["mcap_path"]).read_bytes()  # the station stores the file's absolute path
    assert len(r.content) < len(plate) / 2  # four units on the plate
    cut = _messages(r.content)
    topics = {t for t, _, _ in cut}
    others = set(SERIALS) - {FAILING}
    assert not any(s in t for t in topics for s in others)
    assert {"/run/start", "/run/stop", "/gimbal", "/steps", "/engine", f"/unit/{FAILING}/samples_block",
            f"/unit/{FAILING}/windows", f"/unit/{FAILING}/measurements", f"/unit/{FAILING}/result"} <= topics
    # the unit's and the shared messages, byte for byte with their times, and nothing else
    whole = _messages(plate)
    kept = [m for m in whole if m[0] in topics - {"/io"}]
    assert [m for m in cut if m[0] != "/io"] == kept
    io_cut = [json.loads(d) for t, _, d in cut if t == "/io"]
    assert io_cut and {f["serial"] for f in io_cut} == {FAILING}
    assert len(io_cut) == sum(1 for t, _, d in whole if t == "/io" and json.loads(d)["serial"] == FAILING)
    with io.BytesIO(r.content) as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert meta["cut"] == {"serial": FAILING, "source": os.path.basename(run["mcap_path"]),
                           "source_sha256": run["mcap_sha256"]}
    # the cut re-analyses like the plate's file: every recorded parameter reproduces
    path = tmp_path / "cut.mcap"
    path.write_bytes(r.content)
    assert analyze_command(path, json_out=True) == 0
    out = json.loads(capsys.readouterr().out)
    assert [u["serial"] for u in out["units"]] == [FAILING] and out["units"][0]["reproduce"]["ok"]
    assert out["units"][0]["recorded_outcome"] == "FAIL"


def test_a_recording_removed_under_the_retention_policy_says_so(quinn, records_dashboard, records_data):
    _, _, store = records_dashboard
    src = records_data.run_of("NTA0070004", 1)
    stored, runs_dir, copy = records_data.run_with_own_recording(store, "NTA0070004", 1, "NTA0079990")
    assert quinn.get(f"/api/v1/runs/{stored.run_id}").json()["recording"]["available"]
    later = time.time() + 2 * BUSY_S  # the copy is fresh: retention leaves a file being written alone
    done = apply_retention(runs_dir, RetentionPolicy(max_total_mb=1), store, "st-e2e:retention", now=later)
    assert [d["file"] for d in done] == [copy.name] and not copy.exists()
    info = quinn.get(f"/api/v1/runs/{stored.run_id}").json()["recording"]
    assert not info["available"] and info["removed"] and info["download"] is None
    assert info["reason"].startswith("recording removed under the retention policy on ")
    assert src["mcap_sha256"] in info["reason"]  # the removed file's hash, as the audit event keeps it
    for what in ("recording", "plots"):
        r = quinn.get(f"/api/v1/runs/{stored.run_id}/{what}")
        assert r.status_code == 410 and "retention policy" in r.json()["detail"]
    ev = quinn.get("/api/v1/audit", params={"action": "recording.removed", "target_id": copy.name}).json()["events"]
    assert len(ev) == 1 and ev[0]["actor"] == "st-e2e:retention"
    assert quinn.get(f"/api/v1/runs/{stored.run_id}").status_code == 200  # the record stays


def test_download_refuses_paths_outside_the_roots(quinn, records_dashboard, records_data, tmp_path):
    _, _, store = records_dashboard
    src = records_data.run_of("NTA0070004", 1)
    outside = tmp_path / "outside.mcap"
    outside.write_bytes(MCAP_MAGIC + b"secret")
    # textually under the root, really outside it
    dotted = store_copy_of(store, src["run_id"], serial="NTA0079991",
                            mcap_path=str(records_data.root / ".." / outside.parent.name / outside.name))
    link = records_data.root / "plate1" / f"link-{uuid.uuid4().hex}.mcap"
    os.symlink(outside, link)
    try:
        linked = store_copy_of(store, src["run_id"], serial="NTA0079992", mcap_path=str(link))
        absolute = store_copy_of(store, src["run_id"], serial="NTA0079993", mcap_path="/etc/passwd")
        relative = store_copy_of(store, src["run_id"], serial="NTA0079994", mcap_path="../../../../etc/passwd")
        for stored in (dotted, linked, absolute, relative):
            for what in ("recording", "plots"):
                r = quinn.get(f"/api/v1/runs/{stored.run_id}/{what}")
                assert r.status_code == 403, (stored.serial, what, r.text)
                assert "outside" in r.json()["detail"] and b"secret" not in r.content
        h = quinn.get("/api/v1/units/NTA0079992").json()
        assert h["attempts"][0]["recording"]["available"] is False
    finally:
        link.unlink()


def test_download_of_a_vanished_file_is_404_with_the_reason(quinn, records_dashboard, records_data):
    _, _, store = records_dashboard
    src = records_data.run_of("NTA0070004", 1)
    gone = store_copy_of(store, src["run_id"], serial="NTA0079995",
                          mcap_path=str(records_data.root / "plate1" / "runs" / "gone.mcap"))
    r = quinn.get(f"/api/v1/runs/{gone.run_id}/recording")
    assert r.status_code == 404 and "no longer on disk" in r.json()["detail"]
    nofile = store_copy_of(store, src["run_id"], serial="NTA0079996", mcap_path=None, mcap_sha256=None,
                            mcap_size=None)
    r = quinn.get(f"/api/v1/runs/{nofile.run_id}/recording")
    assert r.status_code == 404 and "no recording" in r.json()["detail"]


# -- dispositions -----------------------------------------------------------------------------------------

def test_disposition_is_appended_and_shows_in_history_and_audit(quinn, records_data):
    run = records_data.run_of(FAILING, 1)
    body = {"kind": "override", "new_outcome": "PASS",
            "justification": "gyro bias re-measured on the bench at 1.2 deg/s; fixture cable was loose"}
    r = quinn.post(f"/api/v1/runs/{run['run_id']}/dispositions", json=body)
    assert r.status_code == 201, r.text
    d = r.json()["disposition"]
    assert d["actor"] == "quinn" and d["kind"] == "override" and d["run_id"] == str(run["run_id"])
    h = quinn.get(f"/api/v1/units/{FAILING}").json()
    first = h["attempts"][0]
    assert first["outcome"] == "FAIL"  # the record itself is never changed
    assert first["effective_outcome"] == "PASS"
    assert [x["justification"] for x in h["dispositions"]] == [body["justification"]]
    events = quinn.get("/api/v1/audit", params={"target_id": str(run["run_id"])}).json()["events"]
    assert [(e["action"], e["actor"]) for e in events] == [("disposition.override", "quinn")]
    assert events[0]["before"] == {"outcome": "FAIL"} and events[0]["after"]["justification"] == body["justification"]
    assert quinn.get("/api/v1/chain/verify").json()["ok"] is True


def test_disposition_actor_comes_from_the_login_never_the_body(quinn, records_data):
    run = records_data.run_of(FAILING, 1)
    r = quinn.post(f"/api/v1/runs/{run['run_id']}/dispositions",
                   json={"kind": "scrap", "justification": "cracked housing", "actor": "ada"})
    assert r.status_code == 422
    assert quinn.get(f"/api/v1/units/{FAILING}").json()["dispositions"] == []


@pytest.mark.parametrize(("body", "words"), [
    ({"kind": "override", "justification": "no outcome given"}, "new_outcome"),
    ({"kind": "scrap", "justification": "   "}, "justification"),
    ({"kind": "scrap", "justification": ""}, "justification"),
    ({"kind": "correction", "justification": "which value?"}, "details"),
    ({"kind": "retest", "justification": "one more go", "new_outcome": "PASS"}, "override"),
    ({"kind": "delete", "justification": "gone"}, "kind"),
])
def test_disposition_bad_input_is_422(quinn, records_data, body, words):
    run = records_data.run_of(FAILING, 1)
    r = quinn.post(f"/api/v1/runs/{run['run_id']}/dispositions", json=body)
    assert r.status_code == 422 and words in r.text, r.text


def test_disposition_refused_for_other_roles_without_csrf_and_for_unknown_runs(records_dashboard, records_data, olga,
                                                                                quinn):
    base = records_dashboard[0]
    run = records_data.run_of(FAILING, 1)
    body = {"kind": "scrap", "justification": "cracked housing"}
    url = f"/api/v1/runs/{run['run_id']}/dispositions"
    assert olga.post(url, json=body).status_code == 403
    with session(base, "tess") as tess:
        assert tess.post(url, json=body).status_code == 403
    no_csrf = httpx.Client(base_url=base, cookies=quinn.cookies)
    r = no_csrf.post(url, json=body)
    assert r.status_code == 403 and "CSRF" in r.json()["detail"]
    assert quinn.post(f"/api/v1/runs/{uuid.uuid4()}/dispositions", json=body).status_code == 404
    assert quinn.get(f"/api/v1/units/{FAILING}").json()["dispositions"] == []


@pytest.mark.parametrize("method", ["PUT", "PATCH", "DELETE"])
def test_records_cannot_be_edited_or_deleted(quinn, records_data, method):
    run = records_data.run_of(FAILING, 1)
    with session(str(quinn.base_url).rstrip("/"), "ada") as ada:
        for path in (f"/api/v1/runs/{run['run_id']}", f"/api/v1/units/{FAILING}",
                     f"/api/v1/runs/{run['run_id']}/dispositions", f"/api/v1/runs/{run['run_id']}/recording"):
            r = ada.request(method, path, json={"outcome": "PASS"})
            assert r.status_code == 405, (method, path, r.status_code)
        rec = ada.get(f"/api/v1/runs/{run['run_id']}").json()
    assert rec["outcome"] == "FAIL" and rec["chain"]["row_hash"] == run["row_hash"]


# -- audit and chain --------------------------------------------------------------------------------------

def test_audit_trail_pages_and_needs_audit_read(quinn, olga):
    assert olga.get("/api/v1/audit").status_code == 403
    everything = quinn.get("/api/v1/audit").json()["events"]
    assert everything and [e["seq"] for e in everything] == sorted((e["seq"] for e in everything), reverse=True)
    assert {"user.create"} <= {e["action"] for e in everything}  # the seeded users
    page = quinn.get("/api/v1/audit", params={"limit": 2}).json()
    assert len(page["events"]) == 2 and page["next_before_seq"] == page["events"][-1]["seq"]
    rest = quinn.get("/api/v1/audit", params={"before_seq": page["next_before_seq"]}).json()["events"]
    assert [e["seq"] for e in page["events"] + rest] == [e["seq"] for e in everything]
    assert quinn.get("/api/v1/audit", params={"action": "user."}).json()["events"]
    assert quinn.get("/api/v1/audit", params={"actor": "nobody"}).json()["events"] == []
    assert quinn.get("/api/v1/audit", params={"limit": 501}).status_code == 422


def test_chain_verify_and_head(quinn, olga):
    assert olga.get("/api/v1/chain/verify").status_code == 403
    v = quinn.get("/api/v1/chain/verify").json()
    assert v["ok"] is True and v["runs"] == 6 and v["problem"] is None
    head = quinn.get("/api/v1/chain/head").json()
    assert head["head"] == v["head"] and head["seq"] == v["rows"]
    v2 = quinn.get("/api/v1/chain/verify", params={"expect_head": head["head"]}).json()
    assert v2["ok"] and any("intact" in n for n in v2["notes"])
    wrong = f"{head['seq']}:{'0' * 64}"
    bad = quinn.get("/api/v1/chain/verify", params={"expect_head": wrong}).json()
    assert bad["ok"] is False and bad["problem"]["kind"] == "altered"
    assert quinn.get("/api/v1/chain/verify", params={"expect_head": "12:abc"}).status_code == 422


# -- exports ----------------------------------------------------------------------------------------------

def test_export_csv_parses(olga):
    r = olga.get("/api/v1/export.csv")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    assert "attachment" in r.headers["content-disposition"]
    rows = list(csv.DictReader(io.StringIO(r.text)))
    assert len(rows) == 6 and {r["serial"] for r in rows} == set(SERIALS)
    fail = next(r for r in rows if r["outcome"] == "FAIL" and r["serial"] == FAILING)
    assert abs(float(fail[f"m:{FAIL_CODE}"])) > 15
    # the failure in plain words with its numbers (station/recipes/words.py), and what to do
    value = fmt_number(float(fail[f"m:{FAIL_CODE}"]))
    assert fail["failure_reason"].startswith(f"Gyroscope offset too large: {value} °/s, limit ±"), fail
    assert fail["failure_action"] == explain(FAIL_CODE).action
    assert all(r["failure_reason"] == r["failure_action"] == "" for r in rows if r["outcome"] == "PASS")
    assert "p:host:gyro.bias.x" in rows[0]
    one = list(csv.DictReader(io.StringIO(olga.get("/api/v1/export.csv", params={"serial": FAILING}).text)))
    assert [r["attempt"] for r in one] == ["1", "2"]


def test_export_json_parses_with_complete_records(quinn):
    with quinn.stream("GET", "/api/v1/export.json", params={"outcome": "PASS"}) as r:
        assert r.status_code == 200
        data = json.loads(b"".join(r.iter_bytes()))
    assert len(data["runs"]) == 3 and all(x["outcome"] == "PASS" for x in data["runs"])
    assert data["filters"] == {"outcome": "PASS"} and data["chain_head"]["seq"] >= 6
    assert all(x["measurements"] and x["parameters"] for x in data["runs"])
    assert all(x["failure_reason"] is None and x["failure_action"] is None for x in data["runs"])
    with quinn.stream("GET", "/api/v1/export.json", params={"outcome": "FAIL"}) as r:
        failed = json.loads(b"".join(r.iter_bytes()))["runs"]
    assert failed and all(x["failure_reason"] == explain(x["failure_code"], x["measurements"]).reason
                          and x["failure_action"] for x in failed)
    assert any(":" in x["failure_reason"] for x in failed)  # numbers filled in from the record's measurements
    assert quinn.get("/api/v1/export.json", params={"since": "2000-01-01T00:00:00"}).json()["runs"]
    assert quinn.get("/api/v1/export.json", params={"serial": "../x"}).status_code == 422
