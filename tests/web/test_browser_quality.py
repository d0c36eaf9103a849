"""The quality views in headless Chromium over a week of a line's records (tests/web/quality_data.py: the real
station's runs, noise.accel the top failure): Cpk of every quantity, worst first, one row each with the host's
estimate beside the unit's; chart labels that never overlap (every label's box measured in the rendered page);
control limits inside the quantity's physical range; the run page leading with what failed, in words.
Screenshots of the quality and run pages at 1920×1080 go to docs/screenshots/ when NTARS_SCREENSHOTS=1."""

from __future__ import annotations

import math
import re
import sqlite3
import statistics
from datetime import timedelta
from pathlib import Path

import pytest

from tests.web import quality_data as qd
from tests.web.browser import shots_dir, wait_js
from tests.web.conftest import session
from tests.web.live import password_of

pytestmark = pytest.mark.browser
week_data, week_dashboard = qd.week_data, qd.week_dashboard
A = "/api/v1/analytics"
FULL_HD = {"width": 1920, "height": 1080}

# every rendered chart label's box, and the pairs of them that intersect (by more than a rounding's width)
OVERLAPS = """(sel) => {
  const out = [];
  for (const svg of document.querySelectorAll(sel)) {
    const boxes = [...svg.querySelectorAll("text")].map(t => [t.textContent, t.getBoundingClientRect()])
      .filter(([, b]) => b.width > 0);
    for (let i = 0; i < boxes.length; i++) for (let j = i + 1; j < boxes.length; j++) {
      const [ta, a] = boxes[i], [tb, b] = boxes[j];
      const dx = Math.min(a.right, b.right) - Math.max(a.left, b.left);
      const dy = Math.min(a.bottom, b.bottom) - Math.max(a.top, b.top);
      if (dx > 0.5 && dy > 0.5) out.push([ta, tb]);
    }
  }
  return out;
}"""
LABELS = "sel => [...document.querySelectorAll(sel + ' text')].filter(t => t.getBoundingClientRect().width).length"


def _page(browser, base: str, path: str, viewport=FULL_HD):
    ctx = browser.new_context(viewport=viewport)
    page = ctx.new_page()
    page.set_default_timeout(20_000)
    page.goto(f"{base}/login?next={path}")
    page.fill("#username", "quinn")
    page.fill("#password", password_of("quinn"))
    page.click("#submit")
    page.wait_for_url(f"{base}{path}*")
    return ctx, page


def _values(db: Path, name: str) -> list[float]:
    with sqlite3.connect(db) as c:
        return [v for (v,) in c.execute("SELECT value FROM measurements WHERE name = ? AND value IS NOT NULL",
                                        (name,))]


def test_cpk_has_every_measurement_once_worst_first_with_units(week_dashboard, week_data):
    base, _, store = week_dashboard
    t0 = week_data.originals[0].started_at
    every = {"since": (t0 - timedelta(hours=qd.HOURS + 1)).isoformat(), "until": (t0 + timedelta(hours=1)).isoformat()}
    with session(base, "quinn") as c:
        r = c.get(A + "/cpk", params=every).json()
        chart = c.get(A + "/control-chart", params={"name": "noise.accel", "table": "measurement",
                                                    "limit": 5000, **every}).json()
    rows = r["quantities"]
    names = [q["name"] for q in rows]
    assert len(names) == len(set(names))  # one row per quantity
    assert {m["name"] for m in r["measurements"]} <= set(names)
    noise = next(q for q in rows if q["name"] == "noise.accel")
    vals = _values(Path(store.engine.url.database), "noise.accel")
    mean, sd = statistics.fmean(vals), statistics.stdev(vals)
    assert noise["n"] == len(vals) == week_data.copies + qd.UNITS
    assert noise["cpk"] == pytest.approx((600 - mean) / (3 * sd)) and noise["cpk"] < 0
    assert noise["unit"] == "ug/sqrtHz" and noise["host"] is None
    # a calibration parameter: the judged (unit's) value with the host's estimate beside it
    bias = next(q for q in rows if q["name"] == "gyro.bias.x")
    assert bias["kind"] == "measurement" and bias["host"]["n"] == bias["n"] and bias["unit"] == "deg/s"
    assert bias["host_minus_unit"] == pytest.approx(bias["host"]["mean"] - bias["mean"], abs=1e-9)
    worst = [min(x for x in (q["cpk"], (q["host"] or {}).get("cpk")) if x is not None) for q in rows
             if q["cpk"] is not None or (q["host"] or {}).get("cpk") is not None]
    assert worst == sorted(worst) and len(worst) > 20
    tail = rows[len(worst):]
    assert tail and all(q["cpk"] is None and (q["host"] or {}).get("cpk") is None for q in tail)
    # mean − 3σ of this noise density is far below zero; the chart's LCL stops at the physical bound
    assert chart["mean"] - 3 * chart["sigma"] < -500
    assert chart["bounds"] == {"lower": 0.0, "upper": None} and chart["lcl"] == 0.0
    assert chart["ucl"] == pytest.approx(chart["mean"] + 3 * chart["sigma"])


