"""The benchmark script works end to end on a small load (1,000,000-run figures: docs/records.md)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from db.store import RecordStore
from tests.db.helpers import make_record

BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_records.py"


def _bench():
    spec = importlib.util.spec_from_file_location("bench_records", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_benchmark_loads_a_verifiable_chain_and_times_the_queries(db_url, capsys):
    out = _bench().main(["--runs", "2000", "--db", db_url, "--days", "7", "--lookups", "50", "--verify"])
    assert out["verify_ok"] and out["runs"] == 2000
    assert out["lookup_by_serial_ms"]["n"] == 50 and out["one_day_yield"]["units"] > 0
    assert out["one_week_pareto"]
    assert '"rows_per_second"' in capsys.readouterr().out
    with RecordStore(db_url) as s:  # the loaded runs chain on: the store appends after them
        assert s.write_run(make_record("NTB000001")).seq == 2001
        assert s.verify().ok
