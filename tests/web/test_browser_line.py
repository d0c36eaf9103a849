"""The line page and the operator's screen in headless Chromium, fed by a scripted station over HTTP."""

from __future__ import annotations

import struct
import time
from pathlib import Path

import httpx
import pytest

from station.recipes.words import explain, explain_dict
from tests.web.browser import shots_dir
from tests.web.live import live_dashboard, password_of
from tests.web.test_line_api import ScriptedStation, station_token

pytestmark = pytest.mark.browser
OFFLINE_AFTER_S = 1.0




@pytest.fixture
def line(web_store):
    with live_dashboard(web_store, offline_after_s=OFFLINE_AFTER_S) as (base, app):
        st = ScriptedStation(base, station_token(app), bays=("A", "B"))
        st.report()
        st.start_heartbeat(0.2)
        yield base, app, st
        st.close()
        app.state.hub.close()  # ends the pages' event streams so the server can stop


def shot_path(tmp_path: Path, name: str) -> Path:
    """docs/screenshots/<name> when NTARS_SCREENSHOTS=1, else the test's temporary directory (the page is still
    rendered). docs' line.png and operator.png come from the real station (test_browser_line_tv.py,
    test_browser_e2e.py); the scripted
    station here gives the picture of a faulted bay."""
    return shots_dir(tmp_path) / name


def page_for(browser, base: str, user: str, width: int = 1600, height: int = 1000):
    ctx = browser.new_context(base_url=base, viewport={"width": width, "height": height})
    r = ctx.request.post("/api/v1/session", data={"username": user, "password": password_of(user)})
    assert r.ok, r.text()
    page = ctx.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.errors = errors
    return page


