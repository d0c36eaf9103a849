"""A plate belongs to the operator until she lets go, in headless Chromium through the real station service
(a simulated 2-unit bay) and the dashboard's batch dispatcher (issue 15):

- she aborts a batch plate: the screen says "Aborted — unload the plate", the bay does not run again, and the
  aborted units are not put back in the queue by themselves;
- her hand-started plate finishes: its verdicts stay, and a batch queued meanwhile does not take the bay
  until she presses "New plate"; the first scan of a plate clears the last plate's verdicts."""

from __future__ import annotations

import contextlib
import tempfile
import time
from pathlib import Path

import httpx
import pytest

from tests.web.browser import wait_js
from tests.web.live import password_of
from tests.web.test_browser_e2e import RealLine, login

pytestmark = [pytest.mark.browser, pytest.mark.timeout(240)]
UNITS = 2


@pytest.fixture(scope="module")
def line():
    with tempfile.TemporaryDirectory(prefix="ntars-hold-") as tmp, RealLine(Path(tmp), units=UNITS, defects={}) as st:
        yield st


@contextlib.contextmanager
def tech(line):
    """The technician's API session (she queues batches)."""
    with httpx.Client(base_url=line.base, timeout=10) as c:
        r = c.post("/api/v1/session", json={"username": "tess", "password": password_of("tess")})
        r.raise_for_status()
        c.headers["X-CSRF-Token"] = r.json()["csrf_token"]
        yield c


def items(c: httpx.Client, batch_id: str) -> dict[str, dict]:
    return {i["serial"]: i for i in c.get(f"/api/v1/batches/{batch_id}").json()["items"]}


def still_for(line, seconds: float, plates_done: int) -> None:
    """The bay stays idle with no new plate for `seconds` (several report cycles and dispatcher looks)."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        bay = line.engine_bay()
        assert bay.state == "idle" and bay.plates_done == plates_done, (bay.state, bay.plates_done, bay.serials)
        time.sleep(0.1)


def test_an_aborted_batch_plate_waits_to_be_unloaded_and_is_not_requeued(browser, line):
    ctx, page = login(browser, line.base, "olga", "/operator")
    page.locator(f"#serial-{UNITS}").wait_for()
    with tech(line) as c:
        serials = ["NTK0000001", "NTK0000002"]
        batch = c.post("/api/v1/batches", json={"serials": serials, "note": "abort flow"}).json()
        page.locator("#bay-state [data-state=running]").wait_for(timeout=30_000)
        assert line.engine_bay().operator == "batch" and line.engine_bay().serials == serials
        wait_js(page, "document.getElementById('step').textContent.startsWith('Step ')", timeout=30_000)
        page.click("#abort")
        page.fill("#abort-reason", "wrong plate loaded")
        page.click("#abort-yes")
        page.locator("#step[data-held=aborted]").wait_for(timeout=30_000)
        assert page.locator("#step").inner_text() == "Aborted \u2014 unload the plate"
        for i in range(1, UNITS + 1):
            assert page.locator(f"#result-{i} .outcome").get_attribute("data-outcome") == "ABORTED"
        done = line.engine_bay().plates_done
        still_for(line, 3.0, done)  # the bug: ~1 s later the same units ran again as attempt 2
        got = items(c, batch["batch_id"])
        assert [(got[s]["state"], got[s]["outcome"], got[s]["tries"]) for s in serials] == [
            ("done", "ABORTED", 1)] * 2, got
        assert page.locator("#result-1 .outcome").get_attribute("data-outcome") == "ABORTED"  # still hers
    assert page.errors == []
    ctx.close()


def test_a_hand_plate_keeps_its_verdicts_and_the_bay_until_the_operator_lets_go(browser, line):
    ctx, page = login(browser, line.base, "olga", "/operator")
    page.locator(f"#serial-{UNITS}").wait_for()
    serials = ["NTM0000001", "NTM0000002"]
    held = line.engine_bay().holding  # the abort test's plate, if it ran: the first scan lets it go
    page.locator("#serial-1").focus()
    page.keyboard.type(serials[0].lower() + "\n")
    if held:
        line.wait(lambda: not line.engine_bay().holding, 15, "the first scan to clear the held plate")
        assert page.locator("#result-1 [data-outcome]").count() == 0
    page.keyboard.type(serials[1] + "\n")
    done = line.engine_bay().plates_done
    page.click("#start")
    page.locator("#bay-state [data-state=running]").wait_for(timeout=30_000)
    page.locator("#step[data-held=done]").wait_for(timeout=90_000)
    assert line.engine_bay().plates_done == done + 1
    verdicts = [page.locator(f"#result-{i} .outcome").get_attribute("data-outcome") for i in range(1, UNITS + 1)]
    assert set(verdicts) <= {"PASS", "FAIL"} and len(verdicts) == UNITS, verdicts
    with tech(line) as c:
        queued = ["NTN0000001", "NTN0000002"]
        batch = c.post("/api/v1/batches", json={"serials": queued}).json()
        still_for(line, 3.0, done + 1)  # the bug: the batch took the bay at once and replaced her verdicts
        assert {i["state"] for i in items(c, batch["batch_id"]).values()} == {"queued"}
        shown = [page.locator(f"#result-{i} .outcome").get_attribute("data-outcome") for i in range(1, UNITS + 1)]
        assert shown == verdicts and serials[0] in page.locator("#result-1").inner_text()
        page.click("#clear")  # New plate: she lets go
        assert page.locator("#result-1 [data-outcome]").count() == 0
        line.wait(lambda: line.engine_bay().operator == "batch" and line.engine_bay().serials == queued, 30,
                  "the batch to take the bay once the plate is cleared")
        assert {i["state"] for i in items(c, batch["batch_id"]).values()} == {"assigned"}
    assert page.errors == []
    ctx.close()
