"""The line screen on a wall TV, through a REAL station of three simulated bays and the dashboard, in headless
Chromium at 1280x720, 1920x1080 and 3840x2160: the rendered sizes of serials and state words against the
reading rule of docs/dashboard.md ("The line screen"), nothing overflowing its card or the screen, grey for
normal states and colour only where a person is needed, and the figures counted in units.

bay-1 calibrates a plate of 8 with one defective unit (PASS and FAIL tiles); bay-2 needs a fixture check it
never had (the station faults it, FIXTURE_CHECK_DUE); bay-3 runs a plate (RUNNING) that a technician then
aborts (aborted, to unload). Screenshots go to docs/screenshots/line.png (1920x1080) when NTARS_SCREENSHOTS=1."""

from __future__ import annotations

import contextlib
import tempfile
from pathlib import Path

import httpx
import pytest

from tests.web.browser import shots_dir, wait_js
from tests.web.live import password_of
from tests.web.test_browser_e2e import RealLine, login

pytestmark = [pytest.mark.browser, pytest.mark.timeout(300)]
SCREENS = [(1280, 720), (1920, 1080), (3840, 2160)]
PLATE = [f"NTV0000{i:02d}" for i in range(1, 9)]
ABORTED = [f"NTW0000{i:02d}" for i in range(1, 5)]
SMALL_BAY = {"plate_size": 4, "sim": {"units": 4, "ideal_fixture": True}}
MORE_BAYS = [{"name": "bay-2", "fixture_check": True, **SMALL_BAY, "sim": {**SMALL_BAY["sim"], "seed": 12}},
             {"name": "bay-3", **SMALL_BAY, "sim": {**SMALL_BAY["sim"], "seed": 13}}]
# The rule at 1920x1080 (scaled by the screen's height, of a 16:9 screen's): a state word's cap height 24 px
# (15 mm on a 55" TV, read at 3 m) - a font size of at least 32 px; a serial at least 20 px.
STATE_PX, STATE_CAP_PX, SERIAL_PX = 32.0, 24.0, 20.0

# sizes, overflows and colours as the browser rendered them
MEASURE = """() => {
  const H = Math.min(innerHeight, innerWidth * 9 / 16);
  const ctx = document.createElement("canvas").getContext("2d");
  const cap = e => { const cs = getComputedStyle(e);  // the rendered capital's height in this font
    ctx.font = `${cs.fontWeight} ${cs.fontSize} ${cs.fontFamily}`;
    return ctx.measureText("H").actualBoundingBoxAscent; };
  const px = e => parseFloat(getComputedStyle(e).fontSize);
  const over = [...document.querySelectorAll("#stations .bay, #stations .bay *, .summary, .summary *")]
    .filter(e => e.getClientRects().length && e.scrollWidth > e.clientWidth + 1)
    .map(e => `${e.closest("[id]") ? e.closest("[id]").id : ""} .${e.className} ${e.scrollWidth}>${e.clientWidth}`);
  const tiles = [...document.querySelectorAll(".slot")].map(t => ({
    bay: t.closest(".bay").id, slot: t.dataset.slot, outcome: t.querySelector(".outcome").dataset.outcome || null,
    serial_px: px(t.querySelector(".serial")), state_px: px(t.querySelector(".outcome")),
    state_cap: cap(t.querySelector(".outcome")),
    state_inside: t.querySelector(".outcome").getBoundingClientRect().right <= t.getBoundingClientRect().right + 0.5}));
  const area = [...document.querySelectorAll(".bay")].reduce((a, e) => {
    const r = e.getBoundingClientRect(); return a + r.width * r.height; }, 0);
  const colour = (sel, prop) => { const e = document.querySelector(sel); return e ? getComputedStyle(e)[prop] : null; };
  return {H, tiles, over, area_share: area / (innerWidth * innerHeight),
          hscroll: document.documentElement.scrollWidth > innerWidth,
          colours: {
            pass_ink: colour("#bay-st-e2e-bay-1 .outcome-PASS", "color"),
            pass_bg: colour("#bay-st-e2e-bay-1 .slot:not(.abnormal)", "backgroundColor"),
            fail_bg: colour("#bay-st-e2e-bay-1 .outcome-FAIL", "backgroundColor"),
            idle_ink: colour("#bay-st-e2e-bay-1 .state", "color"),
            idle_border: colour("#bay-st-e2e-bay-1 .state", "borderTopColor"),
            running_ink: colour('#bay-st-e2e-bay-3 .state[data-state="running"]', "color"),
            running_bg: colour('#bay-st-e2e-bay-3 .state[data-state="running"]', "backgroundColor"),
            card_bg: colour("#bay-st-e2e-bay-1", "backgroundColor"),
            faulted_bg: colour('#bay-st-e2e-bay-2 .state[data-state="faulted"]', "backgroundColor"),
            fixture_bg: colour("#bay-st-e2e-bay-2 .fixture", "backgroundColor"),
            fixture_ok_ink: colour("#bay-st-e2e-bay-1 .fixture", "color"),
            alarm_bg: colour("#bay-st-e2e-bay-2 .alarm", "backgroundColor"),
            abort_bg: colour("#bay-st-e2e-bay-3 .hold-abort", "backgroundColor")}};
}"""


