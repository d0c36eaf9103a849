"""The host's analysis on a simulated run: estimates against the unit's values and the simulator's truth,
verification errors, and the defects the analysis must show (noise, a unit shifting in its slot).

Bounds: with the firmware's exact capture windows host and unit average the same samples, so agreement z
is the firmware's float32 arithmetic (~0.01, tests/fixtures/test_unit_float32.py) for static quantities; the
gyro scale differs by the firmware's rectangle sum
versus the host's trapezoid and a few rest samples the firmware drops at block edges, z ~ 0.1. Truth bounds
as in tests/fixtures/test_unit_procedure.py (6σ of the noise model plus the factory tempco error)."""

import dataclasses

import numpy as np
import pytest

from station.analysis import AGREE_PARAMS, UnitRecording, analyze_unit, noise_behind_rejections
from station.engine.plan import Limit
from station.protocol.messages import CalResult

GOOD, LOOSE, NOISY = 0, 1, 2


def by_name(items):
    return {x.name: x for x in items}


def host_params(a):
    return {p.name: p for p in a.parameters if p.source == "host"}


@pytest.fixture(scope="module")
def analyses(sim_run):
    recs, _ = sim_run
    return [analyze_unit(r, {}) for r in recs]


def _faces_refused(rec, phase):
    """Faces of a phase whose every capture the firmware refused as moved (the retry too)."""
    tried = {w.face for w in rec.windows if w.kind == "calibrate" and w.phase == phase}
    ok = {w.face for w in rec.windows if w.kind == "calibrate" and w.phase == phase
          and w.result in (None, int(CalResult.OK))}
    return tried - ok


def test_host_agrees_with_unit_far_better_than_k(sim_run, analyses):
    recs, _ = sim_run
    for i, a in enumerate(analyses):
        agree = {m.name: m.value for m in a.measurements if m.name.startswith("agree.")}
        if i == NOISY and _faces_refused(recs[i], "face-pass2"):
            # ten times the noise trips the firmware's still check now and then, twice in a row at worst:
            # that face's gravity matrix (and so its tilt) is not there to compare, and nothing else is missing
            assert set(agree) == {f"agree.{n}" for n in AGREE_PARAMS} - {"agree.accel.tilt"}, sorted(agree)
            continue
        assert len(agree) == 11, (i, sorted(agree), a.notes)
        assert max(v for k, v in agree.items() if "gyro.scale" not in k) < 0.05, agree
        assert max(agree["agree.gyro.scale.x"], agree["agree.gyro.scale.y"]) < 0.5, agree


def test_host_estimates_match_truth(sim_run, analyses):
    _, truths = sim_run
    for unit in (GOOD, LOOSE):
        h, truth = host_params(analyses[unit]), truths[unit]
        np.testing.assert_allclose([h["gyro.bias.x"].value, h["gyro.bias.y"].value], truth["gyro_bias"], atol=0.03)
        np.testing.assert_allclose([h["gyro.scale.x"].value, h["gyro.scale.y"].value],
                                   truth["gyro_effective_scale"], atol=700e-6)
        np.testing.assert_allclose([h[f"accel.bias.{a}"].value for a in "xyz"], truth["accel_bias"], atol=1e-3)
        scale = np.array([h[f"accel.scale.{a}"].value for a in "xyz"])
        g = np.array([[h[f"accel.G.{i}.{j}"].value for j in range(3)] for i in range(3)])
        if unit == GOOD:  # the loose unit's pass-2 matrix belongs to its shifted mount, not the truth's
            np.testing.assert_allclose(g @ np.diag(1 / scale), truth["ideal_accel_matrix"], atol=1e-3)
        # the sigmas are the noise model's: gyro bias 0.005 deg/s, accel bias ~0.11 mg
        assert 0.002 < h["gyro.bias.x"].sigma < 0.01
        assert 0.05e-3 < h["accel.bias.x"].sigma < 0.3e-3