def wait_until(pred, timeout: float = 5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = pred()
        if got:
            return got
        time.sleep(0.05)
    raise AssertionError("condition not met in time")


def test_line_page_updates_live_and_shows_offline(browser, line, tmp_path):
    base, _app, st = line
    st.set_bay("A", state="running", operator="olga", recipe="standard", run_uid="r-1", expected_s=120.0,
               elapsed_s=31.0, progress=0.25, step={"index": 1, "count": 6, "label": "accelerometer, face +Z"},
               slots=[{"slot": 1, "serial": "NTARS-000101", "outcome": "PASS"},
                      {"slot": 2, "serial": "NTARS-000102", "outcome": "FAIL", "failure_code": "accel.bias",
                       "reason": "accel.bias = 0.31 m/s² is outside [-0.2, 0.2]"},
                      {"slot": 3, "serial": "NTARS-000103"}])
    st.set_bay("B", state="faulted", alarms=[{"code": "GIMBAL_DRIVE_FAULT", "message": "outer axis: drive fault",
                                              "since": time.time() - 40}])
    page = page_for(browser, base, "quinn")
    page.goto("/")
    bay = page.locator("#bay-st1-A")
    bay.locator("text=Step 2 of 6: accelerometer, face +Z").wait_for(timeout=5000)
    assert bay.get_attribute("data-state") == "running"
    assert "RUNNING" in bay.locator(".state").inner_text().upper()
    fail = bay.locator('[data-slot="2"] .outcome')
    assert fail.get_attribute("data-outcome") == "FAIL" and "✖" in fail.inner_text()
    assert bay.locator('[data-slot="1"] .outcome').inner_text().strip().endswith("PASS")
    assert "Elapsed 0:31 / expected 2:00" in bay.inner_text()
    assert "GIMBAL_DRIVE_FAULT" in page.locator("#bay-st1-B").inner_text()
    assert page.locator("#bay-st1-B .state").get_attribute("data-state") == "faulted"
    assert page.locator("#units").inner_text() == "0"

    # a new step reaches the page within a second of the station's report
    worst = 0.0
    for i in (2, 3, 4):
        label = f"gyro turn {i}"
        st.set_bay("A", step={"index": i, "count": 6, "label": label}, progress=i / 6)
        t0 = time.monotonic()
        st.report()
        page.locator(f"#bay-st1-A >> text=Step {i + 1} of 6: {label}").wait_for(timeout=1000)
        worst = max(worst, time.monotonic() - t0)
    assert worst < 1.0
    page.wait_for_timeout(300)
    page.screenshot(path=str(shot_path(tmp_path, "line-fault.png")), full_page=True)

    # silence: the station and its bays show offline, without a reload
    st.stop_heartbeat()
    t0 = time.monotonic()
    page.locator('#station-st1[data-online="false"]').wait_for(timeout=int((OFFLINE_AFTER_S + 1.5) * 1000))
    assert time.monotonic() - t0 < OFFLINE_AFTER_S + 1.5
    assert page.locator("#bay-st1-A").get_attribute("data-state") == "offline"
    assert "OFFLINE" in page.locator("#station-st1").inner_text()
    # and back online at its next report
    st.report()
    page.locator('#station-st1[data-online="true"]').wait_for(timeout=2000)
    assert page.errors == []


def test_operator_enter_moves_to_the_next_slot_and_never_starts(browser, line):
    base, app, st = line
    page = page_for(browser, base, "olga")
    page.goto("/operator")
    page.locator("#serial-8").wait_for()
    assert page.locator("input.serial").count() == 8
    assert page.evaluate("document.activeElement.id") == "serial-1"
    for i in range(1, 9):
        page.keyboard.type(f"NTARS-00020{i}\n")
        want = f"serial-{i + 1}" if i < 8 else "start"
        assert page.evaluate("document.activeElement.id") == want
    # a scanner that carries on typing into the Start button does not press it
    page.keyboard.type("NTARS-000299\n")
    page.keyboard.press("Enter")
    page.wait_for_timeout(600)
    assert app.state.hub.commands == {} and st.received == []
    assert page.locator("#serial-8").input_value() == "NTARS-000208"
    assert page.errors == []


def test_operator_start_reaches_the_station_and_shows_pass_fail(browser, line, tmp_path):
    base, _app, st = line
    page = page_for(browser, base, "olga", width=1400, height=1100)
    page.goto("/operator")
    page.locator("#serial-8").wait_for()
    page.select_option("#bay", "A")
    for s in ("ntars-000301\n", "NTARS-000302\n", "NTARS-000303\n"):
        page.keyboard.type(s)
    # the pattern is checked before anything is sent
    page.locator("#serial-4").fill("bad code")
    page.locator("#serial-4").dispatch_event("input")
    assert "not a valid serial" in page.locator("#check-4").inner_text()
    page.click("#start")
    assert "Slot 4" in page.locator("#message").inner_text()
    page.locator("#serial-4").fill("")
    page.click("#start")
    start = wait_until(lambda: next((c for c in st.received if c["type"] == "start"), None), timeout=5)
    assert start["bay"] == "A" and start["operator"] == "olga"
    assert start["serials"] == ["NTARS-000301", "NTARS-000302", "NTARS-000303", None, None, None, None, None]
    page.locator("#bay-state [data-state=running]").wait_for(timeout=3000)
    page.locator("#result-1 >> text=testing").wait_for(timeout=2000)

    # abort asks first; "No" keeps the run going
    page.click("#abort")
    assert page.locator("#confirm-abort").is_visible()
    page.click("#abort-no")
    page.wait_for_timeout(400)
    assert [c["type"] for c in st.received] == ["start"]

    scale = {"name": "gyro.scale.x", "value": 1.021, "unit": "1", "low": 0.99, "high": 1.01}
    st.set_bay("A", state="idle", step=None, progress=1.0, elapsed_s=118.0, slots=[
        {"slot": 1, "serial": "NTARS-000301", "outcome": "PASS"},
        {"slot": 2, "serial": "NTARS-000302", "outcome": "FAIL", "failure_code": "gyro.scale.x",
         "reason": "gyro.scale.x = 1.021 is outside [0.99, 1.01]", **explain_dict("gyro.scale.x", [scale])},
        {"slot": 3, "serial": "NTARS-000303", "outcome": "ERROR", "failure_code": "LINK_LOST",
         "reason": "slot 3: the unit's link dropped", **explain_dict("LINK_LOST")}])
    page.locator("#result-3 [data-outcome=ERROR]").wait_for(timeout=2000)
    assert page.locator("#result-1 .outcome").inner_text().strip().endswith("PASS")
    r2 = page.locator("#result-2").inner_text()
    assert "FAIL" in r2 and "Gyroscope scale out of range: 1.02, allowed 0.99 to 1.01" in r2
    assert "gyro.scale.x = 1.021" in r2  # the station's own message stays, as detail
    assert "The unit stopped talking to the station" in page.locator("#result-3").inner_text()
    assert page.locator("#serial-1").input_value() == ""  # the next plate is scanned into empty slots
    assert "olga" in page.locator("#operator-name").inner_text()
    page.wait_for_timeout(200)
    page.screenshot(path=str(tmp_path / "operator.png"), full_page=True)
    assert page.errors == []


def test_operator_abort_after_confirmation(browser, line):
    base, _app, st = line
    st.set_bay("B", state="running", slots=[{"slot": 1, "serial": "NTARS-000401"}],
               step={"index": 0, "count": 6, "label": "home"})
    page = page_for(browser, base, "olga")
    page.goto("/operator")
    page.locator("#serial-8").wait_for()
    page.select_option("#bay", "B")
    page.locator("#abort").wait_for(state="visible", timeout=3000)
    assert page.locator("#start").is_disabled()
    page.click("#abort")
    page.fill("#abort-reason", "wrong plate")
    page.click("#abort-yes")
    abort = wait_until(lambda: next((c for c in st.received if c["type"] == "abort"), None), timeout=5)
    assert (abort["bay"], abort["operator"], abort["reason"]) == ("B", "olga", "wrong plate")
    # the choice of bay is remembered
    page.reload()
    page.locator("#serial-8").wait_for()
    assert page.locator("#bay").input_value() == "B"
    assert page.errors == []


def test_a_fail_slot_reads_in_plain_words_with_what_to_do(browser, line):
    """The words the station reports with a slot (station/recipes/words.py, as station/service/bay.py adds them)
    are what the operator reads first, numbers filled in; the code and the station's message stay as detail.
    The line page's tile and an alarm say the same."""
    base, _app, st = line
    noise = {"name": "noise.accel", "value": 3025.18, "unit": "ug/sqrtHz", "low": None, "high": 600.0}
    message = "noise.accel = 3025.18 ug/sqrtHz is outside [—, 600]"
    st.set_bay("A", state="idle", slots=[
        {"slot": 1, "serial": "NTARS-000501", "outcome": "PASS"},
        {"slot": 2, "serial": "NTARS-000502", "outcome": "FAIL", "failure_code": "noise.accel", "reason": message,
         **explain_dict("noise.accel", [noise])}])
    st.set_bay("B", state="faulted", alarms=[{"code": "GIMBAL_LATCHED", "message": "outer axis: e-stop latched",
                                              "since": time.time(), **explain_dict("GIMBAL_LATCHED")}])
    want = explain("noise.accel", [noise])
    page = page_for(browser, base, "olga")
    page.goto("/operator")
    page.locator("#serial-8").wait_for()
    page.select_option("#bay", "A")
    box = page.locator("#result-2")
    box.locator("[data-outcome=FAIL]").wait_for(timeout=3000)
    assert box.locator(".reason").inner_text() == "Accelerometer too noisy: 3025 µg/√Hz, limit 600 µg/√Hz"
    assert box.locator(".reason").inner_text() == want.reason
    assert box.locator(".action").inner_text() == "→ check the unit's mounting; retest once, then scrap"
    assert box.locator(".detail").inner_text() == message  # names its code already: not said twice
    assert page.locator("#result-1 .reason").count() == 0 and page.locator("#result-1 .action").count() == 0
    page.select_option("#bay", "B")
    alarm = page.locator("#alarms li").first
    alarm.wait_for(timeout=3000)
    assert explain("GIMBAL_LATCHED").line() in alarm.inner_text() and "GIMBAL_LATCHED" in alarm.inner_text()

    line_page = page_for(browser, base, "quinn", width=1920, height=1080)
    line_page.goto("/")
    tile = line_page.locator('#bay-st1-A [data-slot="2"]')
    tile.locator(".plain").wait_for(timeout=3000)
    assert tile.locator(".plain").inner_text() == want.reason
    assert tile.locator(".action").inner_text() == f"→ {want.action}"
    assert tile.get_attribute("title") == message
    assert page.errors == [] and line_page.errors == []


def test_a_queued_plate_names_the_batch_queue_not_an_operator(browser, line):
    base, _app, st = line
    st.set_bay("A", state="running", operator="batch", recipe="standard", slots=[{"slot": 1, "serial": "NTARS-000601"}],
               step={"index": 0, "count": 6, "label": "home"})
    st.set_bay("B", state="running", operator="olga", slots=[{"slot": 1, "serial": "NTARS-000602"}],
               step={"index": 0, "count": 6, "label": "home"})
    page = page_for(browser, base, "quinn", width=1920, height=1080)
    page.goto("/")
    page.locator("#bay-st1-A >> text=From the batch queue").wait_for(timeout=3000)
    assert "Operator batch" not in page.locator("#bay-st1-A").inner_text()
    assert "Operator olga" in page.locator("#bay-st1-B .meta").inner_text()
    assert page.errors == []


def test_favicon_is_served_and_no_page_404s(browser, line):
    """/favicon.ico, asked for by browsers on every page (logged in or not), is a real icon; no page's load
    has a 404 in it."""
    base, _app, _st = line
    r = httpx.get(f"{base}/favicon.ico")
    assert r.status_code == 200 and r.headers["content-type"] == "image/x-icon"
    sizes = ico_sizes(r.content)
    assert {16, 32} <= sizes, sizes
    missing: list[str] = []
    ctx = browser.new_context(base_url=base)
    anon = ctx.new_page()
    anon.on("response", lambda resp: missing.append(resp.url) if resp.status == 404 else None)
    anon.goto("/login")
    assert anon.evaluate("fetch('/favicon.ico').then(r => [r.status, r.headers.get('content-type')])") == [
        200, "image/x-icon"]
    page = page_for(browser, base, "ada")
    page.on("response", lambda resp: missing.append(resp.url) if resp.status == 404 else None)
    for path in ("/", "/operator", "/records", "/quality", "/admin"):
        page.goto(path)
        page.wait_for_load_state("networkidle")
        assert page.evaluate("fetch('/favicon.ico').then(r => r.status)") == 200
    assert missing == []


def ico_sizes(data: bytes) -> set[int]:
    """The image sizes in an ICO file, each entry checked to hold a PNG of the size it declares."""
    reserved, kind, count = struct.unpack_from("<HHH", data, 0)
    assert (reserved, kind) == (0, 1) and count >= 1
    sizes = set()
    for i in range(count):
        w, h, _c, _r, _planes, _bpp, size, offset = struct.unpack_from("<BBBBHHII", data, 6 + 16 * i)
        img = data[offset : offset + size]
        assert len(img) == size and img[:8] == b"\x89PNG\r\n\x1a\n"
        assert struct.unpack(">II", img[16:24]) == (w or 256, h or 256)
        sizes.add(w)
    return sizes