def _labels_clear(page, sel: str, at_least: int) -> None:
    n = page.evaluate(LABELS, sel)
    assert n >= at_least, (sel, n)  # the charts have their labels: an empty chart would pass anything
    assert page.evaluate(OVERLAPS, sel) == [], sel


def test_quality_page_ranks_and_its_chart_labels_never_overlap(browser, week_dashboard, tmp_path):
    base = week_dashboard[0]
    ctx, page = _page(browser, base, "/quality")
    wait_js(page, "document.querySelectorAll('#cpk tbody tr').length > 20")
    page.locator("#control svg.chart").wait_for()
    page.locator("#pareto svg.chart").wait_for()
    page.locator("#yield svg.chart").wait_for()
    cells = page.eval_on_selector_all("#cpk tbody tr", """rows => rows.map(r => [r.dataset.name,
        ...[...r.cells].map(c => c.textContent)])""")
    names = [c[0] for c in cells]
    assert len(names) == len(set(names)) and "noise.accel" in names
    noise = next(c for c in cells if c[0] == "noise.accel")
    assert noise[2] == "µg/√Hz"
    # the worst quantity is charted first
    first = cells[0][0]
    assert first in page.locator("#param").evaluate("s => s.selectedOptions[0].textContent")
    # noise.accel, the line's top failure: hundreds of points, a quarter of them out of limits
    page.select_option("#param", label="noise.accel")
    for box, what in (("control", "control chart"), ("histogram", "histogram")):
        label = f"document.querySelector('#{box} svg.chart').getAttribute('aria-label')"
        wait_js(page, f"{label} === '{what} of noise.accel'")
    assert page.locator("#control path.dot.abnormal").count() > 100
    refs = page.locator("#control text.reflabel").all_text_contents()
    assert "LCL 0" in refs and not any(t.startswith("LCL -") for t in refs)
    assert any(t.startswith("outside the limits (") for t in page.locator("#control text").all_text_contents())
    for sel in ("#control svg.chart", "#histogram svg.chart", "#pareto svg.chart", "#yield svg.chart"):
        _labels_clear(page, sel, 8)
    # hourly buckets over 7 days: added up into bars a person can see, labels apart
    page.select_option("#bucket", "hour")
    page.click("#window button[type=submit]")
    wait_js(page, "document.querySelector('#yieldtotal').textContent.includes('hourly buckets')")
    buckets = int(page.locator("#yield").get_attribute("data-buckets"))
    assert 20 <= buckets <= 42
    widths = page.eval_on_selector_all("#yield rect.bar", "rs => rs.map(r => r.getBoundingClientRect().width)")
    assert len(widths) > 20 and min(widths) >= 3, min(widths)
    _labels_clear(page, "#yield svg.chart", 8)
    page.screenshot(path=str(shots_dir(tmp_path) / "quality.png"), full_page=True)
    # narrower: the charts scale as a whole, so their labels still keep apart
    page.set_viewport_size({"width": 1280, "height": 720})
    for sel in ("#control svg.chart", "#histogram svg.chart", "#pareto svg.chart", "#yield svg.chart"):
        _labels_clear(page, sel, 8)
    ctx.close()


