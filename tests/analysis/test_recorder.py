"""The MCAP recording: documents -> file -> every record back with the mcap library's own readers, a crashed
writer's file still readable, and `station analyze` reproducing the recorded parameters from it."""

import asyncio
import dataclasses
import json
import shutil
from dataclasses import asdict

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

from station.analysis import analyze_unit
from station.cli.analyze import analyze_command
from station.engine.documents import Descriptor, DocumentBus, EventPage, Start, Stop, new_uid
from station.engine.plan import Limit
from station.recording.layout import (
    GIMBAL,
    GIMBAL_KEYS,
    MEASUREMENT_KEYS,
    MEASUREMENTS,
    PARAMETER_KEYS,
    PARAMETERS,
    RESULT,
    RESULT_KEYS,
    STEP_KEYS,
    STEPS,
    unit_stream,
)
from station.recording.reader import read_run, recorded, unit_recordings
from station.recording.writer import McapRecorder
from tests.analysis.recording_docs import documents_for_recording, page

LIMITS = {"gyro.bias.x": Limit(-10, 10, "deg/s"), "gyro.bias.y": Limit(-10, 10, "deg/s"),
          "tilt.stability": Limit(None, 0.5, "deg"), "noise.accel": Limit(None, 600, "ug/sqrtHz")}


def run_documents(recs, limits=LIMITS):
    """What the engine emits for a run of these recordings: start, per-unit streams, results, stop."""
    start = Start(new_uid(), 1.7e9, "station-1", "bay-A", "op", {
        "name": "nt-ars-eol", "version": "1.0", "sha256": "ab" * 32,
        "limits": {k: asdict(v) for k, v in limits.items()}}, "0.1.0", "fixture-7",
        [{"slot": i, "serial": r.serial, "port": f"/dev/pts/{i}"} for i, r in enumerate(recs)])
    docs = [start]
    steps = Descriptor(new_uid(), STEPS, STEP_KEYS)
    gimbal = Descriptor(new_uid(), GIMBAL, GIMBAL_KEYS)
    docs += [steps, page(steps, [0.0, 2.0], [
        {"index": 0, "kind": "Calibrate", "label": "gyro bias", "phase": "begin"},
        {"index": 0, "kind": "Calibrate", "label": "gyro bias", "phase": "end"}])]
    docs += [gimbal, page(gimbal, [0.1], [{"outer_target": 0.0, "inner_target": 0.0, "outer": 0.0, "inner": 0.0,
                                           "outer_status": 0x37, "inner_status": 0x37}])]
    results = {}
    for r in recs:
        docs += documents_for_recording(r)
        a = analyze_unit(r, limits)
        for what, keys, rows in ((PARAMETERS, PARAMETER_KEYS, [p.to_dict() for p in a.parameters]),
                                 (MEASUREMENTS, MEASUREMENT_KEYS, [m.to_dict() for m in a.measurements])):
            d = Descriptor(new_uid(), unit_stream(r.serial, what), keys, source=r.serial)
            docs += [d, page(d, [100.0] * len(rows), rows)]
        outcome = "PASS" if all(m.outcome == "PASS" for m in a.measurements) else "FAIL"
        d = Descriptor(new_uid(), unit_stream(r.serial, RESULT), RESULT_KEYS, source=r.serial)
        docs += [d, page(d, [101.0], [{"outcome": outcome, "failure_code": None, "failure_message": None}])]
        results[r.serial] = {"outcome": outcome, "measurements": [m.to_dict() for m in a.measurements]}
    docs.append(Stop(start.run_uid, 1.7e9 + 120, "success", "done", results))
    return docs


async def record(path, docs, **kw):
    bus = DocumentBus()
    rec = McapRecorder(path, **kw)
    task = asyncio.create_task(rec.run(bus.subscribe("recorder")))
    for d in docs:
        bus.emit(d)
        await asyncio.sleep(0)
    bus.close()
    await task
    return rec


@pytest.fixture(scope="module")
def recs(sim_run):
    return sim_run[0][:2]  # the good unit and the loose one: per-sample writing and reading take seconds


@pytest.fixture(scope="module")
def docs(recs):
    return run_documents(recs)


@pytest.fixture(scope="module")
def mcap_file(tmp_path_factory, recs):
    """Per-sample messages, of the good unit only: at ~30 µs a message to write and to read, two units would
    double the slowest part of these tests."""
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    return path, asyncio.run(record(path, run_documents(recs[:1]))), recs[:1]


@pytest.fixture(scope="module")
def block_file(tmp_path_factory, recs, docs):
    """The same run with samples in blocks: analyze reads either, and blocks are ~8x faster to read."""
    path = tmp_path_factory.mktemp("rec") / "run-blocks.mcap"
    return path, asyncio.run(record(path, docs, sample_blocks=True)), recs


