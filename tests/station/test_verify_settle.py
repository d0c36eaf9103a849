"""Regression: a verification pose that follows a calibration step without any move (the standard recipe as
once ordered: pass 2 ended at +z and the level verification came next) gets no settle from the gimbal, so only
the engine can let the unit's attitude filter (time constant 0.27 s) catch up with the gravity matrix the last
face has just installed. NTK0000002 (seed 1) has a chip tilt of 1.7°: its level angles jump by (1.0°, −1.3°)
there, and a window opened at once read roll/pitch errors of +0.10°/−0.12° and failed the ±0.1° limit although
its calibration is good to 0.01°."""

import tomllib

import numpy as np
from scipy.spatial.transform import Rotation

from fixtures.bay import BaySettings, SimBay
from station import calib
from station.engine.runner import StationInfo
from station.fixture_use import FixtureUse
from station.protocol.messages import TICK_HZ
from station.recipes.compiler import compile_recipe
from station.recording.reader import read_run, unit_recording
from station.runs import BayEndpoints, run_plate
from tests.station.plate import STANDARD

SERIALS = ["NTK0000001", "NTK0000002"]
SPEED = 10
MIN_SETTLE_S = 1.0  # ≈ 4 τ: what the filter needs after a step of a couple of degrees to be within 0.01°


def level_right_after_the_last_face(tmp_path):
    """The standard recipe as written (no optimiser), pass 2 ending at +z, then only the level verification."""
    head, *blocks = STANDARD.read_text(encoding="utf-8").split("\n[[steps]]\n")
    head = head.replace("optimise = true", "optimise = false")
    steps = [(b, tomllib.loads(b)) for b in blocks]
    first_verify = next(i for i, (_, d) in enumerate(steps) if d["kind"].startswith("verify"))
    calibration = [b for b, _ in steps[:first_verify]]
    last_z = next(i for i, b in enumerate(calibration) if '"face-pass2"' in b and '"+z"' in b)
    z = calibration.pop(last_z)
    done = max(i for i, b in enumerate(calibration) if '"face-pass2"' in b) + 1
    calibration.insert(done, z)
    level = next(b for b, d in steps if d.get("name") == "level")
    tail = [b for b, d in steps if d["kind"] in ("save", "read_back")]
    path = tmp_path / "level-after-last-face.toml"
    path.write_text("\n[[steps]]\n".join([head, *calibration, level, *tail]), encoding="utf-8")
    return path


async def test_level_verification_waits_for_the_filter_after_the_last_calibration(tmp_path):
    plan, _ = compile_recipe(level_right_after_the_last_face(tmp_path))
    kinds = [type(s).__name__ for s in plan.steps]
    i = len(kinds) - 1 - kinds[::-1].index("Calibrate")
    assert kinds[i + 1:i + 3] in (["VerifyPose", "Save"], ["Checkpoint", "VerifyPose"]), kinds[i:]
    settings = BaySettings(units=2, speed=SPEED, seed=1, serials=SERIALS, modbus_port=0, ideal_fixture=True)
    async with SimBay(settings) as bay:
        ep = bay.endpoints()
        endpoints = BayEndpoints(f"tcp://127.0.0.1:{ep['modbus']['port']}", [u["port"] for u in ep["units"]],
                                 SERIALS)
        result = await run_plate(plan, endpoints, StationInfo(operator="pytest"), tmp_path, time_scale=SPEED,
                                  clock=bay.clock, fixture=FixtureUse())  # about the filter: an ideal fixture
    run = read_run(result.mcap_path)
    for slot in result.report.slots:
        rec = unit_recording(run, slot.serial)
        last_cal = max(w.last_tick for w in rec.windows if w.kind == "calibrate")
        level = next(w for w in rec.windows if w.kind == "verify_pose" and w.name == "level")
        assert level.first_tick - last_cal >= MIN_SETTLE_S * TICK_HZ
        # the filter's angles agree with the calibrated accelerometer's over the window: no transient left
        s = rec.samples[(rec.samples["tick"] >= level.first_tick) & (rec.samples["tick"] <= level.last_tick)]
        accel = np.array([s["ax"].mean(), s["ay"].mean(), s["az"].mean()], dtype=float)
        pose = Rotation.from_euler("XY", level.pose, degrees=True)
        from_accel = calib.roll_pitch(accel) - calib.expected_roll_pitch(pose)
        errs = {m.name: m.value for m in slot.measurements}
        filt = np.array([errs["verify.level.roll_err"], errs["verify.level.pitch_err"]])
        np.testing.assert_allclose(filt, from_accel, atol=0.02)
        assert np.all(np.abs(filt) < 0.04), (slot.serial, filt)
        assert slot.outcome == "PASS", (slot.serial, slot.failure_code, slot.failure_message)