def chroma(css: str | None) -> int:
    """max - min of an rgb()/rgba() colour's channels: 0 for a grey, large for a colour."""
    assert css and css.startswith("rgb"), css
    r, g, b = (int(float(v)) for v in css[css.index("(") + 1 : css.index(")")].split(",")[:3])
    return max(r, g, b) - min(r, g, b)


def grey(css: str | None) -> bool:
    return chroma(css) <= 8 or css == "rgba(0, 0, 0, 0)"


@pytest.fixture(scope="module")
def tv_line():
    with tempfile.TemporaryDirectory(prefix="ntars-tv-") as tmp, \
            RealLine(Path(tmp), units=8, defects={"3": "gyro-bias"}, more_bays=MORE_BAYS, speed=4.0) as stack:
        yield stack


def tess(line) -> httpx.Client:
    c = httpx.Client(base_url=line.base, timeout=10)
    r = c.post("/api/v1/session", json={"username": "tess", "password": password_of("tess")})
    r.raise_for_status()
    c.headers["X-CSRF-Token"] = r.json()["csrf_token"]
    return c


def hub_bay(line, name: str) -> dict:
    st = next(s for s in line.app.state.hub.snapshot()["stations"] if s["station"] == "st-e2e")
    return next(b for b in st["bays"] if b["bay"] == name)


def check_rule(m: dict, size: tuple[int, int]) -> None:
    scale = m["H"] / 1080
    assert m["tiles"], size
    for t in m["tiles"]:
        assert t["state_px"] >= STATE_PX * scale, (size, t)
        assert t["state_cap"] >= STATE_CAP_PX * scale - 0.5, (size, t)
        assert t["serial_px"] >= SERIAL_PX * scale, (size, t)
        assert t["state_inside"], (size, t)
    assert m["over"] == [], (size, m["over"])
    assert not m["hscroll"], size
    assert m["area_share"] >= 0.6, (size, m["area_share"])  # the cards fill the screen


def test_line_screen_reads_at_three_metres_on_every_tv(browser, tv_line, tmp_path):
    line = tv_line
    line.wait(lambda: hub_bay(line, "bay-2")["state"] == "faulted", 30, "bay-2 to fault for its fixture check")
    assert hub_bay(line, "bay-2")["fixture_check"] and not hub_bay(line, "bay-1")["fixture_check"]
    pages = {}
    for w, h in SCREENS:
        _ctx, page = login(browser, line.base, "quinn", "/", viewport={"width": w, "height": h})
        pages[(w, h)] = page
    line.run_plate_via_api(PLATE, timeout=150)
    with contextlib.closing(tess(line)) as c:
        r = c.post("/api/v1/stations/st-e2e/bays/bay-3/commands", json={"type": "start", "serials": ABORTED})
        assert r.status_code == 202, r.text
        line.wait(lambda: hub_bay(line, "bay-3")["step"] is not None, 60, "bay-3 to run")
        # at speed 4 the plate runs at least 22 s of wall time (a slow host only makes it longer): time enough to
        # measure the three pages and take the docs' picture, then abort it
        measured = {}
        for size, page in pages.items():
            wait_js(page, "document.querySelector('#bay-st-e2e-bay-3[data-state=running] .progress') && "
                          "document.querySelector('#bay-st-e2e-bay-1 .outcome-FAIL')", timeout=10_000)
            measured[size] = page.evaluate(MEASURE)
        pages[(1920, 1080)].screenshot(path=str(shots_dir(tmp_path) / "line.png"))
        r = c.post("/api/v1/stations/st-e2e/bays/bay-3/commands", json={"type": "abort", "reason": "wrong plate"})
        assert r.status_code == 202, r.text
    for w, h in SCREENS[::2]:  # rendered too, for whoever looks (not in docs)
        pages[(w, h)].screenshot(path=str(tmp_path / f"line-{w}x{h}.png"))
    for size, m in measured.items():
        check_rule(m, size)
        outcomes = {(t["bay"], t["slot"]): t["outcome"] for t in m["tiles"]}
        assert outcomes[("bay-st-e2e-bay-1", "3")] == "FAIL", outcomes
        col = m["colours"]
        # normal: grey (idle, running, pass, the card)
        for key in ("pass_ink", "pass_bg", "fixture_ok_ink", "idle_ink", "idle_border", "running_ink", "running_bg",
                    "card_bg"):
            assert grey(col[key]), (size, key, col[key])
        # a person is needed: colour (a FAIL, the bay's fault and alarm, the fixture check due)
        for key in ("fail_bg", "faulted_bg", "fixture_bg", "alarm_bg"):
            assert chroma(col[key]) >= 100, (size, key, col[key])
    print({f"{w}x{h}": {"H": m["H"], "state_px": min(t["state_px"] for t in m["tiles"]),
                        "state_cap": round(min(t["state_cap"] for t in m["tiles"]), 1),
                        "serial_px": min(t["serial_px"] for t in m["tiles"]), "cards": round(m["area_share"], 2)}
           for (w, h), m in measured.items()})

    # the aborted plate waits for a person to unload it: in colour, on the card and on top of the screen
    line.wait(lambda: hub_bay(line, "bay-3")["state"] == "idle" and hub_bay(line, "bay-3")["holding"], 60,
              "bay-3 to hold its aborted plate")
    for size, page in pages.items():
        wait_js(page, "document.querySelector('#bay-st-e2e-bay-3 [data-hold=abort]')", timeout=10_000)
        m = page.evaluate(MEASURE)
        check_rule(m, size)
        assert chroma(m["colours"]["abort_bg"]) >= 100, (size, m["colours"]["abort_bg"])
        top = page.locator("#attention").inner_text()
        assert "bay bay-3: aborted" in top and "bay bay-2: The fixture's regular check is due" in top, top

    # the figures count units: today's, the last hour's and each bay's agree with the records
    summary = line.app.state.hub.summary(line.store, ttl_s=0)
    units = len(PLATE) + len(ABORTED)
    assert (summary["units"], summary["units_per_hour"]) == (units, units), summary
    per_bay = {b["bay"]: b for b in summary["bays"]}
    assert per_bay["bay-1"]["units"] == len(PLATE) and per_bay["bay-3"]["units"] == len(ABORTED)
    assert per_bay["bay-1"]["first_pass"] == len(PLATE) - 1 and per_bay["bay-3"]["first_pass"] == 0
    page = pages[(1920, 1080)]
    assert page.locator("#bay-st-e2e-bay-1 .fixture").inner_text() == "Fixture sim-11"  # its fixture, in grey
    assert page.locator("#bay-st-e2e-bay-2 .fixture").get_attribute("data-fixture") == "FIXTURE_CHECK_DUE"
    page.reload()
    wait_js(page, f"document.getElementById('units').textContent === '{units}'", timeout=10_000)
    assert page.locator("#uph").inner_text() == str(units)
    assert page.locator('#bay-st-e2e-bay-1 [data-fig="uph"] .fig-value').inner_text() == str(len(PLATE))
    assert page.locator('#bay-st-e2e-bay-1 [data-fig="fpy"] .fig-value').inner_text() == "88 % (7/8)"
    cycle = page.locator("#bay-st-e2e-bay-1 .last-cycle")
    assert float(cycle.get_attribute("data-cycle")) > 0 and float(cycle.get_attribute("data-expected")) > 0
    for p in pages.values():
        assert p.errors == []
        p.context.close()


