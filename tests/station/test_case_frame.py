"""Calibrating in the case frame on a realistic simulated fixture, with its fixture model: the host's
case-frame gravity matrix is written, read back and stored, the record keeps the firmware's beside it, and the
case reads level where the firmware's matrix would leave it off by the slot's mounting and the fixture."""

from __future__ import annotations

import asyncio

import numpy as np

from benchmarks.bench_case import fixture_plate as _fixture_plate
from station.calib.attitude import roll_pitch


def _level_error(matrix: np.ndarray, cal, truth: dict) -> float:
    raw = np.linalg.solve(np.array(truth["ideal_accel_matrix_case"]), [0.0, 0.0, -1.0]) + np.array(truth["accel_bias"])
    return float(np.max(np.abs(roll_pitch(matrix @ ((raw - cal.accel_bias) / cal.accel_scale)))))


def test_case_frame_plate_with_the_true_fixture_model(tmp_path):
    result, bay = asyncio.run(asyncio.wait_for(_fixture_plate(tmp_path, 4.0, 41, 7301, "case", units=3), 600))
    case_errs, fw_errs = [], []
    for slot, unit in zip(result.report.slots, bay.units, strict=True):
        assert slot.outcome == "PASS", (slot.failure_code, slot.failure_message)
        assert slot.notes[0].startswith("fixture model from the simulated bay's truth")
        p = {(q.name, q.source): q.value for q in slot.parameters}
        g_case = np.array([[p[(f"accel.G_case.{i}.{j}", "host")] for j in range(3)] for i in range(3)])
        g_stored = np.array([[p[(f"accel.G_stored.{i}.{j}", "unit")] for j in range(3)] for i in range(3)])
        g_fw = np.array([[p[(f"accel.G.{i}.{j}", "unit")] for j in range(3)] for i in range(3)])
        assert np.allclose(g_stored, g_case, atol=1e-6)  # what the host wrote is what the unit stored
        assert np.array_equal(np.float32(unit.nvm.cal.accel_matrix), np.float32(g_stored))
        truth, cal = bay.truth(unit.serial), unit.nvm.cal
        case_errs.append(_level_error(cal.accel_matrix, cal, truth))
        fw_errs.append(_level_error(g_fw, cal, truth))
    assert max(case_errs) < 0.03, case_errs
    assert max(fw_errs) > 0.1 and max(fw_errs) > 5 * max(case_errs), (fw_errs, case_errs)
