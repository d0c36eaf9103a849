"""Retest policy and dispositions: the status is the latest attempt unless a disposition says otherwise."""

from __future__ import annotations

import json

import pytest
import sqlalchemy as sa

from db.policy import Policy, RetestLimitError
from db.queries import runs_by_serial
from db.schema import audit_events
from db.store import RecordStore
from tests.db.helpers import make_record


@pytest.fixture
def strict(db_url):
    s = RecordStore(db_url, policy=Policy(default_max_attempts=3, max_attempts={"cal-quick": 1}))
    s.create_user("qe", "quality", "hash", actor="admin")
    s.create_user("op", "operator", "hash", actor="admin")
    yield s
    s.close()


def test_untested_unit_can_be_tested(strict):
    st = strict.check_can_test("NTA000001", "cal-basic")
    assert st.status == "UNTESTED" and st.can_test


def test_limit_per_recipe_then_retest_authorisation(strict):
    strict.write_run(make_record("NTA000001", "FAIL", 0, recipe="cal-quick"))
    with pytest.raises(RetestLimitError, match="1 of 1 allowed attempts used"):
        strict.check_can_test("NTA000001", "cal-quick")
    assert strict.check_can_test("NTA000001", "cal-basic").can_test  # the other recipe allows 3
    run_id = runs_by_serial_id(strict, "NTA000001", 1)
    strict.add_disposition(run_id, "retest", "qe", "fixture FX-0007 was misaligned, see NCR-12")
    st = strict.check_can_test("NTA000001", "cal-quick")
    assert (st.allowed_attempts, st.counted_attempts) == (2, 1)


def test_station_faults_do_not_use_up_attempts_but_stay_visible(strict):
    for i, outcome in enumerate(["ERROR", "INTERRUPTED", "FAIL", "FAIL"]):
        strict.write_run(make_record("NTA000002", outcome, i))
    st = strict.unit_status("NTA000002")
    assert (st.attempts, st.counted_attempts, st.status, st.can_test) == (4, 2, "FAIL", True)


def test_override_changes_status_and_is_audited_with_before_and_after(strict):
    strict.write_run(make_record("NTA000003", "FAIL", 0))
    run_id = runs_by_serial_id(strict, "NTA000003", 1)
    d = strict.add_disposition(
        run_id, "override", "qe", "limit was wrong in recipe 1.2 (ECO-7)", new_outcome="PASS"
    )
    assert strict.unit_status("NTA000003").status == "PASS"
    with strict.engine.connect() as conn:
        rec = runs_by_serial(conn, "NTA000003")[0]
        ev = conn.execute(
            sa.select(audit_events).where(audit_events.c.action == "disposition.override")
        ).one()
    assert rec["outcome"] == "FAIL" and rec["effective_outcome"] == "PASS"  # the run itself is unchanged
    assert rec["dispositions"][0]["justification"].startswith("limit was wrong")
    assert (ev.actor, ev.target_table, ev.target_id) == ("qe", "runs", str(run_id))
    assert json.loads(ev.before) == {"outcome": "FAIL"}
    assert json.loads(ev.after)["disposition_id"] == str(d.disposition_id)
    assert strict.verify().ok


def test_later_attempt_supersedes_override_of_earlier_one(strict):
    strict.write_run(make_record("NTA000004", "FAIL", 0))
    strict.add_disposition(
        runs_by_serial_id(strict, "NTA000004", 1), "override", "qe", "ok", new_outcome="PASS"
    )
    strict.write_run(make_record("NTA000004", "FAIL", 5))
    assert strict.unit_status("NTA000004").status == "FAIL"


def test_scrap_is_final(strict):
    strict.write_run(make_record("NTA000005", "PASS", 0))
    strict.add_disposition(runs_by_serial_id(strict, "NTA000005", 1), "scrap", "qe", "housing cracked")
    st = strict.unit_status("NTA000005")
    assert st.status == "SCRAPPED" and not st.can_test
    with pytest.raises(RetestLimitError, match="SCRAPPED"):
        strict.check_can_test("NTA000005", "cal-basic")


def test_correction_records_what_was_wrong(strict):
    strict.write_run(make_record("NTA000006", "PASS", 0))
    rid = runs_by_serial_id(strict, "NTA000006", 1)
    strict.add_disposition(rid, "correction", "qe", "badge mix-up", details={"operator": "op.john"})
    with strict.engine.connect() as conn:
        rec = runs_by_serial(conn, "NTA000006")[0]
    assert rec["operator"] == "op.jane" and rec["dispositions"][0]["details"] == {"operator": "op.john"}


def test_dispositions_need_quality_role_and_justification(strict):
    strict.write_run(make_record("NTA000007", "FAIL", 0))
    rid = runs_by_serial_id(strict, "NTA000007", 1)
    with pytest.raises(PermissionError, match="role 'operator'"):
        strict.add_disposition(rid, "scrap", "op", "no")
    with pytest.raises(PermissionError, match="not an active user"):
        strict.add_disposition(rid, "scrap", "nobody", "no")
    with pytest.raises(ValueError, match="justification"):
        strict.add_disposition(rid, "scrap", "qe", "  ")
    with pytest.raises(ValueError, match="new_outcome"):
        strict.add_disposition(rid, "override", "qe", "why")
    strict.disable_user("qe", actor="admin")
    with pytest.raises(PermissionError):
        strict.add_disposition(rid, "scrap", "qe", "left the company")


def runs_by_serial_id(store, serial, attempt):
    with store.engine.connect() as conn:
        return next(r["run_id"] for r in runs_by_serial(conn, serial) if r["attempt"] == attempt)
