"""/healthz for monitoring: no login needed, says whether the records store answers, 503 when it does not."""

from __future__ import annotations

import os

import httpx

from tests.web.live import live_dashboard


def test_healthz_reports_the_store_without_a_login_and_tells_no_more(dashboard):
    base, _ = dashboard
    r = httpx.get(f"{base}/healthz")
    assert r.status_code == 200
    body = r.json()
    assert body == {"ok": True, "uptime_s": body["uptime_s"], "db": {"ok": True}} and body["uptime_s"] >= 0


def test_healthz_is_503_with_the_reason_when_the_store_is_gone(web_store):
    with live_dashboard(web_store) as (base, _):
        web_store.engine.dispose()
        path = web_store.engine.url.database
        os.remove(path)
        os.makedirs(path)  # a directory where the database file was: every connection now fails
        r = httpx.get(f"{base}/healthz")
    assert r.status_code == 503
    assert r.json()["ok"] is False and r.json()["db"]["error"]
    assert "Error" not in r.text and "sqlite" not in r.text.lower()  # no exception text to anyone


def test_every_answer_carries_the_security_headers(dashboard):
    base, _ = dashboard
    for path in ("/healthz", "/login", "/api/v1/line", "/static/line.js", "/no-such-page", "/api/docs"):
        r = httpx.get(f"{base}{path}")
        h = r.headers
        assert h["x-content-type-options"] == "nosniff" and h["referrer-policy"] == "no-referrer", path
        assert h["x-frame-options"] == "DENY" and "frame-ancestors 'none'" in h["content-security-policy"], path
    page = httpx.get(f"{base}/login").headers["content-security-policy"]
    assert "script-src 'self'" in page and "object-src 'none'" in page
