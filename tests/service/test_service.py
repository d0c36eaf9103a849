"""The station service in-process: real simulated bays (Modbus TCP on 127.0.0.1, ptys), a real SQLite store."""

from __future__ import annotations

import asyncio
import json

import pytest
import sqlalchemy as sa

from db.schema import runs
from db.store import RecordStore
from station.cli.serve import start_sim_bay
from station.service.config import ConfigError, load_config
from station.service.service import StationService
from tests.db.helpers import make_record
from tests.service.helpers import station_toml, wait_for

pytestmark = pytest.mark.timeout(240)


def outcomes(store: RecordStore) -> dict[str, list[str]]:
    with store.engine.connect() as conn:
        rows = conn.execute(sa.select(runs.c.serial, runs.c.outcome).order_by(runs.c.seq)).all()
    out: dict[str, list[str]] = {}
    for serial, outcome in rows:
        out.setdefault(serial, []).append(outcome)
    return out


async def started(path) -> StationService:
    return await StationService(load_config(path), sim_factory=start_sim_bay).start()


def store_of(svc: StationService) -> RecordStore:
    return RecordStore(f"sqlite:///{svc.cfg.station.data_dir / 'records.sqlite'}")


async def test_a_csv_queue_is_shared_by_two_bays_and_every_serial_runs_once(tmp_path):
    serials = [f"NTQ00000{i:02d}" for i in range(1, 7)]
    (tmp_path / "batch.csv").write_text("serial\n" + "\n".join(serials) + "\n" + serials[0] + "\n")
    path = station_toml(tmp_path, "st-q", {"bay-1": 3, "bay-2": 3}, extra=f'[queue]\nfile = "{tmp_path}/batch.csv"')
    svc = await started(path)
    done = tmp_path / "batch.csv.done.csv"
    try:
        await wait_for(lambda: done.exists() and len(done.read_text().splitlines()) == 6, 150, "6 units done")
        both = {b.name for b in svc.bays.values() if b.plates_done}
    finally:
        await svc.shutdown(grace_s=0)
    assert both == {"bay-1", "bay-2"}  # the two bays took plates in parallel
    store = store_of(svc)
    got = outcomes(store)
    # one verdict per unit (PASS, or FAIL for a simulated unit out of spec), never a station fault
    assert sorted(got) == serials and all(len(v) == 1 and v[0] in ("PASS", "FAIL") for v in got.values()), got
    # a restarted station reads the done file: nothing is calibrated again
    svc2 = await started(path)
    await asyncio.sleep(1.0)
    assert all(b.state == "idle" and b.plates_done == 0 for b in svc2.bays.values())
    await svc2.shutdown(grace_s=0)
    assert sum(len(v) for v in outcomes(store).values()) == 6
    # each simulated bay's realistic fixture (drawn from its seed) was characterised at the first start, once
    assert {fid: len(store.fixture_models(fid)) for fid in ("sim-1", "sim-2")} == {"sim-1": 1, "sim-2": 1}
    store.close()


async def test_a_hardware_bay_with_no_fixture_model_refuses_plates_and_says_why(tmp_path):
    path = tmp_path / "station.toml"
    path.write_text(f'[station]\nname = "st-h"\ndata_dir = "{tmp_path / "st-h"}"\n'
                    f'recipe = "{station_toml(tmp_path, "x", {}).parent / "nt-ars-fast.toml"}"\n'
                    '[[bay]]\nname = "bay-1"\ngimbal = "tcp://127.0.0.1:9"\nunits = ["/dev/null"]\n'
                    "fixture_check = false\n")
    svc = await StationService(load_config(path)).start()
    try:
        ack = await svc.execute({"id": "h", "type": "start", "bay": "bay-1", "serials": ["NTH0000001"]})
        assert not ack["ok"], ack
        assert "fixture bay-1 has no fixture model" in ack["message"], ack
        assert "station fixture characterise" in ack["message"], ack
        assert svc.bays["bay-1"].state == "idle" and svc.bays["bay-1"].plates_done == 0
    finally:
        await svc.shutdown(grace_s=0)