def test_run_page_leads_with_what_failed_in_words(browser, week_dashboard, week_data, tmp_path):
    base = week_dashboard[0]
    rec = week_data.original(qd.NOISY_SLOTS[0])
    ctx, page = _page(browser, base, f"/runs/{rec.run_id}")
    page.locator(".failing-list li").first.wait_for()
    page.locator(".plots svg.chart").first.wait_for()
    wait_js(page, "document.querySelectorAll('.plots svg.chart').length >= 4")
    failing = [m.name for m in rec.measurements if m.outcome == "FAIL"]
    assert len(failing) > 5
    items = page.locator(".failing-list li")
    assert items.count() == len(failing)
    assert items.first.get_attribute("data-name") == "noise.accel"  # the verdict's own first
    # the value in words is the record's (the simulated noise lands either side of 3000 µg/√Hz)
    noise = next(m for m in rec.measurements if m.name == "noise.accel")
    said = re.search(r"Accelerometer too noisy: ([\d.]+)", items.first.inner_text())
    assert said and float(said.group(1)) == pytest.approx(noise.value, rel=0.01), (said, noise.value)
    # all of them above the fold at 1920×1080, and the measurements table starts with them too
    bottoms = page.eval_on_selector_all(".failing-list li, table.measurements tbody tr.failing",
                                        "els => els.map(e => e.getBoundingClientRect().bottom)")
    list_bottom = max(bottoms[:len(failing)])
    assert list_bottom <= FULL_HD["height"], list_bottom
    first_rows = page.eval_on_selector_all("table.measurements tbody tr",
                                           f"rs => rs.slice(0, {len(failing)}).map(r => r.className)")
    assert all("failing" in c for c in first_rows)
    fail_row = page.locator("table.facts tr", has_text="Failure").inner_text()
    assert fail_row.count("noise.accel") == 1 and "Accelerometer too noisy" in fail_row
    # the ±2 mg norm limits are drawn on the norm bars, and no chart's labels overlap
    mg = page.locator("svg.chart[aria-label='verification norm and vector errors']")
    refs = mg.locator("text.reflabel").all_text_contents()
    assert "norm high 2" in refs and "norm low -2" in refs
    _labels_clear(page, ".plots svg.chart", 40)
    page.screenshot(path=str(shots_dir(tmp_path) / "run.png"))  # what 1920×1080 shows first
    # a disposition, then the audit trail reads as words
    form = page.locator("form.disposition")
    form.locator("select[name=kind]").select_option("override")
    form.locator("select[name=new_outcome]").select_option("PASS")
    form.locator("textarea[name=justification]").fill("noise from a loose fixture screw, re-measured on the bench")
    form.locator("button[type=submit]").click()
    page.locator("table.audit tbody tr").first.wait_for()
    audit = page.locator("table.audit").inner_text()
    assert "{" not in audit and '"' not in audit
    row = page.locator("table.audit tbody tr").first.inner_text()
    assert "quinn" in row and "Overrode the outcome: FAIL → PASS." in row
    assert "Why: “noise from a loose fixture screw, re-measured on the bench”" in row
    ctx.close()


def test_measurement_catalog_bounds_hold_for_what_the_station_measured(week_data):
    """The catalog's physical ranges are true of every value the real station reported: a bound that a real
    value crosses would clamp a control limit inside the data."""
    from station.recipes.catalog import catalog_entry

    checked = 0
    for rec in week_data.originals:
        for m in rec.measurements:
            e = catalog_entry(m.name)
            assert e is not None, m.name  # every reported measurement is in the catalog
            if m.value is None or not math.isfinite(m.value):
                continue
            assert e.lower is None or m.value >= e.lower, (m.name, m.value)
            assert e.upper is None or m.value <= e.upper, (m.name, m.value)
            checked += e.lower is not None or e.upper is not None
    assert checked > 8 * 10
