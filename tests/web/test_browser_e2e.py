"""End to end in headless Chromium with a REAL station: the SQLite store, the dashboard on a socket, and a
station service driving one simulated bay (Modbus TCP and ptys, the engine, the analysis worker) in its own
thread and event loop, reporting to the dashboard over HTTP with a technician's API token, exactly as a remote
station would. The operator scans, starts, watches and reads PASS/FAIL; the unit is then found in the records,
its MCAP downloaded, an operator refused a disposition and quality appends one. Screenshots go to
docs/screenshots/ when NTARS_SCREENSHOTS=1 (else to a temporary directory, so the pages are still rendered).

`RealLine` is also the stack of benchmarks/bench_live_delay.py."""

from __future__ import annotations

import asyncio
import contextlib
import faulthandler
import multiprocessing
import tempfile
import threading
import time
from pathlib import Path

import httpx
import pytest
import sqlalchemy as sa

from db.schema import dispositions, runs
from tests.service.helpers import fast_recipe, wait_until
from tests.web.browser import SCREENSHOTS, post_disposition_from_page, screenshots_wanted, wait_js
from tests.web.live import FAST_PASSWORDS, password_of, seed_users, serve, station_token

pytestmark = [pytest.mark.browser, pytest.mark.timeout(180)]
UNITS = 4
SPEED = 8.0
SERIALS = [f"NTE0000{i:02d}" for i in range(1, UNITS + 1)]
# slot 4 has a gyro-bias defect, so the plate shows both verdicts and a reason in plain words
DEFECTS = {str(UNITS): "gyro-bias"}