async def test_the_station_signs_its_chain_head_at_start_and_every_interval(tmp_path, monkeypatch):
    data, heads = tmp_path / "st-k", tmp_path / "elsewhere" / "heads.jsonl"
    with RecordStore(f"sqlite:///{data / 'records.sqlite'}") as earlier:  # a chain with a run in it
        earlier.write_run(make_record("NTA000001", "PASS", 0, station="st-k"))
    path = tmp_path / "station.toml"
    path.write_text(f'[station]\nname = "st-k"\ndata_dir = "{data}"\nheads_file = "{heads}"\n'
                    f'recipe = "{station_toml(tmp_path, "x", {}).parent / "nt-ars-fast.toml"}"\n'
                    '[[bay]]\nname = "bay-1"\ngimbal = "tcp://127.0.0.1:9"\nunits = ["/dev/null"]\n'
                    "fixture_check = false\n")
    monkeypatch.setattr(StationService, "HEADS_INTERVAL_S", 0.2)  # the hour, shortened
    svc = await StationService(load_config(path)).start()
    try:
        await wait_for(lambda: heads.exists() and len(heads.read_text().splitlines()) >= 3, 30, "three heads")
    finally:
        await svc.shutdown(grace_s=0)
    assert oct((data / "station-key.pem").stat().st_mode & 0o777) == "0o600"
    lines = [json.loads(x) for x in heads.read_text().splitlines()]
    assert {(x["station"], x["chain"], x["seq"]) for x in lines} == {("st-k", "local", 2)}  # the run, its key event
    with store_of(svc) as store:
        res = store.verify(heads_file=heads)
    assert res.ok and res.signed_heads == 2 * len(lines), res


async def test_commands_are_checked_and_refusals_say_why(tmp_path):
    svc = await started(station_toml(tmp_path, "st-c", {"bay-1": 2}, true_models=True))
    try:
        cases = [({"type": "start", "bay": "bay-9", "serials": ["NTQ0000001"]}, "no bay 'bay-9'"),
                 ({"type": "start", "bay": "bay-1", "serials": ["bad serial"]}, "does not match"),
                 ({"type": "start", "bay": "bay-1", "serials": ["NTQ0000001", "NTQ0000001"]}, "twice"),
                 ({"type": "start", "bay": "bay-1", "serials": ["NTQ1", "NTQ2", "NTQ3"]}, "holds 2 units"),
                 ({"type": "start", "bay": "bay-1", "serials": []}, "at least one"),
                 ({"type": "abort", "bay": "bay-1"}, "no run to abort"),
                 ({"type": "reset", "bay": "bay-1"}, "not faulted"),
                 ({"type": "jump", "bay": "bay-1"}, "unknown command")]
        for i, (cmd, words) in enumerate(cases):
            ack = await svc.execute({"id": f"c{i}", **cmd})
            assert ack["ok"] is False and words in ack["message"], (cmd, ack)
        ack = await svc.execute({"id": "go", "type": "start", "bay": "bay-1", "serials": ["NTQ0000001"],
                                 "operator": "olga"})
        assert ack["ok"], ack
        busy = await svc.execute({"id": "again", "type": "start", "bay": "bay-1", "serials": ["NTQ0000002"]})
        assert not busy["ok"] and "idle" in busy["message"]
        bay = svc.bays["bay-1"]
        await wait_for(lambda: bay.step and bay.step["index"] >= 3, 60, "the run to get going")
        status = svc.report()["bays"][0]
        assert status["state"] == "running" and status["operator"] == "olga"
        assert status["slots"][0]["serial"] == "NTQ0000001" and 0 < status["progress"] < 1
        assert (await svc.execute({"id": "ab", "type": "abort", "bay": "bay-1", "reason": "test"}))["ok"]
        await wait_for(lambda: bay.state == "idle", 60, "the aborted run to clean up")
        assert bay.last.slots[0]["outcome"] == "ABORTED"
    finally:
        await svc.shutdown(grace_s=0)
    store = store_of(svc)
    assert outcomes(store) == {"NTQ0000001": ["ABORTED"]}
    store.close()


