"""`station fixture characterise|check` (station/cli/fixture.py, station/fixture_run.py) against an in-process
simulated bay with a realistic fixture: the model found against the simulator's truth, a check that passes on
the same fixture and fails once the base has drifted 0.05°."""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from db.store import RecordStore
from fixtures.bay import BaySettings, default_serial
from fixtures.fixture import FixtureModel, build_fixture
from fixtures.kinematics import random_mount
from fixtures.reference import RESIDUAL_MAX_DEG
from fixtures.unit.model import unit_rng
from station.calib.fixture import FixtureModel as StationModel
from station.calib.fixture_fit import in_gauge
from station.cli import main as station_main
from station.fixture_session import Session

SEED, FIXTURE_SEED = 1, 47  # a fixture seed tests/fixtures does not use


def main(argv: list[str]) -> int:
    return station_main(["fixture", *argv])


def _sim(tmp_path, *extra: str, records: bool = False) -> list[str]:
    store = ["--db", f"sqlite:///{tmp_path / 'records.sqlite'}"] if records else ["--no-records"]
    return ["--sim", "2", "--seed", str(SEED), "--fixture-seed", str(FIXTURE_SEED), "--speed", "20",
            *store, "--data-dir", str(tmp_path), "--json", *extra]


def _truth_in_gauge() -> dict:
    fx = FixtureModel.draw(FIXTURE_SEED)
    truth = fx.truth()
    truth["outer_offset_deg"] -= fx.outer.backlash_deg / 2  # every pose approached from below: the load trails
    truth["inner_offset_deg"] -= fx.inner.backlash_deg / 2
    truth["mounts_deg"] = {k: v for k, v in truth["mounts_deg"].items() if k in ("0", "1")}
    refs = {default_serial(SEED, k): np.degrees(random_mount(unit_rng(SEED, default_serial(SEED, k), "reference"),
                                                            RESIDUAL_MAX_DEG).as_rotvec()) for k in range(2)}
    model, _ = in_gauge(StationModel.from_dict(truth), refs)
    return {"level_y": model.level_y_deg, "outer_offset": model.outer_offset_deg,
            "inner_offset": model.inner_offset_deg, "nonorth": model.nonorth_deg,
            **{f"mount.{s}.{a}": v[k] for s, v in model.mounts_deg.items() for k, a in enumerate("xy")},
            "mount.0.z": model.mounts_deg[0][2]}


@pytest.fixture(scope="module")
def characterised(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fixture")
    out = tmp / "model.json"
    assert main(["characterise", *_sim(tmp, "--out", str(out), records=True)]) == 0
    return tmp, out


def test_characterise_finds_the_simulated_fixture(characterised):
    tmp, out = characterised
    doc = json.loads(out.read_text())
    params = doc["parameters"]
    assert StationModel.from_dict(doc).outer_offset_deg == params["outer_offset"]["value"]
    for name, want in _truth_in_gauge().items():
        est = params[name]
        assert abs(est["value"] - want) < min(0.01, 3 * est["sigma"] + 0.002), (name, est, want)
    # the second reference unit's yaw in its case cannot be told from its slot's: said, not guessed
    assert {"level_x", "mount.1.z"} <= set(doc["unobservable"])
    recording = json.loads(next((tmp / "fixture").glob("*_characterise.json")).read_text())
    assert len(recording["captures"]) == 2 * 2 * 10 and recording["model"]["parameters"] == params


def test_the_model_is_a_record_with_its_recording(characterised):
    tmp, out = characterised
    doc = json.loads(out.read_text())
    with RecordStore(f"sqlite:///{tmp / 'records.sqlite'}") as store:
        row = store.latest_fixture_model(f"sim-{FIXTURE_SEED}")  # the simulated fixture names itself
    assert row["version"] == doc["version"] == 1 and row["made_by"]
    assert row["model"]["parameters"] == doc["parameters"]
    assert hashlib.sha256(Path(row["recording_path"]).read_bytes()).hexdigest() == row["recording_sha256"]


def test_check_passes_on_the_same_fixture_and_is_recorded(characterised, capsys):
    tmp, _ = characterised
    capsys.readouterr()
    assert main(["check", *_sim(tmp, records=True)]) == 0  # against the store's latest model
    res = json.loads(capsys.readouterr().out)
    assert res["passed"] and res["rms_deg"] < res["criterion"]["limit_deg"] and len(res["captures"]) == 2 * 6
    with RecordStore(f"sqlite:///{tmp / 'records.sqlite'}") as store:
        (check,) = store.fixture_checks(f"sim-{FIXTURE_SEED}", 5)
    assert check["passed"] and check["model_version"] == 1 and check["residuals"]["rms_deg"] == res["rms_deg"]


def test_check_catches_a_drift_of_five_hundredths(characterised, capsys):
    tmp, out = characterised
    capsys.readouterr()
    # the base tilts 0.05° in its first half second of simulated time, then stays
    assert main(["check", *_sim(tmp, "--model", str(out), "--fixture-drift", "360",
                                "--fixture-drift-max", "0.05")]) == 1
    res = json.loads(capsys.readouterr().out)
    assert not res["passed"] and res["rms_deg"] > 0.04


def test_the_drift_is_bounded_and_starts_at_zero():
    fx = build_fixture(BaySettings(units=1, fixture_seed=3, fixture_drift_deg_per_hour=36.0,
                                   fixture_drift_max_deg=0.05))
    np.testing.assert_allclose(fx.drift_at([0.0, 1.0, 5.0, 100.0]), [0.0, 0.01, 0.05, 0.05])
    level = fx.level_at(np.array([0.0, 3.0]))
    base = FixtureModel.draw(3).level_rotation
    assert np.degrees((base.inv() * level[0]).magnitude()) < 1e-12
    assert np.degrees((base.inv() * level[1]).magnitude()) == pytest.approx(0.03, rel=1e-3)
    with pytest.raises(ValueError, match="limit"):
        BaySettings(fixture_drift_max_deg=0.0)


def test_usage_errors_are_one_line(tmp_path, capsys):
    assert main(["check", "--gimbal", "tcp://127.0.0.1:1", "--no-records"]) == 2
    assert main(["check", *_sim(tmp_path)]) == 2  # --no-records and no --model: nothing to check against
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "--unit" in err[0] and "--model" in err[1]


def test_characterise_measures_the_settle_of_the_ring_down(characterised):
    """The model's settle_s (measured from the reference units' gyros after a stop of each axis) covers the
    simulated fixture's ring: at least the time the true ring needs to be under the unit's vibration limit, at
    most the time to a fifth of it (what the model settles aim at) plus the measurement's block and margin."""
    from station.calib.ringdown import BLOCK_S, SETTLE_MARGIN_S, UNIT_VIBRATION_DPS, RingDown

    _, out = characterised
    settle = StationModel.from_dict(json.loads(out.read_text())).settle_s
    fx = FixtureModel.draw(FIXTURE_SEED)
    rings = [RingDown.from_compliance(a.ring_hz, a.ring_damping, a.ring_compliance) for a in (fx.outer, fx.inner)]
    needed = max(r.settle_s(360.0, UNIT_VIBRATION_DPS) for r in rings)
    aimed = max(r.settle_s(360.0) for r in rings)
    assert needed < settle <= aimed + BLOCK_S + SETTLE_MARGIN_S, (settle, needed, aimed)


def test_a_session_has_no_clock_or_gimbal_until_it_opens():
    s = Session(argparse.Namespace(speed=1.0), [0])
    for name in ("clock", "gimbal"):
        with pytest.raises(RuntimeError, match="not open"):
            getattr(s, name)
