"""The records pages in headless Chromium (Debian's, driven by playwright): quality finds a unit by a scanned
serial, opens its attempts and plots, downloads the MCAP and appends a disposition; an operator is not offered
the form and is refused by the server. Screenshots of the records and unit pages go to docs/screenshots/ when
NTARS_SCREENSHOTS=1 (else to the test's temporary directory, so the pages are still rendered)."""

from __future__ import annotations

import pytest

from tests.web import records_data as rd
from tests.web.browser import post_disposition_from_page, shots_dir, wait_js
from tests.web.live import password_of
from tests.web.records_data import FAIL_CODE, FAILING

pytestmark = pytest.mark.browser
records_data, records_store, records_dashboard = rd.records_data, rd.records_store, rd.records_dashboard




def _login(browser, base: str, username: str, next_path: str):
    ctx = browser.new_context(accept_downloads=True, viewport={"width": 1400, "height": 1000})
    page = ctx.new_page()
    page.set_default_timeout(15_000)
    page.goto(f"{base}/login?next={next_path}")
    page.fill("#username", username)
    page.fill("#password", password_of(username))
    page.click("#submit")
    page.wait_for_url(f"{base}{next_path}*")
    return ctx, page


def test_quality_finds_a_unit_downloads_its_recording_and_disposes(browser, records_dashboard, tmp_path):
    base = records_dashboard[0]
    ctx, page = _login(browser, base, "quinn", "/records")
    # a prefix lists runs; a scanned serial (Enter at its end) opens the unit
    page.fill("#serial", "NTA007")
    page.press("#serial", "Enter")
    wait_js(page, "document.querySelectorAll('#rows tr.clickable').length === 6")
    assert page.locator("#rows tr.failing").count() == 3
    page.fill("#serial", FAILING)
    page.press("#serial", "Enter")
    page.wait_for_url(f"{base}/units/{FAILING}")
    page.wait_for_selector("details.attempt")
    assert page.locator("details.attempt").count() == 2
    latest = page.locator("details.attempt[data-attempt='2']")
    assert latest.get_attribute("open") is not None
    latest.locator(".plots svg.chart").first.wait_for()
    assert latest.locator(".plots svg.chart").count() >= 4
    # the first attempt: its failing measurement is marked with a symbol and a word, not colour alone
    first = page.locator("details.attempt[data-attempt='1']")
    first.locator("summary").click()
    row = first.locator(f"table.measurements tr[data-name='{FAIL_CODE}']")
    assert "failing" in row.get_attribute("class") and "FAIL" in row.inner_text()
    assert first.locator("table.measurements tr.failing").count() >= 1
    assert first.locator("table.measurements tr:not(.failing) .fail").count() == 0
    first.locator(".plots svg.chart").first.wait_for()
    # the MCAP downloads: the unit's own cut, and the plate's whole file
    with page.expect_download() as dl:
        first.locator("a.download").click()
    saved = tmp_path / "download.mcap"
    dl.value.save_as(saved)
    assert saved.read_bytes()[:5] == b"\x89MCAP" and FAILING in dl.value.suggested_filename
    assert 0 < saved.stat().st_size < rd_size(records_dashboard, FAILING, 1) / 2  # one unit of four
    with page.expect_download() as dl:
        first.locator("a.download-plate").click()
    whole = tmp_path / "plate.mcap"
    dl.value.save_as(whole)
    assert whole.stat().st_size == rd_size(records_dashboard, FAILING, 1)
    # append a disposition
    form = first.locator("form.disposition")
    form.locator("select[name=kind]").select_option("override")
    form.locator("select[name=new_outcome]").select_option("PASS")
    form.locator("textarea[name=justification]").fill("bench re-test: gyro bias 1.1 deg/s, fixture cable was loose")
    form.locator("button[type=submit]").click()
    wait_js(page, "document.querySelector(\"details.attempt[data-attempt='1'] table.dispositions\") !== null")
    first = page.locator("details.attempt[data-attempt='1']")
    assert "recorded FAIL" in first.locator("summary").inner_text()
    assert "fixture cable was loose" in first.locator("table.dispositions").inner_text()
    assert "quinn" in first.locator("table.dispositions").inner_text()
    ctx.close()


def rd_size(records_dashboard, serial: str, attempt: int) -> int:
    store = records_dashboard[2]
    from db.queries import RunFilter, find_runs

    with store.engine.connect() as conn:
        return next(r["mcap_size"] for r in find_runs(conn, RunFilter(serial=serial)) if r["attempt"] == attempt)


def test_operator_is_not_offered_the_disposition_form_and_the_server_refuses(browser, records_dashboard):
    base = records_dashboard[0]
    ctx, page = _login(browser, base, "olga", f"/units/{FAILING}")
    page.wait_for_selector("details.attempt")
    page.locator("details.attempt[data-attempt='1'] summary").click()
    page.locator("details.attempt[data-attempt='1'] table.measurements").wait_for()
    assert page.locator("form.disposition").count() == 0
    assert page.locator("a.download").count() >= 1  # operators may still read records
    run_id = page.locator("details.attempt[data-attempt='1']").get_attribute("id").removeprefix("run-")
    status = post_disposition_from_page(page, run_id)
    assert status == 403
    ctx.close()


def test_screenshots_of_the_records_pages(browser, records_dashboard, records_data, tmp_path):
    out = shots_dir(tmp_path)
    base = records_dashboard[0]
    ctx, page = _login(browser, base, "quinn", "/records")
    wait_js(page, "document.querySelectorAll('#rows tr.clickable').length === 6")
    page.screenshot(path=str(out / "records.png"), full_page=True)
    page.goto(f"{base}/units/{FAILING}")
    page.locator("details.attempt[data-attempt='2'] .plots svg.chart").first.wait_for()
    page.locator("details.attempt[data-attempt='1'] summary").click()
    page.locator("details.attempt[data-attempt='1'] .plots svg.chart").first.wait_for()
    page.screenshot(path=str(out / "unit.png"), full_page=True)
    for name in ("records", "unit"):  # the run and quality pages: tests/web/test_browser_quality.py, at 1920×1080
        assert (out / f"{name}.png").stat().st_size > 10_000
    ctx.close()


def test_a_recording_removed_under_retention_reads_so_on_the_run_page(browser, records_dashboard, records_data):
    import time

    from station.recording.retention import BUSY_S, RetentionPolicy, apply_retention

    base, _, store = records_dashboard
    _, runs_dir, _ = records_data.run_with_own_recording(store, "NTA0070004", 1, "NTA0079989")
    assert apply_retention(runs_dir, RetentionPolicy(max_age_days=1e-6), store, "st:retention",
                           now=time.time() + 2 * BUSY_S)
    ctx, page = _login(browser, base, "quinn", "/units/NTA0079989")
    text = page.locator("details.attempt p.retention").inner_text()
    assert text.startswith("Recording removed under the retention policy on ") and "audited" in text
    assert page.locator("details.attempt a.download").count() == 0
    assert "No plots: recording removed under the retention policy" in page.locator("details.attempt").inner_text()
    ctx.close()
