"""The case-frame accuracy benchmark's code path (benchmarks/bench_case.py), tiny: one reference unit
characterises a realistic fixture and one unit is calibrated with that model (the other columns differ only in
the model given to the same function); a second call resumes from the results file and runs nothing again."""

from __future__ import annotations

import asyncio
import json

from benchmarks.bench_case import case_accuracy, table

FIXTURE_SEED = 9301  # a fixture seed no other test uses


def test_bench_case_characterises_calibrates_and_resumes(tmp_path):
    results = tmp_path / "case.jsonl"
    said: list[str] = []

    def run():
        return asyncio.run(asyncio.wait_for(
            case_accuracy(1, 1, 20.0, results, ("characterised",), units=1,
                          first_fixture_seed=FIXTURE_SEED, progress=said.append), 900))

    out = run()
    rows = [json.loads(line) for line in results.read_text().splitlines()]
    assert [r["kind"] for r in rows] == ["characterisation", "plate"]
    assert rows[0]["model"]["slots"] == [0] and rows[0]["cpu_s"] > 0
    char = out["characterisation"]
    for group in ("level_y", "encoder_offsets", "nonorth", "slot_tilts"):
        assert char[group]["max_abs_error_deg"] < 0.01, (group, char[group])
    model = out["columns"]["characterised"]
    assert (model["units"], model["passed"], model["good_units_rejected"]) == (1, 1, 0), model["failures"]
    assert model["case_level_roll_pitch_deg"]["max"] < 0.03, model
    assert "| characterised | 1 | 1 | 0 | 0 |" in table(out)

    said.clear()
    again = run()
    assert said == [] and again["columns"] == out["columns"]  # everything came from the results file
    assert len(results.read_text().splitlines()) == 2


def test_the_benchmark_sets_the_frame_whatever_the_recipe_says():
    import tomllib

    from benchmarks.bench_case import with_frame

    base = '[limits]\n"x" = { high = 1.0, unit = "1" }\n'
    for text in (base, base + '\n[calibration]\nframe = "case"\n', '[calibration]\nother = 1\n\n' + base):
        for frame in ("case", "fixture"):
            doc = tomllib.loads(with_frame(text, frame))
            assert doc["calibration"]["frame"] == frame and doc["limits"]["x"]["high"] == 1.0, (text, frame)
    assert tomllib.loads(with_frame('[calibration]\nother = 1\n', "case"))["calibration"]["other"] == 1
