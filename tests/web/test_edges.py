"""Low findings of issue 13: a password reset ends the user's API tokens too; an audit search for the last
Unicode character is an answer, not a 500."""

from __future__ import annotations

import httpx

from tests.db.helpers import make_record
from tests.web.conftest import bearer, login
from tests.web.live import live_dashboard


def test_a_password_reset_revokes_the_users_tokens(dashboard):
    base, app = dashboard
    store = app.state.store
    token = store.create_api_token("tess", "automation", actor="test")
    other = store.create_api_token("olga", "automation", actor="test")
    with bearer(base, token) as tess:
        assert tess.get("/api/v1/line").status_code == 200
        admin = login(base, "ada")
        assert admin.put("/api/v1/users/tess/password", json={"password": "a-new-password-1"}).status_code == 204
        assert tess.get("/api/v1/line").status_code == 401
    with bearer(base, other) as olga:
        assert olga.get("/api/v1/line").status_code == 200  # only that user's tokens
    revokes = admin.get("/api/v1/audit", params={"action": "token.revoke"}).json()["events"]
    assert revokes and revokes[0]["target_id"] == "tess" and revokes[0]["after"]["why"] == "password reset"


def test_an_audit_search_for_the_last_unicode_character_answers(dashboard):
    base, _ = dashboard
    quinn = login(base, "quinn")
    for action in ("\U0010ffff", "user.\U0010ffff"):
        r = quinn.get("/api/v1/audit", params={"action": action})
        assert r.status_code == 200 and r.json()["events"] == [], (action, r.status_code, r.text[:200])


def test_an_audit_page_past_the_largest_seq_is_refused_not_a_500(dashboard):
    """Found by schemathesis: before_seq beyond a BIGINT reached SQLite, which cannot bind it (500)."""
    base, _ = dashboard
    quinn = login(base, "quinn")
    assert quinn.get("/api/v1/audit", params={"before_seq": 2**63 - 1}).status_code == 200
    r = quinn.get("/api/v1/audit", params={"before_seq": 180493930241544126464})
    assert r.status_code == 422, (r.status_code, r.text[:200])


def test_the_json_export_carries_audit_events_only_for_auditors(dashboard):
    base, app = dashboard
    store = app.state.store
    run_id = store.write_run(make_record("NTE0000001", "FAIL")).run_id
    store.add_disposition(run_id, "scrap", "quinn", "dropped on the floor")
    got = {}
    for user in ("olga", "tess", "quinn"):
        runs = login(base, user).get("/api/v1/export.json").json()["runs"]
        assert [r["run_id"] for r in runs] == [str(run_id)] and runs[0]["dispositions"], user
        got[user] = runs[0].get("audit")
    assert got["olga"] is None and got["tess"] is None  # no audit.read
    assert [a["action"] for a in got["quinn"]] == ["disposition.scrap"]


def test_the_api_description_needs_a_login_unless_public(dashboard, web_store):
    base, _ = dashboard
    for path in ("/openapi.json", "/api/docs"):
        assert httpx.get(f"{base}{path}").status_code == 401, path
    olga = login(base, "olga")
    assert olga.get("/openapi.json").json()["info"]["title"] == "NT-ARS calibration line"
    assert "swagger" in olga.get("/api/docs").text.lower()
    with live_dashboard(web_store, public_api_docs=True) as (public, _):
        assert httpx.get(f"{public}/openapi.json").status_code == 200