def test_verification_errors_are_small(analyses):
    for a in analyses[:2]:
        m = by_name(a.measurements)
        for name in ("level", "roll+30", "pitch-20", "upside"):
            assert abs(m[f"verify.{name}.roll_err"].value) < 0.3, name
            assert abs(m[f"verify.{name}.pitch_err"].value) < 0.3, name
            assert abs(m[f"verify.{name}.norm_err"].value) < 2.0, name
            assert 0 <= m[f"verify.{name}.vector_err"].value < 2.0, name
        assert abs(m["verify.turn.err"].value) < 0.5
        assert m["readback.match"].value == 1.0
        assert m["link.frame_error_rate"].value == 0.0
        assert 20 < m["temperature"].value < 40


def test_noisy_unit_shows_in_noise_density(sim_run, analyses):
    _, truths = sim_run
    good = by_name(analyses[GOOD].measurements)["noise.accel"].value
    noisy = by_name(analyses[NOISY].measurements)["noise.accel"].value
    assert good == pytest.approx(truths[GOOD]["accel_noise_g_rthz"] * 1e6, rel=0.15)
    assert noisy == pytest.approx(truths[NOISY]["accel_noise_g_rthz"] * 1e6, rel=0.15)
    assert noisy > 5 * good


def test_loose_mount_shows_in_tilt_stability(sim_run, analyses):
    recs, _ = sim_run
    good = by_name(analyses[GOOD].measurements)["tilt.stability"].value
    loose = by_name(analyses[LOOSE].measurements)["tilt.stability"].value
    assert good < 0.1 and 0.8 < loose < 3.0, (good, loose)
    # judged against a limit it fails, while the good unit passes
    lim = {"tilt.stability": Limit(None, 0.5, "deg")}
    outcomes = [by_name(analyze_unit(r, lim).measurements)["tilt.stability"].outcome for r in recs[:2]]
    assert outcomes == ["PASS", "FAIL"]


def test_limits_decide_and_missing_limits_are_noted(sim_run):
    rec = sim_run[0][GOOD]
    limits = {"gyro.bias.x": Limit(-10, 10, "deg/s"), "accel.tilt": Limit(None, 0.01, "deg")}
    a = analyze_unit(rec, limits, {"agreement_k": 4.0})
    m = by_name(a.measurements)
    assert m["gyro.bias.x"].outcome == "PASS" and (m["gyro.bias.x"].low, m["gyro.bias.x"].high) == (-10, 10)
    assert m["accel.tilt"].outcome == "FAIL"  # the simulated chips are tilted by up to 2 deg
    assert m["agree.gyro.bias.x"].high == 4.0  # the recipe's k bounds agreement when no limit is given
    assert any(n == "no limit for gyro.bias.y: not bounded" for n in a.notes)
    # verify limits may be given once for every pose
    a = analyze_unit(rec, {"verify.roll_err": Limit(-1e-6, 1e-6, "deg")})
    assert by_name(a.measurements)["verify.level.roll_err"].outcome == "FAIL"


def test_a_rejected_phase_is_skipped_and_noted(sim_run):
    rec = sim_run[0][GOOD]
    windows = [dataclasses.replace(w, result=int(CalResult.TURN_NOT_360)) if w.phase == "turn-y" else w
               for w in rec.windows]
    a = analyze_unit(dataclasses.replace(rec, windows=windows), {})
    assert "gyro.scale.y" not in host_params(a) and "agree.gyro.scale.y" not in by_name(a.measurements)
    assert "gyro.scale.x" in host_params(a)
    assert any("turn-y missing" in n for n in a.notes)
    windows = [w for w in rec.windows if not (w.phase == "face-pass1" and w.face == "-x")]
    a = analyze_unit(dataclasses.replace(rec, windows=windows), {})
    assert "accel.bias.x" not in host_params(a) and "tilt.stability" not in by_name(a.measurements)
    assert any("accel bias/scale not estimated" in n for n in a.notes)


def test_a_face_capture_that_shows_no_face_is_noted_not_a_crash(sim_run, monkeypatch):
    """A face capture the recipe does not name and whose samples show no face up (tilted between faces: no axis
    dominates) is the face "?": with a face missing too, the note lists it beside the others."""
    rec = sim_run[0][GOOD]
    monkeypatch.setattr("station.calib.detect_face", lambda mean: None)
    windows = [dataclasses.replace(w, face=None) if w.phase == "face-pass1" and w.face == "-x" else w
               for w in rec.windows if not (w.phase == "face-pass1" and w.face == "+y")]
    a = analyze_unit(dataclasses.replace(rec, windows=windows), {})
    assert any(n.startswith("face-pass1 has") and "'?'" in n and "accel bias/scale not estimated" in n
               for n in a.notes), a.notes