class RealLine:
    """Store + dashboard (uvicorn thread) + station service (own thread, own asyncio loop), one process.

    Sharing the RecordStore is what `station demo` does; the station still reaches the dashboard only over
    HTTP. `close` stops the station first (it closes the store), then the streams, the server and the
    analysis worker process, whatever state the test left them in."""

    def __init__(self, root: Path, speed: float = SPEED, units: int = UNITS, defects: dict | None = None,
                 heartbeat_s: float = 1.0, more_bays: list[dict] | None = None) -> None:
        self.root, self.speed, self.units = root, speed, units
        self.more_bays = list(more_bays or [])  # BayConfig fields of bays after bay-1 (the line screen's tests)
        self.defects = dict(DEFECTS if defects is None else defects)
        self.heartbeat_s = heartbeat_s
        self.store = self.app = self.base = self.service = None
        self.plate: list[str] | None = None  # serials of a plate that has finished, for the records tests
        self.plate_operator: str | None = None
        self._stack = contextlib.ExitStack()
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None

    def __enter__(self) -> RealLine:
        try:
            self._open()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _open(self) -> None:
        from db.policy import Policy
        from db.store import RecordStore
        from station.recipes.compiler import compile_recipe
        from station.service.config import (
            BayConfig,
            DashboardSection,
            QueueSection,
            SimBayConfig,
            StationConfig,
            StationSection,
        )
        from web.app import create_app
        from web.config import WebConfig

        data = self.root / "station"
        data.mkdir(parents=True, exist_ok=True)
        recipe = fast_recipe(self.root)
        plan, _ = compile_recipe(recipe)
        self.store = RecordStore(f"sqlite:///{self.root / 'records.sqlite'}",
                                 policy=Policy(max_attempts={plan.recipe_name: plan.max_attempts}))
        self._stack.callback(self.store.close)
        seed_users(self.store)
        self.app = create_app(WebConfig(db_url="(given)", recordings_roots=[data]), self.store,
                              passwords=FAST_PASSWORDS)
        self.base = self._stack.enter_context(serve(self.app))
        self._stack.callback(self.app.state.hub.close)  # ends the pages' streams, or uvicorn waits for them
        token = station_token(self.store, "st-e2e")
        self.cfg = StationConfig(
            station=StationSection(name="st-e2e", data_dir=data, recipe=recipe, speed=self.speed,
                                   shutdown_grace_s=0),
            dashboard=DashboardSection(url=self.base, token=token, heartbeat_s=self.heartbeat_s),
            queue=QueueSection(),
            bay=[BayConfig(name="bay-1", plate_size=self.units,
                           sim=SimBayConfig(units=self.units, seed=11, defects=self.defects)),
                 *(BayConfig(**b) for b in self.more_bays)])
        self._stack.callback(_end_analysis_worker)
        self._stack.callback(self._stop_station)  # runs first: the station closes the shared store
        self._thread = threading.Thread(target=lambda: asyncio.run(self._station_main()), name="e2e-station",
                                        daemon=True)
        self._thread.start()
        if not self._ready.wait(60):
            raise RuntimeError("the station service did not start within 60 s")
        if self._error is not None:
            raise RuntimeError(f"the station service did not start: {self._error!r}") from self._error
        self.wait(lambda: self.line_bay() is not None, 10, "the station's first report")

    async def _station_main(self) -> None:
        from station.cli.serve import start_sim_bay
        from station.service.service import StationService

        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        self.service = StationService(self.cfg, writer=self.store, sim_factory=start_sim_bay)
        try:
            await self.service.start()
        except BaseException as exc:
            self._error = exc
        self._ready.set()
        if self._error is None:
            await self._stop.wait()
        await self.service.shutdown(grace_s=0)  # aborts a cycle in hand, stops the simulator, closes its ptys

    def _stop_station(self) -> None:
        if self._thread is None:
            return
        if self._loop is not None and self._stop is not None:
            with contextlib.suppress(RuntimeError):  # the loop has already ended
                self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(90)
        if self._thread.is_alive():
            faulthandler.dump_traceback(all_threads=True)  # where it hangs, for whoever reads the log
            raise RuntimeError("the station thread did not stop within 90 s")

    def close(self) -> None:
        self._stack.close()

    # ---- looking at the line -----------------------------------------------------------------------------
    def line_bay(self) -> dict | None:
        snap = self.app.state.hub.snapshot()
        st = next((s for s in snap["stations"] if s["station"] == "st-e2e"), None)
        return st["bays"][0] if st and st["bays"] else None

    def engine_bay(self):
        return self.service.bays["bay-1"]

    @staticmethod
    def wait(cond, timeout: float, what: str, period: float = 0.1):
        return wait_until(cond, timeout, what, period)

    def run_plate_via_api(self, serials: list[str], timeout: float = 90) -> None:
        """A plate started through the API (as the line's automation would), waited for until stored."""
        with httpx.Client(base_url=self.base, timeout=10) as c:
            r = c.post("/api/v1/session", json={"username": "tess", "password": password_of("tess")})
            r.raise_for_status()
            c.headers["X-CSRF-Token"] = r.json()["csrf_token"]
            done = self.engine_bay().plates_done
            r = c.post("/api/v1/stations/st-e2e/bays/bay-1/commands", json={"type": "start", "serials": serials})
            assert r.status_code in (200, 201, 202), r.text
        self.wait(lambda: self.engine_bay().plates_done > done and self.engine_bay().state == "idle", timeout,
                  "the plate to finish")
        self.plate, self.plate_operator = serials, "tess"


def _end_analysis_worker() -> None:
    """The engine keeps one analysis process for the life of the process; a test stack must not leave it."""
    from station.engine.analysis_pool import shutdown_analysis_pool

    shutdown_analysis_pool()


# ---- fixtures ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def line():
    with tempfile.TemporaryDirectory(prefix="ntars-e2e-") as tmp, RealLine(Path(tmp)) as stack:
        yield stack
    # nothing of the stack may outlive the module: its threads and the analysis worker's process
    assert not [t.name for t in threading.enumerate() if t.name in ("uvicorn", "e2e-station")]
    deadline = time.monotonic() + 10
    while multiprocessing.active_children() and time.monotonic() < deadline:
        time.sleep(0.2)
    left = multiprocessing.active_children()
    assert left == [], [(c.name, c.pid, c.exitcode) for c in left]




