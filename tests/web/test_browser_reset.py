"""The operator's screen on a faulted bay: only a technician sees Reset, it asks first, and the reset reaches the
station with who and why (and is in the dashboard's audit trail)."""

from __future__ import annotations

import json
import time

import pytest
import sqlalchemy as sa

from db.schema import audit_events
from tests.web.test_browser_line import line, page_for, wait_until  # noqa: F401 - the scripted line fixture

pytestmark = pytest.mark.browser
LATCH = "the gimbal is latched: outer axis: E-STOP latched, alarm 5 (ESTOP)"


def _open(browser, base: str, user: str):
    page = page_for(browser, base, user)
    page.goto("/operator")
    page.locator("#serial-8").wait_for()
    page.select_option("#bay", "B")
    page.locator("#alarms >> text=GIMBAL_LATCHED").wait_for(timeout=3000)
    return page


def test_only_a_technician_resets_a_faulted_bay_and_only_after_confirming(browser, line):  # noqa: F811
    base, app, st = line
    st.set_bay("B", state="faulted", alarms=[{"code": "GIMBAL_LATCHED", "message": LATCH, "since": time.time(),
                                              "severity": "fault"}])
    olga = _open(browser, base, "olga")
    assert "alarm 5 (ESTOP)" in olga.locator("#alarms").inner_text()
    assert olga.locator("#reset").is_hidden() and olga.locator("#start").is_disabled()

    tess = _open(browser, base, "tess")
    tess.locator("#reset").wait_for(state="visible", timeout=3000)
    tess.click("#reset")
    assert tess.locator("#confirm-reset").is_visible()
    assert "alarm 5 (ESTOP)" in tess.locator("#reset-alarms").inner_text()
    tess.click("#reset-no")  # "No" sends nothing
    tess.wait_for_timeout(400)
    assert not [c for c in st.received if c["type"] == "reset"]
    tess.click("#reset")
    tess.fill("#reset-reason", "button released, cell clear")
    tess.click("#reset-yes")
    reset = wait_until(lambda: next((c for c in st.received if c["type"] == "reset"), None), timeout=5)
    assert (reset["bay"], reset["operator"], reset["reason"]) == ("B", "tess", "button released, cell clear")
    tess.locator("#message >> text=reset done").wait_for(timeout=3000)  # the station's answer is shown
    with app.state.store.engine.connect() as conn:
        (ev,) = conn.execute(sa.select(audit_events).where(audit_events.c.action == "bay.reset")).all()
    assert ev.actor == "tess" and ev.target_id == "st1/B"
    assert json.loads(ev.after)["reason"] == "button released, cell clear"
    assert json.loads(ev.before)["alarms"][0]["code"] == "GIMBAL_LATCHED"
    assert olga.errors == [] and tess.errors == []