async def test_a_plate_cut_off_is_recorded_interrupted_at_the_next_start_and_the_units_retest(tmp_path):
    path = station_toml(tmp_path, "st-k", {"bay-1": 2}, true_models=True)
    svc = await started(path)
    serials = ["NTK0000001", "NTK0000002"]
    await svc.execute({"id": "s1", "type": "start", "bay": "bay-1", "serials": serials, "batch_id": "b-1"})
    bay = svc.bays["bay-1"]
    await wait_for(lambda: bay.step and bay.step["index"] >= 6, 60, "the run to get going")
    journal = svc.cfg.station.data_dir / "inflight" / "bay-1.inflight.json"
    entry = json.loads(journal.read_text())
    assert entry["serials"] == serials and entry["run_uid"] and entry["command_id"] == "s1"
    bay.task.cancel()  # the process dies here: nothing after this line of the run executes
    with pytest.raises(asyncio.CancelledError):
        await bay.task
    bay.state = "idle"
    await svc.shutdown(grace_s=0)
    assert journal.exists()
    store = store_of(svc)
    assert outcomes(store) == {}
    svc2 = await started(path)
    try:
        assert not journal.exists()
        got = outcomes(store)
        assert got == {s: ["INTERRUPTED"] for s in serials}
        fin = svc2.report()["finished"]
        assert {(f["serial"], f["outcome"], f["batch_id"], f["command_id"]) for f in fin} == \
            {(s, "INTERRUPTED", "b-1", "s1") for s in serials}
        with store.engine.connect() as conn:
            mcap = conn.execute(sa.select(runs.c.mcap_path).where(runs.c.serial == serials[0])).scalar()
        assert mcap and mcap.endswith(f"_{entry['run_uid'][:8]}.mcap")  # the partial recording is kept
        for s in serials:
            store.check_can_test(s, "nt-ars-standard")  # an interruption does not use up an attempt
        ack = await svc2.execute({"id": "s2", "type": "start", "bay": "bay-1", "serials": serials})
        assert ack["ok"], ack
        await wait_for(lambda: svc2.bays["bay-1"].plates_done == 1, 120, "the retest")
    finally:
        await svc2.shutdown(grace_s=0)
    got = outcomes(store)
    # the retest is a real attempt with the unit's own verdict (some simulated units are out of spec)
    assert {s: v[0] for s, v in got.items()} == {s: "INTERRUPTED" for s in serials}
    assert all(len(v) == 2 and v[1] in ("PASS", "FAIL") for v in got.values()), got
    store.close()


async def test_shutdown_lets_the_cycle_in_hand_finish(tmp_path):
    svc = await started(station_toml(tmp_path, "st-g", {"bay-1": 2}, true_models=True))
    await svc.execute({"id": "s", "type": "start", "bay": "bay-1", "serials": ["NTG0000001", "NTG0000002"]})
    bay = svc.bays["bay-1"]
    await wait_for(lambda: bay.step and bay.step["index"] >= 4, 60, "the run to get going")
    svc.request_shutdown()
    await asyncio.wait_for(svc.serve(), 150)
    refused = await svc.execute({"id": "late", "type": "start", "bay": "bay-1", "serials": ["NTG0000003"]})
    assert not refused["ok"] and "shutting down" in refused["message"]
    store = store_of(svc)
    got = outcomes(store)  # finished, not aborted: each unit has its own verdict
    assert sorted(got) == ["NTG0000001", "NTG0000002"] and all(v in (["PASS"], ["FAIL"]) for v in got.values()), got
    assert not (svc.cfg.station.data_dir / "inflight" / "bay-1.inflight.json").exists()
    store.close()


@pytest.mark.parametrize("body, words", [
    ("[station\nname=1", "not valid TOML"),
    ('[station]\nname = "a b"\n[[bay]]\nname="b"\nsim={}', "station.name"),
    ('[station]\nname = "s"\n[[bay]]\nname="b"', "exactly one of `sim` or `gimbal`"),
    ('[station]\nname = "s"\n[[bay]]\nname="b"\ngimbal="tcp://x:1"', "needs `units`"),
    ('[station]\nname = "s"\ncolour="red"\n[[bay]]\nname="b"\nsim={}', "colour"),
    ('[station]\nname = "s"\n[[bay]]\nname="b"\nsim={}\n[[bay]]\nname="b"\nsim={}', "unique"),
    ('[station]\nname = "s"\n[[bay]]\nname="b"\nsim={units=9}', "bay.0.sim.units"),
    ('[station]\nname = "s"\n[dashboard]\nurl="ftp://x"\n[[bay]]\nname="b"\nsim={}', "dashboard.url"),
])
def test_a_broken_config_names_the_file_the_field_and_the_problem(tmp_path, body, words):
    path = tmp_path / "station.toml"
    path.write_text(body)
    with pytest.raises(ConfigError) as exc:
        load_config(path)
    assert str(path) in str(exc.value) and words in str(exc.value)