@pytest.fixture(scope="module")
def shots():
    if screenshots_wanted():
        SCREENSHOTS.mkdir(parents=True, exist_ok=True)
        yield SCREENSHOTS
    else:
        with tempfile.TemporaryDirectory(prefix="ntars-shots-") as tmp:
            yield Path(tmp)


@pytest.fixture
def finished_plate(line):
    """The serials of a plate the station has calibrated and stored: the operator test's, or one started
    through the API when that test did not run (e.g. -k)."""
    if line.plate is None:  # other serials: the operator test may have stored some of SERIALS before failing
        line.run_plate_via_api([s.replace("NTE", "NTF") for s in SERIALS])
    return line.plate


def login(browser, base: str, username: str, next_path: str = "/", shot: Path | None = None, **ctx_kw):
    ctx = browser.new_context(base_url=base, accept_downloads=True,
                              viewport=ctx_kw.pop("viewport", {"width": 1400, "height": 1000}), **ctx_kw)
    page = ctx.new_page()
    page.set_default_timeout(15_000)
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.errors = errors
    page.goto(f"/login?next={next_path}")
    page.fill("#username", username)
    page.fill("#password", password_of(username))
    if shot is not None:  # the form, not the empty screen below it
        page.screenshot(path=str(shot), clip={"x": 0, "y": 0, "width": page.viewport_size["width"], "height": 480})
    page.click("#submit")
    page.wait_for_url(f"{base}{next_path}*")
    return ctx, page


# the step texts a page has shown, collected in the page itself so no change between two polls is missed
WATCH_STEPS = """(sel) => {
  window.__steps = [];
  const note = () => { const e = document.querySelector(sel); const t = e ? e.textContent : "";
                       if (t && t !== window.__steps[window.__steps.length - 1]) window.__steps.push(t); };
  new MutationObserver(note).observe(document.body, {subtree: true, childList: true, characterData: true});
  note();
}"""


