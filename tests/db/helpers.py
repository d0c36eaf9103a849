"""Building records for tests (and for the crash writer subprocess)."""

from __future__ import annotations

import hashlib
import uuid
from datetime import UTC, datetime, timedelta

from db.models import Measurement, Parameter, RunRecord

T0 = datetime(2025, 3, 3, 6, 0, tzinfo=UTC)
RECIPE_SHA = hashlib.sha256(b"recipe cal-basic 1.2").hexdigest()


def make_record(
    serial: str = "NTA000001",
    outcome: str = "PASS",
    minute: float = 0,
    *,
    station: str = "ST-01",
    recipe: str = "cal-basic",
    bias: float = 0.001,
    failure_code: str | None = None,
    **overrides,
) -> RunRecord:
    start = T0 + timedelta(minutes=minute)
    fail = outcome != "PASS"
    fields = dict(
        run_id=uuid.uuid4(),
        serial=serial,
        station=station,
        bay="BAY-A",
        slot=2,
        operator="op.jane",
        recipe_name=recipe,
        recipe_version="1.2",
        recipe_sha256=RECIPE_SHA,
        software_version="0.1.0",
        fixture_id="FX-0007",
        started_at=start,
        ended_at=start + timedelta(seconds=95),
        outcome=outcome,
        failure_code=(failure_code or "ACCEL_BIAS") if fail else None,
        failure_message="accel.bias.x out of limits" if fail else None,
        mcap_path=f"var/runs/{serial}.mcap",
        mcap_sha256=hashlib.sha256(serial.encode()).hexdigest(),
        mcap_size=123456,
        measurements=[
            Measurement(
                name="accel.bias.x",
                value=bias,
                unit="g",
                low=-0.01,
                high=0.01,
                outcome="FAIL" if fail else "PASS",
            ),
            Measurement(name="gyro.noise", value=0.02, unit="dps", low=None, high=0.05, outcome="PASS"),
            Measurement(name="temp.final", value=None, unit="degC", outcome="SKIP"),
        ],
        parameters=[
            Parameter(name="accel.bias.x", source="host", value=bias, sigma=1e-4, unit="g"),
            Parameter(name="accel.bias.x", source="unit", value=bias * 0.9, unit="g"),
            Parameter(name="accel.G.0.1", source="host", value=-0.0, sigma=None),
        ],
    )
    fields.update(overrides)
    return RunRecord(**fields)
