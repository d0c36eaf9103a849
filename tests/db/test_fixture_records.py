"""Fixture models and checks: versioned, append-only, in the hash chain; runs name the model they used."""

from __future__ import annotations

import hashlib
import io
import json

import pytest
import sqlalchemy as sa

from db.export import export_csv, export_json
from db.queries import RunFilter
from db.schema import fixture_checks, fixture_models
from tests.db.helpers import make_record
from tests.db.test_tamper import drop_triggers, problem, raw

MODEL = {"level_x_deg": 0.12, "level_y_deg": -0.05, "outer_offset_deg": 0.03, "inner_offset_deg": -0.07,
         "nonorth_deg": 0.02, "mounts_deg": {"0": [0.1, -0.2, 0.3]},
         "sigma": {"level_x_deg": 0.001, "level_y_deg": 0.001}}
SHA = hashlib.sha256(b"characterisation.mcap").hexdigest()


def test_models_are_versioned_per_fixture_and_read_back_exactly(store):
    assert store.latest_fixture_model("FX-1") is None and store.fixture_models("FX-1") == []
    assert store.add_fixture_model("FX-1", MODEL, "tech.tom", "var/fx/char1.mcap", SHA) == 1
    assert store.add_fixture_model("FX-2", {"level_x_deg": 0.0}, "tech.ann") == 1
    second = {**MODEL, "level_x_deg": 0.13}
    assert store.add_fixture_model("FX-1", second, "tech.ann", "var/fx/char2.mcap", SHA) == 2
    latest = store.latest_fixture_model("FX-1")
    assert (latest["version"], latest["model"], latest["made_by"]) == (2, second, "tech.ann")
    assert latest["made_at"].tzinfo is not None and latest["recording_path"] == "var/fx/char2.mcap"
    hist = store.fixture_models("FX-1")
    assert [m["version"] for m in hist] == [1, 2] and hist[0]["model"] == MODEL
    assert hist[0]["recording_sha256"] == SHA
    assert store.fixture_model("FX-1", 1)["model"] == MODEL and store.fixture_model("FX-1", 3) is None
    res = store.verify()
    assert res.ok and res.fixture_models == 3


def test_checks_name_a_stored_model_and_come_newest_first(store):
    store.add_fixture_model("FX-1", MODEL, "tech.tom")
    with pytest.raises(KeyError, match="no fixture model FX-1 version 2"):
        store.add_fixture_check("FX-1", 2, True, {}, "tech.tom")
    a = store.add_fixture_check("FX-1", 1, True, {"level_x_deg": 0.002}, "tech.tom", "var/fx/check1.mcap")
    b = store.add_fixture_check("FX-1", 1, False, {"level_x_deg": 0.06}, "tech.tom")
    checks = store.fixture_checks("FX-1", limit=10)
    assert [c["check_id"] for c in checks] == [b, a]
    assert (checks[0]["passed"], checks[0]["residuals"]) == (False, {"level_x_deg": 0.06})
    assert checks[1]["recording_path"] == "var/fx/check1.mcap" and checks[1]["model_version"] == 1
    assert len(store.fixture_checks("FX-1", limit=1)) == 1 and store.fixture_checks("FX-9", 5) == []
    res = store.verify()
    assert res.ok and (res.fixture_models, res.fixture_checks) == (1, 2)


def test_bad_input_is_refused(store):
    with pytest.raises(ValueError, match="who made it"):
        store.add_fixture_model("FX-1", MODEL, "")
    with pytest.raises(ValueError, match="non-empty dict"):
        store.add_fixture_model("FX-1", {}, "tech.tom")
    with pytest.raises(ValueError, match="sha256"):
        store.add_fixture_model("FX-1", MODEL, "tech.tom", "x.mcap", "abc")
    with pytest.raises(ValueError):
        store.add_fixture_model("FX-1", {"level_x_deg": float("nan")}, "tech.tom")
    assert store.fixture_models("FX-1") == []


def test_fixture_rows_share_the_chain_with_runs(store):
    store.write_run(make_record("NTA000001"))
    store.add_fixture_model("FX-0007", MODEL, "tech.tom")
    store.add_fixture_check("FX-0007", 1, True, {"x": 0.0}, "tech.tom")
    store.write_run(make_record("NTA000002", fixture_model_version=1))
    with store.engine.connect() as conn:
        seqs = [conn.execute(sa.select(t.c.seq)).scalar() for t in (fixture_models, fixture_checks)]
    assert seqs == [2, 3] and store.chain_head().seq == 4
    assert store.verify().ok


def test_an_edited_model_or_check_is_found(store):
    store.add_fixture_model("FX-1", MODEL, "tech.tom")
    store.add_fixture_check("FX-1", 1, True, {"x": 0.0}, "tech.tom")
    drop_triggers(store)
    raw(store, "UPDATE fixture_checks SET passed = " + ("0" if store.dialect == "sqlite" else "false"))
    p = problem(store)
    assert (p.kind, p.table, p.seq) == ("altered", "fixture_checks", 2)
    raw(store, "UPDATE fixture_models SET made_by = 'tech.mallory'")
    p = problem(store)
    assert (p.kind, p.table, p.seq) == ("altered", "fixture_models", 1)


def test_a_run_names_its_model_and_the_export_carries_both_gravity_matrices(store):
    from db.models import Parameter

    g_fw = [[1.0, 0.001, 0.0], [0.0, 1.0, 0.002], [0.0, 0.0, 1.0]]
    g_case = [[1.0, 0.003, 0.0], [0.0, 1.0, -0.001], [0.0, 0.0, 1.0]]
    pars = [Parameter(name=f"accel.G.{i}.{j}", source="unit", value=g_fw[i][j]) for i in range(3) for j in range(3)]
    pars += [Parameter(name=f"accel.G_case.{i}.{j}", source="host", value=g_case[i][j])
             for i in range(3) for j in range(3)]
    pars += [Parameter(name=f"accel.G_stored.{i}.{j}", source="unit", value=g_case[i][j])
             for i in range(3) for j in range(3)]
    store.add_fixture_model("FX-0007", MODEL, "tech.tom")
    old = store.write_run(make_record("NTA000001"))  # a run that used no stored model hashes as before
    store.write_run(make_record("NTA000002", fixture_model_version=1, parameters=pars))
    with store.engine.connect() as conn:
        out = io.StringIO()
        export_json(conn, RunFilter(), out)
        recs = {r["serial"]: r for r in json.loads(out.getvalue())["runs"]}
        csv_out = io.StringIO()
        export_csv(conn, RunFilter(), csv_out)
    new = recs["NTA000002"]
    assert new["fixture_model_version"] == 1 and new["fixture_id"] == "FX-0007"
    assert new["gravity_matrices"]["firmware"] == g_fw and new["gravity_matrices"]["stored"] == g_case
    assert new["gravity_matrices"]["case"] == g_case
    assert recs["NTA000001"]["fixture_model_version"] is None
    assert recs["NTA000001"]["gravity_matrices"]["stored"] is None
    header = csv_out.getvalue().splitlines()[0].split(",")
    assert "fixture_model_version" in header and "p:unit:accel.G_stored.0.1" in header
    assert store.verify().ok
    drop_triggers(store)
    raw(store, "UPDATE runs SET fixture_model_version = 2 WHERE serial = 'NTA000002'")
    assert problem(store).table == "runs"
    raw(store, "UPDATE runs SET fixture_model_version = NULL WHERE serial = 'NTA000002'")
    assert problem(store).seq == old.seq + 1