# ---- the tests ---------------------------------------------------------------------------------------------
def test_operator_scans_starts_watches_and_reads_pass_fail(browser, line, shots):
    ctx, page = login(browser, line.base, "olga", "/operator", shot=shots / "login.png",
                      viewport={"width": 1920, "height": 1080})  # a line PC's screen (docs/dashboard.md)
    # the page fills the name in once its /me call returns: wait for it, as an operator's eye would
    wait_js(page, "document.getElementById('operator-name').textContent.includes('olga')", 10_000)
    page.locator(f"#serial-{UNITS}").wait_for()
    assert page.locator("input.serial").count() == UNITS  # the plate size the station reported
    assert page.evaluate("document.activeElement.id") == "serial-1"
    # a keyboard-wedge scanner: each code ends with Enter, which moves on and never starts the run
    for i, s in enumerate(SERIALS, start=1):
        page.keyboard.type(s.lower() + "\n")
        assert page.evaluate("document.activeElement.id") == (f"serial-{i + 1}" if i < UNITS else "start")
    page.wait_for_timeout(700)
    assert line.app.state.hub.commands == {} and line.engine_bay().state == "idle"
    assert page.locator(f"#serial-{UNITS}").input_value() == SERIALS[-1]

    line_ctx, line_page = login(browser, line.base, "olga", "/", viewport={"width": 1600, "height": 900})
    line_page.evaluate(WATCH_STEPS, "#bay-st-e2e-bay-1 .step")
    page.evaluate(WATCH_STEPS, "#step")
    page.click("#start")
    page.locator("#bay-state [data-state=running]").wait_for(timeout=20_000)
    assert line.engine_bay().operator == "olga"  # the operator's name came from the login
    # live progress: the step label changes again and again, and the bar moves
    wait_js(page, "window.__steps.filter(t => t.startsWith('Step ')).length >= 3", timeout=30_000)
    pct1 = int(page.locator("#pct").inner_text().split()[0])
    wait_js(page, f"parseInt(document.getElementById('pct').textContent) > {pct1}", timeout=30_000)
    page.locator("#result-1 >> text=testing").wait_for()
    # the big screen follows the same run
    wait_js(line_page, "parseInt(document.querySelector('#bay-st-e2e-bay-1 .pct').textContent) >= 25",
                                timeout=30_000)
    assert line_page.locator("#bay-st-e2e-bay-1").get_attribute("data-state") == "running"
    # (docs' line.png, of several bays at 1920x1080, comes from test_browser_line_tv.py)
    page.screenshot(path=str(shots / "operator-running.png"), full_page=True)

    # the verdicts: a big PASS or FAIL per slot, the reason in plain words for a FAIL
    # (a slot's verdict shows as soon as it is judged; the plate ends when the bay is idle again)
    page.locator("#bay-state [data-state=idle]").wait_for(timeout=60_000)
    for i in range(1, UNITS + 1):
        page.locator(f"#result-{i} [data-outcome]").wait_for(timeout=5_000)
    # the big screen says how long the plate took against the recipe's prediction: the fixture's clock is the
    # simulated world's, so the cycle is the plan's whatever the host's load
    last = line_page.locator("#bay-st-e2e-bay-1 .last-cycle")
    last.wait_for(timeout=10_000)
    cycle, expected = float(last.get_attribute("data-cycle")), float(last.get_attribute("data-expected"))
    assert abs(cycle - expected) <= 0.03 * expected, (cycle, expected)
    assert "Last cycle" in last.inner_text()
    steps = page.evaluate("window.__steps.filter(t => t.startsWith('Step '))")
    assert len(set(steps)) >= 5, steps
    outcomes = {i: page.locator(f"#result-{i} .outcome").get_attribute("data-outcome") for i in range(1, UNITS + 1)}
    assert set(outcomes.values()) <= {"PASS", "FAIL"}, outcomes
    assert outcomes[UNITS] == "FAIL" and "PASS" in outcomes.values(), outcomes
    for i, o in outcomes.items():
        box = page.locator(f"#result-{i}")
        assert "big" in box.get_attribute("class") and SERIALS[i - 1] in box.inner_text()
        if o == "FAIL":
            # the station's plain words (station/recipes/words.py), not its raw "x = v is outside [lo, hi]"
            reason = box.locator(".reason").inner_text()
            assert reason and " is outside [" not in reason, reason
            assert box.locator(".action").inner_text().startswith("\u2192 "), box.inner_text()
        else:
            assert box.locator(".reason").count() == 0
    # the dashboard's verdicts are the store's
    with line.store.engine.connect() as conn:
        stored = dict(conn.execute(sa.select(runs.c.serial, runs.c.outcome)).all())
    assert stored == {SERIALS[i - 1]: o for i, o in outcomes.items()}
    assert page.locator("#serial-1").input_value() == ""  # ready for the next plate
    page.wait_for_timeout(200)
    page.screenshot(path=str(shots / "operator.png"), full_page=True)
    assert page.errors == [] and line_page.errors == []
    line.plate, line.plate_operator = list(SERIALS), "olga"
    line_ctx.close()
    ctx.close()


