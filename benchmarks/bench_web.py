"""Dashboard benchmark: HTTP API latency and the status page's load time with N runs in PostgreSQL.

    .venv/bin/python -m benchmarks.bench_web --runs 1000000 [--reuse bench_web_1m]

1. Loads N synthetic runs into a PostgreSQL database with bench_records' loader (COPY, hash chain computed during
   the load), spread over --days days that end now, so the dashboard's default windows (today, the last 7 days)
   hold real work: 8 stations, ~6 % first-attempt failures with retests, 12 measurements and 4 parameters (unit's
   and host's estimate of two) per run. With --reuse DB the load is skipped when DB already holds N runs.
2. Starts the real dashboard (uvicorn on 127.0.0.1, a real socket) on it, with a user per role, and two stations
   of two 8-slot bays reporting their status every 0.5 s from a thread (as a station service does).
3. Times each endpoint with httpx over the socket (after a warm-up), sequentially, and the status page in headless
   Chromium: wall time from page.goto('/') (logged in) until the first bay card is rendered.
4. Prints a table and writes benchmarks/results/bench_web.json.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import threading
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

import sqlalchemy as sa

from benchmarks import bench_records as br
from db.schema import runs

PG = "postgresql://postgres@127.0.0.1:5432/"
RESULTS = Path(__file__).resolve().parent / "results" / "bench_web.json"
LINE_STATIONS = ["ST-01", "ST-02"]
LINE_BAYS = ["BAY-A", "BAY-B"]


class WebGenerator(br.Generator):
    """bench_records' production, moved so that it ends at `end` (the dashboard's windows are relative to now),
    with each run's parameters as the unit's and the host's estimate of the same quantity."""

    def __init__(self, *args, end: datetime, days: int, **kw) -> None:
        super().__init__(*args, days=days, **kw)
        self.shift = end - (br.T0 + timedelta(days=days))

    def run(self, i: int):
        run, meas, _pars, unit = super().run(i)
        for k in ("started_at", "ended_at", "stored_at"):
            run[k] += self.shift
        if unit is not None:
            unit["first_seen"] += self.shift
        pars = []
        for k in range(self.n_par):
            name, source = br.P_NAMES[(k // 2) % len(br.P_NAMES)], ("unit", "host")[k % 2]
            v = meas[k // 2 % max(1, self.n_meas)]["value"] if self.n_meas else 0.0
            if source == "host":
                v += self.rng.gauss(0.0, 1e-4)
            pars.append(dict(run_id=run["run_id"], idx=k, name=name, source=source, value=v,
                             sigma=1e-4 if source == "host" else None, unit="g"))
        return run, meas, pars, unit


def _admin_engine():
    return sa.create_engine(PG.replace("postgresql://", "postgresql+psycopg://") + "postgres",
                            isolation_level="AUTOCOMMIT")


def _exists(name: str) -> bool:
    eng = _admin_engine()
    try:
        with eng.connect() as c:
            return c.execute(sa.text("SELECT 1 FROM pg_database WHERE datname = :n"), {"n": name}).scalar() == 1
    finally:
        eng.dispose()


def _create(name: str) -> None:
    eng = _admin_engine()
    try:
        with eng.connect() as c:
            c.execute(sa.text(f'CREATE DATABASE "{name}"'))
    finally:
        eng.dispose()


def vacuum(url: str) -> None:
    """VACUUM (ANALYZE) the record tables, as autovacuum would have done on a database in service: a bulk load
    leaves the visibility map empty, so the planner would cost no index-only scan as one (this server runs with
    autovacuum off)."""
    eng = sa.create_engine(url.replace("postgresql://", "postgresql+psycopg://"), isolation_level="AUTOCOMMIT")
    try:
        with eng.connect() as c:
            c.execute(sa.text("VACUUM (ANALYZE) units, runs, measurements, parameters"))
    finally:
        eng.dispose()


def prepare(dbname: str, n_runs: int, days: int, reuse: bool, seed: int) -> dict:
    """The database with N runs: loaded now, or (reuse) found loaded. Returns what was done."""
    from db.store import RecordStore

    url = PG + dbname
    if _exists(dbname):
        store = RecordStore(url)
        try:
            with store.engine.connect() as conn:
                have = conn.execute(sa.select(sa.func.count()).select_from(runs)).scalar()
                newest = conn.execute(sa.select(sa.func.max(runs.c.started_at))).scalar()
        finally:
            store.close()
        if reuse and have >= n_runs:
            vacuum(url)
            return {"loaded": False, "runs": have, "newest_run": newest.isoformat() if newest else None}
        if have:
            raise SystemExit(f"{dbname} holds {have} runs, not {n_runs}: drop it or pass --reuse with the right --runs")
    else:
        _create(dbname)
    store = RecordStore(url)
    try:
        end = datetime.now(UTC).replace(microsecond=0)
        gen = WebGenerator(n_runs, 12, 4, end=end, days=days, seed=seed)
        out = br.load(store, gen, chunk=20_000, fk_checks=False)
        t = time.perf_counter()
        vacuum(url)
        out["vacuum_seconds"] = round(time.perf_counter() - t, 1)
        out.update(br.disk(store))
    finally:
        store.close()
    return {"loaded": True, "runs": n_runs, "newest_run": end.isoformat(), **out}



# -- the dashboard and its stations -------------------------------------------------------------------------

def _station_body(name: str, tick: int) -> dict:
    bays = []
    for j, bay in enumerate(LINE_BAYS):
        k = (tick + 37 * j) % 240  # a 120 s cycle reported every 0.5 s
        bays.append({"bay": bay, "state": "running", "run_uid": f"{name}-{bay}-{tick // 240}",
                     "recipe": "cal-basic", "operator": "olga", "plate_size": 8, "accepts_batch": False,
                     "step": {"index": k * 6 // 240, "count": 6, "label": f"face {k * 6 // 240 + 1} of 6"},
                     "progress": k / 240, "elapsed_s": k / 2, "expected_s": 120.0, "changed_at": time.time(),
                     "slots": [{"slot": s + 1, "serial": f"NTA9{j}{s:07d}",
                                "outcome": ("PASS" if s else "FAIL") if k > 200 else None} for s in range(8)]})
    return {"station": name, "version": "bench-1", "time": time.time(), "heartbeat_s": 0.5, "bays": bays}


class Stations:
    """Two stations of two bays reporting every `period` s from one thread, with a technician's token."""

    def __init__(self, base: str, token: str, period: float = 0.5) -> None:
        import httpx

        self.client = httpx.Client(base_url=base, headers={"Authorization": f"Bearer {token}"}, timeout=10)
        self.period, self.tick, self.errors, self.reports = period, 0, 0, 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="bench-stations", daemon=True)

    def report_once(self) -> None:
        for name in LINE_STATIONS:
            r = self.client.post(f"/api/v1/stations/{name}/report", json=_station_body(name, self.tick))
            self.reports += 1
            if r.status_code != 200:
                self.errors += 1
        self.tick += 1

    def _loop(self) -> None:
        while not self._stop.wait(self.period):
            try:
                self.report_once()
            except Exception:  # a slow answer must not end the heartbeat
                self.errors += 1

    def start(self) -> None:
        self.report_once()
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.client.close()


def seed_web_data(store) -> dict:
    """Users (one per role), a few dispositions on recent failures and some batches, once per database."""
    from db.batches import BatchQueue
    from db.schema import batches, dispositions
    from tests.web.live import seed_users

    seed_users(store)
    with store.engine.connect() as conn:
        n_disp = conn.execute(sa.select(sa.func.count()).select_from(dispositions)).scalar()
        n_batch = conn.execute(sa.select(sa.func.count()).select_from(batches)).scalar()
        fails = conn.execute(sa.select(runs.c.run_id).where(runs.c.outcome == "FAIL")
                             .order_by(runs.c.started_at.desc()).limit(30)).scalars().all()
    if not n_disp:
        for i, run_id in enumerate(fails):
            kind = ("retest", "override", "scrap")[i % 3]
            store.add_disposition(run_id, kind, "quinn", f"bench: {kind} after review",
                                  "PASS" if kind == "override" else None)
    if not n_batch:
        q = BatchQueue(store)
        for b in range(20):
            q.submit([f"NTB{b:03d}{s:05d}" for s in range(16)], "tess", f"bench batch {b}")
    return {"dispositions": n_disp or len(fails), "batches": n_batch or 20}


def pick_targets(store) -> dict:
    """A unit with history (a retest) from the middle of the history, and serial prefixes to search."""
    with store.engine.connect() as conn:
        top = conn.execute(sa.select(sa.func.max(runs.c.serial))).scalar()
        mid = f"NTA{int(top[3:]) // 2:08d}"
        serial = conn.execute(sa.select(runs.c.serial).where(runs.c.serial >= mid, runs.c.attempt == 2)
                              .order_by(runs.c.serial).limit(1)).scalar()
        run_id = conn.execute(sa.select(runs.c.run_id).where(runs.c.serial == serial)
                              .order_by(runs.c.attempt.desc()).limit(1)).scalar()
    return {"serial": serial, "run_id": str(run_id), "recent_prefix": top[:8], "old_prefix": serial[:8],
            "newest_serial": top}


def endpoints(t: dict) -> list[tuple[str, str]]:
    return [
        ("line", "/api/v1/line"),
        ("runs?serial=recent prefix", f"/api/v1/runs?serial={t['recent_prefix']}"),
        ("runs?serial=old prefix", f"/api/v1/runs?serial={t['old_prefix']}"),
        ("units/{serial}", f"/api/v1/units/{t['serial']}"),
        ("runs/{id}", f"/api/v1/runs/{t['run_id']}"),
        ("analytics/yield", "/api/v1/analytics/yield"),
        ("analytics/pareto", "/api/v1/analytics/pareto"),
        ("analytics/names", "/api/v1/analytics/names"),
        ("analytics/control-chart", "/api/v1/analytics/control-chart?name=accel.bias.x"),
        ("analytics/histogram", "/api/v1/analytics/histogram?name=accel.bias.x"),
        ("analytics/cpk", "/api/v1/analytics/cpk"),
        ("batches", "/api/v1/batches"),
        ("healthz", "/healthz"),
    ]


def pct(values: list[float], q: float) -> float:
    """Nearest-rank percentile."""
    s = sorted(values)
    return s[max(0, min(len(s) - 1, math.ceil(q * len(s)) - 1))]


def summarize(ms: list[float]) -> dict:
    return {"n": len(ms), "p50": round(pct(ms, 0.5), 1), "p95": round(pct(ms, 0.95), 1),
            "p99": round(pct(ms, 0.99), 1), "max": round(max(ms), 1), "mean": round(statistics.fmean(ms), 1)}


def time_api(base: str, user: str, eps: list[tuple[str, str]], n: int, warmup: int, budget_s: float = 60.0,
             min_n: int = 10) -> dict:
    """n sequential GETs per endpoint, or fewer (at least min_n) when they take more than budget_s in all."""
    import httpx

    from tests.web.live import password_of

    out = {}
    with httpx.Client(base_url=base, timeout=60) as c:
        c.post("/api/v1/session", json={"username": user, "password": password_of(user)}).raise_for_status()
        for name, url in eps:
            for _ in range(warmup):
                c.get(url).raise_for_status()
            ms, size, t_end = [], 0, time.perf_counter() + budget_s
            while len(ms) < n and (len(ms) < min_n or time.perf_counter() < t_end):
                t = time.perf_counter()
                r = c.get(url)
                ms.append((time.perf_counter() - t) * 1000)
                r.raise_for_status()
                size = len(r.content)
            out[name] = {"url": url, "bytes": size, **summarize(ms)}
            print(f"  {name:28s} p50 {out[name]['p50']:8.1f}  p95 {out[name]['p95']:8.1f} ms", flush=True)
    return out


def time_summary(app, store, n: int) -> dict:
    """The line's figures without the hub's 2 s cache (what one request in 2 s pays), in process."""
    hub = app.state.hub
    ms = []
    for _ in range(n):
        t = time.perf_counter()
        hub.summary(store, ttl_s=0)
        ms.append((time.perf_counter() - t) * 1000)
    return summarize(ms)


CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                 "--no-first-run"]
LAST_BAY = f"#bay-{LINE_STATIONS[-1]}-{LINE_BAYS[-1]}"


def time_page(base: str, user: str, loads: int) -> dict:
    """The status page: navigation start of '/' to the last bay card rendered, by the page's own clock
    (performance.now(), whose origin is the navigation start), plus wall time around goto + wait."""
    from playwright.sync_api import sync_playwright

    from tests.web.live import password_of

    nav, wall, dcl = [], [], []
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path="/usr/bin/chromium", headless=True, args=CHROMIUM_ARGS)
        try:
            ctx = b.new_context(base_url=base, viewport={"width": 1600, "height": 1000})
            r = ctx.request.post("/api/v1/session", data={"username": user, "password": password_of(user)})
            assert r.ok, r.text()
            for i in range(loads + 3):  # 3 warm-up loads (first launch, caches)
                page = ctx.new_page()
                t = time.perf_counter()
                page.goto("/", wait_until="commit")
                got = page.wait_for_function(
                    f"() => document.querySelector('{LAST_BAY}') && performance.now()", polling="raf", timeout=30_000)
                w = (time.perf_counter() - t) * 1000
                shown = got.json_value()
                d = page.evaluate("performance.getEntriesByType('navigation')[0].domContentLoadedEventEnd")
                if i >= 3:
                    nav.append(shown)
                    wall.append(w)
                    dcl.append(d)
                page.close()
        finally:
            b.close()
    return {"navigation_start_to_bays_ms": summarize(nav), "wall_goto_to_bays_ms": summarize(wall),
            "dom_content_loaded_ms": summarize(dcl), "selector": LAST_BAY}


def measure(url: str, args) -> dict:
    from db.store import RecordStore
    from tests.web.live import FAST_PASSWORDS, serve
    from web.app import create_app
    from web.config import WebConfig

    store = RecordStore(url)
    try:
        seeded = seed_web_data(store)
        targets = pick_targets(store)
        token = store.create_api_token("tess", "bench_web stations", actor="bench")
        app = create_app(WebConfig(db_url=url, offline_after_s=3.0), store, passwords=FAST_PASSWORDS)
        with serve(app) as base:
            st = Stations(base, token)
            st.start()
            try:
                print(f"dashboard on {base}; targets {targets}", flush=True)
                api = time_api(base, "quinn", endpoints(targets), args.requests, args.warmup, args.budget_s)
                summary = time_summary(app, store, 20)
                page = time_page(base, "quinn", args.page_loads)
            finally:
                st.stop()
                app.state.hub.close()
        return {"seeded": seeded, "targets": targets, "requests_per_endpoint": args.requests,
                "api_ms": api, "line_summary_uncached_ms": summary, "status_page": page,
                "station_reports": {"sent": st.reports, "errors": st.errors}}
    finally:
        store.close()


def print_table(out: dict) -> None:
    print(f"\n{out['database']['runs']:,} runs in PostgreSQL ({out['database']['name']}); "
          f"{out['requests_per_endpoint']} sequential requests each, ms")
    print(f"{'endpoint':30s} {'p50':>8s} {'p95':>8s} {'p99':>8s} {'max':>8s} {'bytes':>9s}")
    for name, r in out["api_ms"].items():
        print(f"{name:30s} {r['p50']:8.1f} {r['p95']:8.1f} {r['p99']:8.1f} {r['max']:8.1f} {r['bytes']:9d}")
    s = out["line_summary_uncached_ms"]
    print(f"{'(line summary, uncached)':30s} {s['p50']:8.1f} {s['p95']:8.1f} {s['p99']:8.1f} {s['max']:8.1f}")
    pg = out["status_page"]
    for k in ("navigation_start_to_bays_ms", "wall_goto_to_bays_ms"):
        r = pg[k]
        print(f"{'status page ' + k[:-3]:30s} {r['p50']:8.1f} {r['p95']:8.1f} {r['p99']:8.1f} {r['max']:8.1f}")

def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1_000_000)
    ap.add_argument("--reuse", metavar="DBNAME", help="use this database; load it only if it lacks the runs")
    ap.add_argument("--days", type=int, default=365, help="days of history, ending now")
    ap.add_argument("--requests", type=int, default=200, help="timed requests per endpoint")
    ap.add_argument("--warmup", type=int, default=10, help="untimed requests per endpoint first")
    ap.add_argument("--budget-s", type=float, default=60.0,
                    help="stop an endpoint after this long (but after at least 10 requests)")
    ap.add_argument("--page-loads", type=int, default=30)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--load-only", action="store_true", help="load (or find) the database and stop")
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--label", default=None, help="a name for this measurement in the JSON (e.g. before/after)")
    args = ap.parse_args(argv)
    dbname = args.reuse or f"bench_web_{args.runs}"
    t = time.perf_counter()
    db_info = prepare(dbname, args.runs, args.days, bool(args.reuse), args.seed)
    db_info["prepare_seconds"] = round(time.perf_counter() - t, 1)
    print(json.dumps(db_info, default=str), flush=True)
    if args.load_only:
        return db_info
    out = measure(PG + dbname, args)
    out = {"benchmark": "bench_web", "label": args.label, "at": datetime.now(UTC).isoformat(timespec="seconds"),
           "machine": {"python": platform.python_version(), "cpus": os.cpu_count()},
           "command": "python -m benchmarks.bench_web " + " ".join(argv if argv is not None else sys.argv[1:]),
           "database": {"name": dbname, **db_info}, **out}
    print_table(out)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2, default=str) + "\n")
    print(f"written to {args.out}")
    return out


if __name__ == "__main__":
    main(sys.argv[1:])
