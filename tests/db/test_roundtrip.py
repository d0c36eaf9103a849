"""Property: whatever valid record the station hands in reads back identical and verifies (both engines)."""

from __future__ import annotations

import uuid
from datetime import UTC, datetime, timedelta

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from db.models import Measurement, Parameter, RunRecord
from db.queries import load_record
from tests.db.helpers import RECIPE_SHA

# PostgreSQL text cannot hold NUL; surrogates are not UTF-8.
chars = st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00")
text = st.text(chars, max_size=30)
short = st.text(chars, max_size=8)
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
opt = st.none() | finite
measurement = st.builds(
    Measurement,
    name=text.filter(bool),
    value=opt,
    unit=short,
    low=opt,
    high=opt,
    outcome=st.sampled_from(["PASS", "FAIL", "SKIP"]),
)
parameter = st.builds(
    Parameter,
    name=text.filter(bool),
    source=st.sampled_from(["unit", "host"]),
    value=finite,
    sigma=opt,
    unit=short,
)
when = st.datetimes(min_value=datetime(2000, 1, 1), max_value=datetime(2100, 1, 1), timezones=st.just(UTC))


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    started=when,
    operator=text.filter(bool),
    message=st.none() | st.text(chars, max_size=200),
    ms=st.lists(measurement, max_size=6),
    ps=st.lists(parameter, max_size=6),
    slot=st.integers(-(2**31), 2**31 - 1),
)
def test_any_record_round_trips_and_verifies(store, started, operator, message, ms, ps, slot):
    rec = RunRecord(
        run_id=uuid.uuid4(),
        serial=f"NTH{uuid.uuid4().hex[:10].upper()}",
        station="ST-01",
        bay="",
        slot=slot,
        operator=operator,
        recipe_name="r",
        recipe_version="",
        recipe_sha256=RECIPE_SHA,
        software_version="",
        fixture_id="",
        started_at=started,
        ended_at=started + timedelta(seconds=1),
        outcome="ERROR",
        failure_message=message,
        measurements=ms,
        parameters=ps,
    )
    stored = store.write_run(rec)
    with store.engine.connect() as conn:
        back = load_record(conn, rec.run_id)
    assert back == rec.model_copy(update={"attempt": stored.attempt})  # (-0.0 == 0.0, as for the hash)
    assert store.verify().ok