def test_operator_finds_the_unit_downloads_its_mcap_and_is_refused_a_disposition(browser, line, finished_plate,
                                                                                   tmp_path):
    serial = finished_plate[-1]
    ctx, page = login(browser, line.base, "olga", "/records")
    page.fill("#serial", serial)
    page.press("#serial", "Enter")  # a scanned serial opens the unit
    page.wait_for_url(f"{line.base}/units/{serial}")
    attempt = page.locator("details.attempt[data-attempt='1']")
    attempt.wait_for()
    assert page.locator("details.attempt").count() == 1
    assert attempt.get_attribute("open") is not None
    assert "FAIL" in attempt.locator("summary").inner_text()
    assert f"st-e2e / bay-1 / slot {UNITS}, {line.plate_operator}" in attempt.locator("summary").inner_text()
    attempt.locator("table.measurements tr.failing").first.wait_for()
    with page.expect_download() as dl:
        attempt.locator("a.download").click()
    saved = tmp_path / "unit.mcap"
    dl.value.save_as(saved)
    body = saved.read_bytes()
    assert body[:5] == b"\x89MCAP" and len(body) > 10_000
    # an operator may read, never dispose: no form, and the server refuses the request the form would send
    assert page.locator("form.disposition").count() == 0
    run_id = attempt.get_attribute("id").removeprefix("run-")
    status = post_disposition_from_page(page, run_id)
    assert status == 403
    assert page.evaluate("csrfToken()") != ""  # the 403 is the role's, not a missing CSRF token
    with line.store.engine.connect() as conn:
        assert conn.execute(dispositions.select()).all() == []
    assert page.errors == []
    ctx.close()


def test_quality_appends_a_disposition_and_sees_it_in_the_history(browser, line, finished_plate, shots):
    serial = finished_plate[-1]
    ctx, page = login(browser, line.base, "quinn", f"/units/{serial}")
    attempt = page.locator("details.attempt[data-attempt='1']")
    attempt.locator(".plots svg.chart").first.wait_for(timeout=20_000)
    form = attempt.locator("form.disposition")
    form.locator("select[name=kind]").select_option("retest")
    form.locator("textarea[name=justification]").fill("gyro bias out of range on slot 4: retest after reseating")
    form.locator("button[type=submit]").click()
    wait_js(page, "document.querySelector(\"details.attempt[data-attempt='1'] table.dispositions\")")
    table = page.locator("details.attempt[data-attempt='1'] table.dispositions").inner_text()
    assert "retest after reseating" in table and "quinn" in table and "retest" in table
    assert "1 disposition" in page.locator("#status").inner_text()
    assert page.errors == []
    ctx.close()


def test_admin_page_lists_the_users(browser, line, shots):
    ctx, page = login(browser, line.base, "ada", "/admin")
    wait_js(page, "document.querySelectorAll('#users tbody tr').length >= 4")
    text = page.locator("#users").inner_text()
    for name in ("olga", "tess", "quinn", "ada"):
        assert name in text
    service = page.locator("#users tr[data-user='svc.st1'] .service-account").inner_text()
    assert "service account" in service and "st1" in service  # a station's account does not pass for a person
    page.screenshot(path=str(shots / "admin.png"), full_page=True)

    # Disable and Enable from the page, as an admin would after a leave of absence
    with httpx.Client(base_url=line.base, timeout=10) as c:
        r = c.post("/api/v1/session", json={"username": "ada", "password": password_of("ada")})
        c.headers["X-CSRF-Token"] = r.json()["csrf_token"]
        c.post("/api/v1/users", json={"username": "dora", "role": "operator",
                                      "password": "dora-secret-1"}).raise_for_status()
    page.reload()
    page.on("dialog", lambda d: d.accept())
    row = "#users tr[data-user='dora']"
    wait_js(page, f"document.querySelector(\"{row}\")")
    page.locator(row).get_by_role("button", name="Disable").click()
    wait_js(page, f"document.querySelector(\"{row}.disabled\")")
    dead = httpx.post(f"{line.base}/api/v1/session", json={"username": "dora", "password": "dora-secret-1"})
    assert dead.status_code == 401
    page.locator(row).get_by_role("button", name="Enable").click()
    wait_js(page, f"document.querySelector(\"{row}:not(.disabled)\")")
    assert "is enabled" in page.locator("#notice").inner_text()
    back = httpx.post(f"{line.base}/api/v1/session", json={"username": "dora", "password": "dora-secret-1"})
    assert back.status_code == 200
    assert page.errors == []
    ctx.close()
