"""Records store benchmark: bulk-load N synthetic runs (hash chain computed during the load), then time the
queries quality engineers use.

    python benchmarks/bench_records.py --runs 1000000 --db postgresql://postgres@127.0.0.1:5432/records_bench

The database is migrated on open; PostgreSQL is loaded with COPY (psycopg), SQLite with multi-row inserts. The
rows are hashed with the store's own canonical form (db.chain), so `station records verify` accepts them.
Prints one JSON document with the figures (load time, rows/s, disk, lookup p50/p99, yield, Pareto).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import multiprocessing as mp
import random
import statistics
import sys
import time
import uuid
from datetime import UTC, datetime, timedelta
from pathlib import Path

import sqlalchemy as sa

from db import bulk
from db.append import chain_tail
from db.queries import RunFilter, failure_pareto, runs_by_serial, yields
from db.schema import units
from db.store import RecordStore

T0 = datetime(2024, 1, 1, tzinfo=UTC)
STATIONS = [f"ST-{i:02d}" for i in range(1, 9)]
CODES = ["ACCEL_BIAS", "GYRO_NOISE", "MAG_HARD_IRON", "TEMP_DRIFT", "ALIGN", "COMMS_TIMEOUT"]
CODE_WEIGHTS = [40, 25, 15, 10, 6, 4]
M_NAMES = [
    "accel.bias.x",
    "accel.bias.y",
    "accel.bias.z",
    "accel.scale",
    "gyro.bias.x",
    "gyro.bias.y",
    "gyro.bias.z",
    "gyro.noise",
    "mag.hard_iron",
    "temp.drift",
    "align.yaw",
    "align.pitch",
]
P_NAMES = ["accel.bias.x", "accel.bias.y", "accel.bias.z", "gyro.bias.x"]
RECIPE_SHA = hashlib.sha256(b"cal-basic 2.1").hexdigest()


class Generator:
    """A year of production on 8 stations: ~6% first-attempt failures, most retested later the same day."""

    def __init__(self, n_runs: int, n_meas: int, n_par: int, days: int, seed: int) -> None:
        self.rng = random.Random(seed)
        self.n_runs, self.n_meas, self.n_par = n_runs, n_meas, n_par
        self.step = timedelta(days=days) / n_runs
        self.next_serial = 1
        self.retest: list[tuple[str, int]] = []

    def run(self, i: int) -> tuple[dict, list[dict], list[dict], dict | None]:
        rng = self.rng
        if self.retest and rng.random() < 0.5:
            serial, attempt = self.retest.pop(0)
            new_unit = False
        else:
            serial, attempt, new_unit = f"NTA{self.next_serial:08d}", 1, True
            self.next_serial += 1
        fail = rng.random() < (0.06 if attempt == 1 else 0.3)
        if fail and attempt < 3 and rng.random() < 0.85:
            self.retest.append((serial, attempt + 1))
        start = T0 + self.step * i + timedelta(microseconds=rng.randrange(1_000_000))
        run_id = uuid.UUID(int=rng.getrandbits(128), version=4)
        code = rng.choices(CODES, CODE_WEIGHTS)[0] if fail else None
        # fmt: off
        run = dict(run_id=run_id, serial=serial, product="NT-ARS", attempt=attempt, station=STATIONS[i % 8],
                   bay="BAY-A", slot=i % 4, operator=f"op{i % 23:02d}", recipe_name="cal-basic",
                   recipe_version="2.1", recipe_sha256=RECIPE_SHA, software_version="0.1.0",
                   fixture_id=f"FX-{i % 8:04d}", started_at=start, ended_at=start + timedelta(seconds=95),
                   outcome="FAIL" if fail else "PASS", failure_code=code,
                   failure_message=f"{code} out of limits" if fail else None,
                   mcap_path=f"runs/{serial}-{attempt}.mcap",
                   mcap_sha256=hashlib.sha256(run_id.bytes).hexdigest(),
                   mcap_size=rng.randrange(20_000_000, 60_000_000), stored_at=start + timedelta(seconds=96),
                   fixture_model_version=None)
        meas = [dict(run_id=run_id, idx=k, name=M_NAMES[k % len(M_NAMES)], unit="g", low=-0.01, high=0.01,
                     value=0.02 if fail and k == 0 else rng.gauss(0.0, 0.002),
                     outcome="FAIL" if fail and k == 0 else "PASS")
                for k in range(self.n_meas)]
        pars = [dict(run_id=run_id, idx=k, name=P_NAMES[k % len(P_NAMES)], source="host", sigma=1e-4,
                     unit="g", value=meas[k % self.n_meas]["value"] if self.n_meas else 0.0)
                for k in range(self.n_par)]
        # fmt: on
        unit = {"serial": serial, "product": "NT-ARS", "first_seen": start} if new_unit else None
        return run, meas, pars, unit

    def items(self):
        return (self.run(i) for i in range(self.n_runs))


def _produce(q, gen: Generator, first_seq: int, prev: str, chunk: int) -> None:
    """In a second process: generate, hash and format chunks, so that the loader only streams them to COPY.
    A failure is sent as its message: the loader must not wait for chunks that will never come."""
    try:
        for c in bulk.chain_chunks(gen.items(), first_seq, prev, chunk):
            q.put((sum(map(len, c)), bulk.copy_blobs(c)))
    except Exception as exc:
        q.put(f"{type(exc).__name__}: {exc}")
        return
    q.put(None)


def _load_pg(store: RecordStore, gen: Generator, seq: int, prev: str, chunk: int, fk_checks: bool) -> int:
    ctx = mp.get_context("fork")
    q = ctx.Queue(maxsize=4)
    proc = ctx.Process(target=_produce, args=(q, gen, seq + 1, prev, chunk), daemon=True)
    proc.start()
    n_rows = 0
    raw = store.engine.raw_connection()
    try:
        if not fk_checks:
            # Replica mode skips the per-row foreign-key triggers (superuser only); bulk.orphans() checks the
            # same references in one pass after the load, and its time counts as load time.
            with raw.cursor() as cur:
                cur.execute("SET session_replication_role = replica")
        while (item := q.get()) is not None:
            if isinstance(item, str):
                raise RuntimeError(f"the benchmark's generator failed: {item}")
            bulk.copy_into(raw, item[1])
            n_rows += item[0]
    finally:
        raw.close()
        proc.join(timeout=10)
    with store.engine.connect() as conn:  # the generator's state lived in the producer process
        top = conn.execute(sa.select(sa.func.max(units.c.serial))).scalar()
    gen.next_serial = int(top[3:]) + 1 if top else 1
    return n_rows


def load(store: RecordStore, gen: Generator, chunk: int, fk_checks: bool = True) -> dict:
    with store.engine.connect() as conn:
        seq, prev = chain_tail(conn)
    t0 = time.perf_counter()
    if store.dialect == "postgresql":
        n_rows = _load_pg(store, gen, seq, prev, chunk, fk_checks)
        with store.engine.begin() as conn:  # committed: a rolled-back ANALYZE leaves the planner blind
            bad = {} if fk_checks else {k: v for k, v in bulk.orphans(conn).items() if v}
            conn.execute(sa.text("ANALYZE"))
        if bad:
            raise RuntimeError(f"rows referring to nothing after the load: {bad}")
    else:
        n_rows = 0
        for c in bulk.chain_chunks(gen.items(), seq + 1, prev, chunk):
            with store.write_engine.begin() as conn:
                bulk.insert_chunk(conn, c)
            n_rows += sum(map(len, c))
    dt = time.perf_counter() - t0
    return {"load_seconds": round(dt, 1), "rows": n_rows, "rows_per_second": round(n_rows / dt)}


def disk(store: RecordStore) -> dict:
    with store.engine.connect() as conn:
        if store.dialect == "postgresql":
            total = conn.execute(sa.text("SELECT pg_database_size(current_database())")).scalar()
            q = (
                "SELECT relname, pg_total_relation_size(oid) FROM pg_class "
                "WHERE relnamespace = 'public'::regnamespace AND relname IN :t"
            )
            tables = dict(
                conn.execute(
                    sa.text(q).bindparams(sa.bindparam("t", expanding=True)),
                    {"t": ["runs", "measurements", "parameters", "units"]},
                ).all()
            )
            return {
                "database_mb": round(total / 2**20),
                **{f"{k}_mb": round(v / 2**20) for k, v in tables.items()},
            }
    path = Path(store.url.database)
    size = sum(f.stat().st_size for f in path.parent.glob(path.name + "*"))
    return {"database_mb": round(size / 2**20, 1)}


def _timed(fn, repeat: int) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best * 1000, out


def queries(store: RecordStore, gen: Generator, lookups: int, days: int, seed: int) -> dict:
    rng = random.Random(seed)
    serials = [f"NTA{rng.randrange(1, gen.next_serial):08d}" for _ in range(lookups)]
    lat = []
    with store.engine.connect() as conn:
        for s in serials:
            t = time.perf_counter()
            recs = runs_by_serial(conn, s)
            lat.append((time.perf_counter() - t) * 1000)
            assert recs, s
        lat.sort()
        mid = T0 + timedelta(days=days // 2)
        day_ms, day_y = _timed(lambda: yields(conn, RunFilter(since=mid, until=mid + timedelta(days=1))), 3)
        week = RunFilter(since=mid, until=mid + timedelta(days=7))
        week_ms, pareto = _timed(lambda: failure_pareto(conn, week), 3)
    return {
        "lookup_by_serial_ms": {
            "n": len(lat),
            "p50": round(statistics.median(lat), 2),
            "p99": round(lat[int(0.99 * (len(lat) - 1))], 2),
            "max": round(lat[-1], 2),
        },
        "one_day_yield_ms": round(day_ms, 1),
        "one_day_yield": day_y,
        "one_week_pareto_ms": round(week_ms, 1),
        "one_week_pareto": pareto[:3],
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1_000_000)
    ap.add_argument("--db", required=True, help="database URL (an empty database; it is migrated on open)")
    ap.add_argument("--measurements", type=int, default=12, help="measurements per run")
    ap.add_argument("--parameters", type=int, default=4, help="parameters per run")
    ap.add_argument("--days", type=int, default=365, help="the runs are spread over this many days")
    ap.add_argument("--chunk", type=int, default=20_000, help="runs per load transaction")
    ap.add_argument("--lookups", type=int, default=1000)
    ap.add_argument("--verify", action="store_true", help="also time a full `records verify`")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument(
        "--no-fk-checks",
        action="store_true",
        help="PostgreSQL: skip per-row FK checks during COPY, verify the references after the load",
    )
    ap.add_argument("--lookup-seed", type=int, default=None, help="serials to look up (default: random)")
    ap.add_argument(
        "--queries-only", action="store_true", help="do not load; time the queries on --db as it is"
    )
    args = ap.parse_args(argv)
    store = RecordStore(args.db)
    try:
        gen = Generator(args.runs, args.measurements, args.parameters, args.days, args.seed)
        out = {
            "engine": store.dialect,
            "runs": args.runs,
            "measurements_per_run": args.measurements,
            "parameters_per_run": args.parameters,
        }
        if args.queries_only:  # time the queries on a database loaded before
            with store.engine.connect() as conn:
                top = conn.execute(sa.select(sa.func.max(units.c.serial))).scalar()
            gen.next_serial = int(top[3:]) + 1
        else:
            out.update(
                fk_checks_during_load=not args.no_fk_checks,
                **load(store, gen, args.chunk, not args.no_fk_checks),
            )
        out.update(disk(store))
        out.update(queries(store, gen, args.lookups, args.days, args.lookup_seed))
        if args.verify:
            t = time.perf_counter()
            res = store.verify()
            out.update(verify_seconds=round(time.perf_counter() - t, 1), verify_ok=res.ok)
    finally:
        store.close()
    print(json.dumps(out, indent=2, default=str))
    return out


if __name__ == "__main__":
    main(sys.argv[1:])
