"""Store-and-forward: central store unreachable during a batch of 50; all arrive exactly once, in order."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import sqlalchemy as sa
from sqlalchemy.engine import make_url

from db.forward import ForwardingStore
from db.schema import forward_state, runs
from db.store import RecordStore
from tests.db.helpers import make_record
from tests.db.tcp_proxy import TcpProxy


@pytest.fixture
def central(empty_db_url, tmp_path):
    db_url = empty_db_url
    """(url the station uses, bring_up(), take_down() or None): PostgreSQL behind a proxy; SQLite on a 'mount'
    directory that does not exist until it is brought up (a lost network share)."""
    u = make_url(db_url)
    if u.get_backend_name() == "sqlite":
        yield db_url, lambda: Path(u.database).parent.mkdir(parents=True, exist_ok=True), None
        return
    RecordStore(db_url).close()  # central schema exists, as on a real line
    proxy = TcpProxy((u.host, u.port or 5432))
    try:
        yield (
            u.set(host="127.0.0.1", port=proxy.port).render_as_string(hide_password=False),
            proxy.up,
            proxy.down,
        )
    finally:
        proxy.close()


def _wait(cond, timeout=20.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return False


def test_central_down_during_a_batch_of_50(central, empty_db_url, tmp_path):
    db_url = empty_db_url
    central_url, bring_up, take_down = central
    fwd = ForwardingStore(
        f"sqlite:///{tmp_path / 'station' / 'records.sqlite'}",
        central_url,
        retry_interval=0.05,
        max_backoff=0.2,
        central_kwargs={"connect_args": {"connect_timeout": 2}} if take_down else {},
    )
    sent = []
    try:
        if take_down:  # PostgreSQL: up for the first 10, then the network goes away mid-batch
            bring_up()
            sent += [fwd.write_run(make_record(f"NTF{i:06d}", "PASS", i)).run_id for i in range(10)]
            assert fwd.flush(20)
            take_down()
        t0 = time.monotonic()
        sent += [fwd.write_run(make_record(f"NTF{i:06d}", "PASS", i)).run_id for i in range(len(sent), 40)]
        assert time.monotonic() - t0 < 10  # calibration never waits for the network
        assert _wait(lambda: fwd.last_error is not None)
        st = fwd.status()
        assert st["pending_count"] == 40 - (10 if take_down else 0) and st["oldest_pending_since"] is not None
        bring_up()
        sent += [fwd.write_run(make_record(f"NTF{i:06d}", "FAIL", i)).run_id for i in range(40, 50)]
        assert fwd.flush(30), fwd.status()
        assert fwd.pending_count == 0 and fwd.oldest_pending_since is None and fwd.last_error is None
        # A forwarder that lost its progress (crash before advancing the mark) re-sends: still exactly once.
        with fwd.local.engine.begin() as conn:
            conn.execute(forward_state.update().values(forwarded_seq=0))
        assert fwd.flush(30)
    finally:
        fwd.close()
    c = RecordStore(db_url)
    try:
        with c.engine.connect() as conn:
            order = list(conn.execute(sa.select(runs.c.run_id).order_by(runs.c.seq)).scalars())
        assert order == sent  # every run, once, in the station's order
        assert c.verify().ok
    finally:
        c.close()
