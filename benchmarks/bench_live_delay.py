"""Live delay: from a step change in the engine to the line page in a browser.

The stack of tests/web/test_browser_e2e.py (SQLite store, the dashboard on a socket, a real station service
with one simulated bay reporting over HTTP), Debian's headless Chromium on the line page. In the page, a
MutationObserver notes `Date.now()` whenever a bay's step label changes, next to that bay's `changed_at` (the
station's time.time() when its status last changed) and the hub's `received_at` from the snapshot being drawn;
the station side also notes the exact time each step began. Same machine, same clock.

    .venv/bin/python -m benchmarks.bench_live_delay --speed 3 --plates 2

Steps shorter than the station's 20 ms report coalescing or the page's drawing are drawn together: only the
last label of a burst is seen, so N is below the plates' step count."""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from tests.web.live import password_of
from tests.web.test_browser_e2e import ARGS, CHROMIUM, RealLine

# installed before the page's scripts: keep the snapshot being drawn, note each step label as it changes
WATCH = """
(() => {
  window.__view = null; window.__seen = {}; window.__changes = [];
  const add = EventSource.prototype.addEventListener;
  EventSource.prototype.addEventListener = function (type, fn, opts) {
    if (type !== "snapshot") return add.call(this, type, fn, opts);
    return add.call(this, type, e => { window.__view = JSON.parse(e.data); fn(e); }, opts);
  };
  const note = () => {
    const view = window.__view;
    if (!view) return;
    for (const st of view.stations) for (const b of st.bays) {
      const node = document.querySelector(`[id="bay-${st.station}-${b.bay}"] .step`);
      const label = node ? node.textContent : "";
      const key = `${st.station}/${b.bay}`;
      if (window.__seen[key] === label) continue;
      window.__seen[key] = label;
      if (!b.step || !label.startsWith("Step ")) continue;
      const rec = {bay: key, label, index: b.step.index, run_uid: b.run_uid, dom_ms: Date.now(),
                   changed_at: b.changed_at, received_at: st.received_at};
      requestAnimationFrame(() => { rec.frame_ms = Date.now(); });
      window.__changes.push(rec);
    }
  };
  new MutationObserver(note).observe(document, {subtree: true, childList: true, characterData: true});
})();
"""


def step_clock() -> dict:
    """Wrap the bay's status hook to note when each step of each run began (wall clock, the station's side)."""
    from station.service import bay as bay_mod

    began: dict[tuple[str, int], float] = {}
    original = bay_mod.BayController._touch

    def touch(self) -> None:
        original(self)
        if self.step is not None and self.engine is not None:
            began.setdefault((self.engine.run_uid, self.step["index"]), self.changed_at)

    bay_mod.BayController._touch = touch
    return began


def pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    k = (len(xs) - 1) * q
    lo, hi = int(k), min(int(k) + 1, len(xs) - 1)
    return xs[lo] + (xs[hi] - xs[lo]) * (k - lo)


def summary(xs: list[float]) -> dict:
    if not xs:
        return {"n": 0}
    return {"n": len(xs), "median_ms": round(statistics.median(xs), 1), "p95_ms": round(pct(xs, 0.95), 1),
            "max_ms": round(max(xs), 1), "min_ms": round(min(xs), 1)}


def run(args) -> dict:
    from playwright.sync_api import sync_playwright

    began = step_clock()
    with tempfile.TemporaryDirectory(prefix="ntars-live-") as tmp, \
            RealLine(Path(tmp), speed=args.speed, units=args.units, defects={}) as line, sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)
        try:
            ctx = browser.new_context(base_url=line.base, viewport={"width": 1600, "height": 900})
            r = ctx.request.post("/api/v1/session", data={"username": "quinn", "password": password_of("quinn")})
            assert r.ok, r.text()
            page = ctx.new_page()
            page.add_init_script(WATCH)
            page.goto("/")
            page.locator(".bay").first.wait_for()
            stamp = int(time.time()) % 100_000
            t0 = time.monotonic()
            for n in range(args.plates):
                line.run_plate_via_api([f"NTL{stamp:05d}{n:02d}{i}" for i in range(1, args.units + 1)])
            wall = time.monotonic() - t0
            page.wait_for_timeout(300)  # the last frame callbacks
            changes = page.evaluate("window.__changes")
        finally:
            browser.close()
    to_dom = [c["dom_ms"] - 1000 * c["changed_at"] for c in changes]
    to_frame = [c["frame_ms"] - 1000 * c["changed_at"] for c in changes if "frame_ms" in c]
    to_hub = [1000 * (c["received_at"] - c["changed_at"]) for c in changes]
    exact = [c["dom_ms"] - 1000 * began[(c["run_uid"], c["index"])] for c in changes
             if (c["run_uid"], c["index"]) in began]
    steps = sum(1 for k in began if k[0])
    return {"speed": args.speed, "units": args.units, "plates": args.plates, "wall_s": round(wall, 1),
            "steps_begun": steps, "label_changes_seen": len(changes),
            "changed_at_to_dom": summary(to_dom), "changed_at_to_next_frame": summary(to_frame),
            "changed_at_to_hub_received": summary(to_hub), "step_began_to_dom": summary(exact)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speed", type=float, default=3.0, help="simulated time per wall second (1 to 5)")
    ap.add_argument("--plates", type=int, default=2)
    ap.add_argument("--units", type=int, default=4, choices=range(1, 9), metavar="1..8")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    args = ap.parse_args()
    if not Path(CHROMIUM).exists():
        raise SystemExit(f"needs Debian's chromium at {CHROMIUM}")
    out = run(args)
    text = json.dumps(out, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")


if __name__ == "__main__":  # the station's analysis worker is spawned: it imports this module again
    main()