WORDS = ["PASS", "FAIL", "ERROR", "ABORTED", "INTERRUPTED", "PASS", None, "PASS"]


@pytest.fixture
def four_bays(web_store):
    from tests.web.live import live_dashboard
    from tests.web.test_line_api import ScriptedStation, station_token

    with live_dashboard(web_store) as (base, app):
        st = ScriptedStation(base, station_token(app), bays=("bay-1", "bay-2", "bay-3", "bay-4"))
        for b in st.bays:
            st.set_bay(b, state="running", step={"index": 2, "count": 69, "label": "calibrate gyro-bias +z"},
                       elapsed_s=20.0, expected_s=87.0, progress=0.2, operator="olga", recipe="nt-ars-standard",
                       slots=[{"slot": i + 1, "serial": f"NTV{b[-1]}{i + 1:05d}", "outcome": o,
                               **({"failure_code": "gyro.bias.x", "plain": "Gyroscope offset too large: 41.3 °/s, "
                                   "limit ±15 °/s", "action": "retest once; if it fails again, scrap the unit"}
                                  if o not in (None, "PASS") else {})} for i, o in enumerate(WORDS)])
        st.report()
        yield base
        st.close()
        app.state.hub.close()


def test_four_bays_of_eight_keep_every_word_inside_its_tile(browser, four_bays):
    """The layout the wall screen meets on a larger line (a scripted station: the tiles' words, not the engine):
    four bays of 8 with every outcome word. Every word but INTERRUPTED keeps the rule's size; INTERRUPTED
    shrinks to its tile (docs/dashboard.md) and stays inside it."""
    for w, h in SCREENS:
        _ctx, page = login(browser, four_bays, "quinn", "/", viewport={"width": w, "height": h})
        wait_js(page, "document.querySelectorAll('.slot').length === 32", timeout=10_000)
        m = page.evaluate(MEASURE)
        scale = m["H"] / 1080
        for t in m["tiles"]:
            assert t["state_inside"] and t["serial_px"] >= SERIAL_PX * scale, ((w, h), t)
            if t["outcome"] != "INTERRUPTED":
                assert t["state_px"] >= STATE_PX * scale, ((w, h), t)
        assert m["over"] == [] and not m["hscroll"], ((w, h), m["over"])
        print((w, h), "INTERRUPTED", min(t["state_px"] for t in m["tiles"] if t["outcome"] == "INTERRUPTED"),
              "vertical scroll", page.evaluate("document.documentElement.scrollHeight > innerHeight"))
        assert page.errors == []
        page.context.close()