@pytest.mark.parametrize("blocks", [False, True])
def test_documents_round_trip_through_mcap(mcap_file, block_file, blocks):
    path, rec, recs = block_file if blocks else mcap_file
    assert not rec.failed and rec.size == path.stat().st_size and len(rec.sha256) == 64
    with open(path, "rb") as f:  # the finished file has a summary the seeking reader uses
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == rec.messages
        for ch in summary.channels.values():
            schema = summary.schemas[ch.schema_id]
            assert ch.message_encoding == "json" and schema.encoding == "jsonschema"
            assert json.loads(schema.data)["type"] == "object"
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    run_meta = meta["run"]
    assert run_meta["recipe_sha256"] == "ab" * 32 and run_meta["fixture_id"] == "fixture-7"
    assert run_meta["serials"].split(",") == [r.serial for r in recs]
    run = read_run(path)
    assert not run.truncated and run.start["recipe"]["name"] == "nt-ars-eol"
    assert run.stop["exit_status"] == "success" and set(run.stop["results"]) == {r.serial for r in recs}
    assert run.metadata["run"] == run_meta
    for a, b in zip(recs, unit_recordings(run), strict=True):
        assert a.serial == b.serial and a.samples.dtype == b.samples.dtype
        assert np.array_equal(a.samples, b.samples)  # lossless, float32 fields bit for bit
        assert a.windows == b.windows and a.link == b.link
        assert (a.unit_cal, a.stored_cal, a.previous_cal) == (b.unit_cal, b.stored_cal, b.previous_cal)
    assert len(recorded(run, recs[0].serial)) == len(analyze_unit(recs[0], LIMITS).parameters)
    assert run.events("steps")[1]["phase"] == "end" and run.events("gimbal")[0]["outer_status"] == 0x37


def test_per_sample_messages_plot_by_path(mcap_file):
    path, _, recs = mcap_file
    serial = recs[0].serial
    with open(path, "rb") as f:
        msgs = [(ch.topic, m) for _, ch, m in make_reader(f).iter_messages(topics=[f"/unit/{serial}/samples"])]
    assert len(msgs) == len(recs[0].samples)
    first = json.loads(msgs[0][1].data)
    assert {"t", "tick", "ax", "gx", "roll", "ax_raw", "temp_raw"} <= set(first)  # /unit/<s>/samples.ax
    assert msgs[0][1].log_time == int(1.7e9 * 1e9) + round(first["t"] * 1e9)  # start + event time
    times = [m.log_time for _, m in msgs]
    assert times == sorted(times)


def test_an_unfinished_file_reads_up_to_its_last_chunk(tmp_path, recs):
    short = dataclasses.replace(recs[0], samples=recs[0].samples[:20000])
    docs = run_documents([short])
    path = tmp_path / "crash.mcap"
    rec = McapRecorder(path, chunk_size=64 * 1024, flush_interval_s=0.0)
    for d in docs[:-1]:
        rec.handle(d)
    # the process dies here: no finish(), no footer; copy what is on disk, and a copy cut mid-record
    whole = tmp_path / "copy.mcap"
    shutil.copy(path, whole)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole.read_bytes()[: whole.stat().st_size - 1000])
    for p in (whole, cut):
        with pytest.raises(Exception):  # noqa: B017 - the library's own reader sees the missing footer
            list(StreamReader(str(p)).records)
        run = read_run(p)
        assert run.truncated and run.messages > 0.9 * rec.messages * (p.stat().st_size / path.stat().st_size)
        assert run.start is not None and run.stop is None
        back = unit_recordings(run)
        for a, b in zip([short], back, strict=False):
            n = len(b.samples)
            assert np.array_equal(a.samples[:n], b.samples)  # a prefix, bit for bit
    rec.close()


async def test_a_recorder_failure_never_reaches_the_engine(tmp_path, docs, caplog):
    bad = EventPage("no-such-descriptor", [0.0], {"x": [1]})
    rec = await record(tmp_path / "bad.mcap", [docs[0], bad, *docs[1:5]])
    assert rec.failed and isinstance(rec.error, KeyError)
    assert "MCAP recorder" in caplog.text
    assert read_run(tmp_path / "bad.mcap").start is not None  # what came before the failure is kept


def test_analyze_command_reproduces_the_recorded_parameters(block_file, capsys):
    path, _, recs = block_file
    assert analyze_command(path, json_out=True) == 0
    out = json.loads(capsys.readouterr().out)
    assert [u["serial"] for u in out["units"]] == [r.serial for r in recs]
    for u in out["units"]:
        assert u["reproduce"]["ok"] and u["reproduce"]["diff"] == 0.0 and u["reproduce"]["compared"] == 20
        assert u["outcome"] == u["recorded_outcome"]
    loose = out["units"][1]
    assert loose["outcome"] == "FAIL"
    assert {m["name"]: m["outcome"] for m in loose["measurements"]}["tilt.stability"] == "FAIL"
    assert analyze_command(path) == 0  # the rich table
    assert "reproduced" in capsys.readouterr().out


def test_analyze_command_sees_a_parameter_that_does_not_reproduce(tmp_path, recs, capsys):
    tampered = []
    for d in run_documents(recs[:1]):
        if isinstance(d, EventPage) and "source" in d.data and "sigma" in d.data:
            values = list(d.data["value"])
            i = next(i for i, s in enumerate(d.data["source"]) if s == "host")
            values[i] += 1e-3
            d = EventPage(d.descriptor, d.time, {**d.data, "value": values})
        tampered.append(d)
    path = tmp_path / "tampered.mcap"
    asyncio.run(record(path, tampered, sample_blocks=True))
    assert analyze_command(path, json_out=True) == 1
    out = json.loads(capsys.readouterr().out)
    assert not out["units"][0]["reproduce"]["ok"]
    assert out["units"][0]["reproduce"]["diff"] == pytest.approx(1e-3, rel=1e-6)