def test_missing_samples_are_used_as_they_are_and_counted(sim_run):
    rec: UnitRecording = sim_run[0][GOOD]
    keep = np.random.default_rng(1).random(len(rec.samples)) > 0.05
    a = analyze_unit(dataclasses.replace(rec, samples=rec.samples[keep]), {})
    agree = {m.name: m.value for m in a.measurements if m.name.startswith("agree.")}
    assert len(agree) == 11 and max(agree.values()) < 2.0, agree  # other samples than the unit's: z ~ 0.2
    assert any("samples missing from the capture" in n for n in a.notes)


def test_open_temperature_sensor_fails_temperature(sim_run):
    rec = sim_run[0][GOOD]
    s = rec.samples.copy()
    s["temp_raw"][100:200] = -32768
    m = by_name(analyze_unit(dataclasses.replace(rec, samples=s), {}).measurements)["temperature"]
    assert m.value is not None and np.isnan(m.value) and m.outcome == "FAIL"


def test_readback_mismatch_and_absence(sim_run):
    rec = sim_run[0][GOOD]
    stored = {**rec.stored_cal, "gyro_bias": [rec.stored_cal["gyro_bias"][0] + 1e-3, rec.stored_cal["gyro_bias"][1]]}
    assert by_name(analyze_unit(dataclasses.replace(rec, stored_cal=stored), {}).measurements)[
        "readback.match"].value == 0.0
    assert "readback.match" not in by_name(analyze_unit(dataclasses.replace(rec, stored_cal=None), {}).measurements)


def test_unit_and_host_parameters_are_flattened(analyses):
    names = {(p.name, p.source) for p in analyses[GOOD].parameters}
    expected = {"gyro.bias.x", "gyro.bias.y", "gyro.scale.x", "gyro.scale.y", "accel.tilt",
                *(f"accel.{q}.{a}" for q in ("bias", "scale") for a in "xyz"),
                *(f"accel.G.{i}.{j}" for i in range(3) for j in range(3))}
    assert names == {(n, s) for n in expected for s in ("unit", "host")}
    assert all(p.sigma is None for p in analyses[GOOD].parameters if p.source == "unit")


def test_noise_explains_captures_rejected_as_moved_and_a_knock_does_not(sim_run):
    recs, _ = sim_run
    limits = {"noise.accel": Limit(None, 600.0, "ug/sqrtHz"), "noise.gyro": Limit(None, 0.03, "deg/s/sqrtHz")}
    faces = [w for w in recs[NOISY].windows if w.kind == "calibrate" and w.phase == "face-pass2"][:2]
    m = noise_behind_rejections(recs[NOISY], faces, limits)
    assert m is not None and m.name == "noise.accel" and m.value > 2000 and m.outcome == "FAIL"
    # a good unit's two rejected captures are not noisy: the rejection stays the firmware's (a knock)
    good = [w for w in recs[GOOD].windows if w.kind == "calibrate" and w.phase == "face-pass2"][:2]
    assert noise_behind_rejections(recs[GOOD], good, limits) is None
    # one quiet capture among the rejected ones means the noise does not explain them
    quiet = dataclasses.replace(recs[NOISY], samples=recs[NOISY].samples.copy())
    m2 = (quiet.samples["tick"] >= faces[1].first_tick) & (quiet.samples["tick"] <= faces[1].last_tick)
    for field in ("ax_raw", "ay_raw", "az_raw", "gx_raw", "gy_raw"):
        quiet.samples[field][m2] = np.median(quiet.samples[field][m2])
    assert noise_behind_rejections(quiet, faces, limits) is None
    assert noise_behind_rejections(recs[NOISY], faces, {}) is None  # no limit: nothing to blame
    # a rejection recovered from STATUS carries no window (count 0): nothing to blame, and no error either
    for empty in (dataclasses.replace(faces[0], last_tick=faces[0].first_tick - 1),
                  dataclasses.replace(faces[0], last_tick=faces[0].first_tick)):
        assert noise_behind_rejections(recs[NOISY], [empty, faces[1]], limits) is None
