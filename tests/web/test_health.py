"""/healthz for monitoring: no login needed, says whether the records store answers, 503 when it does not."""

from __future__ import annotations

import os

import httpx

from tests.web.live import live_dashboard


def test_healthz_reports_the_store_and_the_stations_without_a_login(dashboard):
    base, _ = dashboard
    r = httpx.get(f"{base}/healthz")
    assert r.status_code == 200
    body = r.json()
    assert body["ok"] is True and body["db"]["ok"] is True and body["db"]["dialect"] == "sqlite"
    assert body["stations"] == 0 and body["uptime_s"] >= 0


def test_healthz_is_503_with_the_reason_when_the_store_is_gone(web_store):
    with live_dashboard(web_store) as (base, _):
        web_store.engine.dispose()
        path = web_store.engine.url.database
        os.remove(path)
        os.makedirs(path)  # a directory where the database file was: every connection now fails
        r = httpx.get(f"{base}/healthz")
    assert r.status_code == 503
    assert r.json()["ok"] is False and r.json()["db"]["error"]