def test_a_dashboard_without_a_token_is_refused_before_anything_starts(tmp_path):
    path = tmp_path / "station.toml"
    path.write_text('[station]\nname = "s"\n[dashboard]\nurl="http://127.0.0.1:9"\ntoken_env="NO_SUCH_VAR_X"\n'
                    '[[bay]]\nname="b"\nsim={}')
    with pytest.raises(ConfigError, match="API token"):
        load_config(path).dashboard.resolve_token()


async def test_an_estop_faults_the_bay_until_a_technician_resets_it(tmp_path):
    svc = await started(station_toml(tmp_path, "st-e", {"bay-1": 2}, true_models=True))
    try:
        await svc.execute({"id": "s", "type": "start", "bay": "bay-1", "serials": ["NTE0000001", "NTE0000002"]})
        bay = svc.bays["bay-1"]
        await wait_for(lambda: bay.step and bay.step["index"] >= 4, 60, "the run to get going")
        bay.sim.gimbal.estop()  # the button on the fixture
        await wait_for(lambda: bay.state == "faulted", 60, "the bay to fault")
        st = svc.report()["bays"][0]
        assert st["state"] == "faulted" and not st["accepts_batch"]
        assert [a["code"] for a in st["alarms"]] == ["ESTOP"]
        assert {s["outcome"] for s in st["slots"]} == {"ABORTED"}
        refused = await svc.execute({"id": "s2", "type": "start", "bay": "bay-1", "serials": ["NTE0000003"]})
        assert not refused["ok"] and "faulted" in refused["message"]
        assert (await svc.execute({"id": "r", "type": "reset", "bay": "bay-1"}))["ok"]
        assert svc.report()["bays"][0]["state"] == "idle" and svc.report()["bays"][0]["alarms"] == []
    finally:
        await svc.shutdown(grace_s=0)


async def test_an_operators_plate_holds_the_bay_until_she_clears_it_and_her_abort_is_never_requeued(tmp_path):
    """The station's own queue (the demo's feeder) must not take a bay whose plate the operator has not let
    go: a hand-started plate that finished, or one she aborted. `clear` lets go; a shutdown's abort is not hers."""
    svc = await started(station_toml(tmp_path, "st-h", {"bay-1": 2}, true_models=True))
    bay = svc.bays["bay-1"]
    try:
        ack = await svc.execute({"id": "go", "type": "start", "bay": "bay-1", "serials": ["NTH0000001"],
                                 "operator": "olga"})
        assert ack["ok"], ack
        await wait_for(lambda: bay.step and bay.step["index"] >= 2, 60, "the run to get going")
        assert (await svc.execute({"id": "ab", "type": "abort", "bay": "bay-1", "reason": "wrong plate"}))["ok"]
        await wait_for(lambda: bay.state == "idle", 60, "the aborted run to clean up")
        svc.queue.pending = ["NTH0000002", "NTH0000003"]  # queued work arrives while she holds the plate
        status = svc.report()["bays"][0]
        assert status["holding"] and status["last_exit"] == "abort" and not status["accepts_batch"], status
        assert [s["outcome"] for s in status["slots"]] == ["ABORTED"]
        assert [(f["serial"], f["outcome"], f["operator_abort"]) for f in svc.finished] == [
            ("NTH0000001", "ABORTED", True)]
        await asyncio.sleep(1.5)  # the feed loop looks every 0.2 s: it must leave her plate alone
        assert bay.state == "idle" and bay.plates_done == 1 and len(svc.queue) == 2
        busy = await svc.execute({"id": "cl0", "type": "clear", "bay": "bay-9"})
        assert not busy["ok"]
        assert (await svc.execute({"id": "cl", "type": "clear", "bay": "bay-1"}))["ok"]
        assert svc.report()["bays"][0]["slots"] == []  # her verdicts go with the plate
        # let go: the queue takes the bay, and a queued plate does not hold it
        await wait_for(lambda: bay.plates_done == 2 and bay.state == "idle", 120, "the queued plate")
        assert not bay.holding and bay.operator == "queue" and len(svc.queue) == 0
        assert svc.report()["bays"][0]["accepts_batch"]
    finally:
        await svc.shutdown(grace_s=0)
    store = store_of(svc)
    got = outcomes(store)
    assert got["NTH0000001"] == ["ABORTED"] and sorted(got) == ["NTH0000001", "NTH0000002", "NTH0000003"]
    store.close()
