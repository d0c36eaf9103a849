"""The fixture model's math (station/calib/fixture.py, fixture_fit.py) against an independent generator:
poses and readings are composed here with scipy's Rotation, never with the functions under test."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from station.calib import StaticCapture, estimate_accel_bias_scale, estimate_gravity_matrix
from station.calib.fixture import FixtureModel, case_gravity_targets, estimate_case_gravity_matrix
from station.calib.fixture_fit import RefCapture, characterise, in_gauge, predict

SIGMA_G = 1.5e-4  # a 2 s capture's mean: 300 ug/rtHz over 250 Hz, 1000 samples
FACE_POSES = {"+z": (0, 0), "-z": (180, 0), "+y": (90, 0), "-y": (-90, 0), "+x": (0, -90), "-x": (0, 90)}
# the characterisation's poses: a grid of both axes (every face, each with its reversal), and three obliques
CHAR_POSES = [(o, i) for o in (0, 90, 180, 270) for i in (0, 90, 180, 270)] + [(45, 45), (135, -45), (-45, 135)]


def _rv(rng, max_deg):
    axis = rng.normal(size=3)
    return axis / np.linalg.norm(axis) * rng.uniform(0.0, max_deg)


def draw_truth(seed, slots=8):
    rng = np.random.default_rng(seed)
    return {"level": rng.uniform(-0.2, 0.2, 2), "offsets": rng.uniform(-0.1, 0.1, 2),
            "nonorth": rng.uniform(-0.05, 0.05), "mounts": {s: _rv(rng, 0.5) for s in range(slots)},
            "chip": _rv(rng, 0.5)}


def case_rotation(t, slot, outer, inner, seat=0.0):
    """The generator: R = Ry(ly)·Rx(lx) · Rx(o + δo) · Rz(γ) · Ry(i + δi) · M · Rz(seat), via scipy."""
    return (Rotation.from_euler("xy", t["level"], degrees=True)
            * Rotation.from_euler("x", outer + t["offsets"][0], degrees=True)
            * Rotation.from_euler("z", t["nonorth"], degrees=True)
            * Rotation.from_euler("y", inner + t["offsets"][1], degrees=True)
            * Rotation.from_rotvec(np.radians(t["mounts"][slot]))
            * Rotation.from_euler("z", seat, degrees=True))


def as_model(t):
    return FixtureModel(*t["level"], *t["offsets"], t["nonorth"], {s: tuple(m) for s, m in t["mounts"].items()})


def ref_captures(t, rng, seats=(0.0, 180.0), poses=CHAR_POSES, slots=None):
    caps = []
    for slot in t["mounts"] if slots is None else slots:
        for seat in seats:
            for o, i in poses:
                r = case_rotation(t, slot, o, i, seat) * Rotation.from_rotvec(np.radians(t["chip"]))
                a = r.inv().apply([0.0, 0.0, -1.0]) + rng.normal(0.0, SIGMA_G, 3)
                caps.append(RefCapture(slot, o, i, a, SIGMA_G, seat, "REF1"))
    return caps


@pytest.mark.parametrize("seed", [3, 17, 29])
def test_model_matches_an_independent_composition(seed):
    t = draw_truth(seed)
    rng = np.random.default_rng(seed + 1000)
    m = as_model(t)
    for _ in range(20):
        o, i = rng.uniform(-400, 400, 2)
        slot = int(rng.integers(0, 8))
        np.testing.assert_allclose(m.case_rotation(slot, o, i), case_rotation(t, slot, o, i).as_matrix(),
                                   atol=1e-12)
    many = rng.uniform(-180, 180, (50, 2))
    want = [case_rotation(t, 2, o, i).inv().apply([0, 0, -1.0]) for o, i in many]
    np.testing.assert_allclose(m.gravity_case(2, many[:, 0], many[:, 1]), want, atol=1e-12)


@pytest.mark.parametrize("slot", [None, 5])
def test_commands_put_gravity_where_the_ideal_gimbal_would(slot):
    t = draw_truth(7)
    m = as_model(t)
    plate = Rotation.from_rotvec(np.radians(t["mounts"][0])).inv()
    for o, i in [*FACE_POSES.values(), (30, 0), (0, -30), (30, 30), (360, -360), (-90, 30)]:
        def gravity(oc, ic):
            frame = case_rotation(t, slot, oc, ic) if slot is not None else case_rotation(t, 0, oc, ic) * plate
            return frame.inv().apply([0, 0, -1.0])

        oc, ic = m.command(o, i, slot)
        want = (Rotation.from_euler("x", o, degrees=True) * Rotation.from_euler("y", i, degrees=True)
                ).inv().apply([0, 0, -1.0])
        assert abs(oc - o) < 1.0 and abs(ic - i) < 1.0  # the nearby solution, not another branch
        if abs(want[1]) > 0.999:
            # +-y up: gravity lies along the inner axis, which then cannot move it; the outer axis does what
            # it can (no small turn of it does better) and a tilt of up to level y + nonorth + mount stays
            err = np.linalg.norm(gravity(oc, ic) - want)
            assert err < np.radians(0.8)
            assert all(np.linalg.norm(gravity(oc + d, ic) - want) > err for d in (-1e-3, 1e-3))
        else:
            np.testing.assert_allclose(gravity(oc, ic), want, atol=1e-10)


def test_in_gauge_changes_no_reading():
    t = draw_truth(11)
    true_model = as_model(t)
    g_model, g_refs = in_gauge(true_model, {"REF1": t["chip"]})
    assert g_model.level_x_deg == 0.0 and abs(g_refs["REF1"][2]) < 1e-12
    assert abs(np.mean([v[1] for v in g_model.mounts_deg.values()])) < 1e-12
    caps = ref_captures(t, np.random.default_rng(0), poses=CHAR_POSES[:6], slots=[0, 3])
    before = predict(true_model, {"REF1": t["chip"]}, caps)
    np.testing.assert_allclose(predict(g_model, g_refs, caps), before, atol=1e-12)


def _truth_in_gauge(t):
    g_model, g_refs = in_gauge(as_model(t), {"REF1": t["chip"]})
    out = {"level_y": g_model.level_y_deg, "outer_offset": g_model.outer_offset_deg,
           "inner_offset": g_model.inner_offset_deg, "nonorth": g_model.nonorth_deg}
    for s, v in g_model.mounts_deg.items():
        out.update({f"mount.{s}.{a}": v[k] for k, a in enumerate("xyz")})
    out.update({f"ref.REF1.{a}": g_refs["REF1"][k] for k, a in enumerate("xy")})
    return out


# Fixed seeds, none used while writing the code. Each fit has 30 parameters, so about 8 % of seeds put one of
# them beyond 3 of its sigmas by chance (seed 42: mount.2.x at -2.9996 sigma); over 14 other seeds the z-scores'
# rms was 0.8 to 1.4 per kind of parameter, i.e. the sigmas are honest.
@pytest.mark.parametrize("seed", [41, 43, 1001])
def test_characterisation_recovers_the_fixture(seed):
    t = draw_truth(seed)
    fit = characterise(ref_captures(t, np.random.default_rng(seed + 7)))
    truth = _truth_in_gauge(t)
    assert set(fit.parameters) == set(truth)
    for name, want in truth.items():
        est = fit.parameters[name]
        err = float(est.value) - want
        assert abs(err) < 0.01, (name, err)
        assert abs(err) < 3 * float(est.sigma), (name, err, float(est.sigma))
    assert set(fit.unobservable) == {"level_x", "ref.REF1.z"}
    assert 0.7 < fit.chi2 / fit.dof < 1.3  # the sigmas are honest
    # the fit's model predicts the true case orientation of every slot at every face
    g_model, _ = in_gauge(as_model(t), {"REF1": t["chip"]})
    for slot in range(8):
        for pose in FACE_POSES.values():
            d = Rotation.from_matrix(fit.model.case_rotation(slot, *pose).T @ g_model.case_rotation(slot, *pose))
            assert np.degrees(d.magnitude()) < 0.01


def test_without_reseat_the_reference_units_tilt_is_reported_unobservable():
    t = draw_truth(5)
    fit = characterise(ref_captures(t, np.random.default_rng(1), seats=(0.0,)))
    # the unit's own tilt about x rides with every slot's mounting about x, its tilt about y with the inner
    # offset (the slots' y mountings are the datum's): none of them is reported, each says why
    flagged = {"inner_offset", "ref.REF1.x", "ref.REF1.y", *(f"mount.{s}.x" for s in range(8))}
    assert flagged <= set(fit.unobservable)
    assert not flagged & set(fit.parameters)
    truth = _truth_in_gauge(t)
    for name in ("level_y", "outer_offset", "nonorth", *(f"mount.{s}.z" for s in range(8))):
        assert abs(float(fit.parameters[name].value) - truth[name]) < 0.01, name


def test_level_only_captures_fix_almost_nothing():
    t = draw_truth(6)
    fit = characterise(ref_captures(t, np.random.default_rng(2), poses=[(0, 0), (180, 180)], slots=[0]))
    assert "nonorth" in fit.unobservable and "mount.0.z" in fit.unobservable
    assert "level_x" in fit.unobservable


def _face_capture(a_to_raw, bias, gravity, rng, noise, n=1000):
    raw = gravity @ a_to_raw.T + bias + noise * rng.normal(0.0, 300e-6 * np.sqrt(250.0), (n, 3))
    return StaticCapture(np.arange(n) / 500.0, raw, np.zeros((n, 2)))


def _level_tilt_deg(g, bs, a_to_raw, bias):
    """How far from level the case reads, calibrated with (bs, g), when the case is truly level."""
    read = g @ ((a_to_raw @ [0.0, 0.0, -1.0] + bias - bs.bias.value) / bs.scale.value)
    return float(np.degrees(np.arccos(-read[2] / np.linalg.norm(read))))


@pytest.mark.parametrize(("seed", "noise"), [(1, 0.0), (2, 0.0), (3, 1.0), (4, 1.0)])
def test_case_frame_gravity_matrix(seed, noise):
    rng = np.random.default_rng(seed)
    t = draw_truth(seed + 50)
    m, slot = as_model(t), 4
    chip = Rotation.from_rotvec(np.radians(_rv(rng, 2.0)))
    cross = rng.uniform(-0.005, 0.005, (3, 3))
    np.fill_diagonal(cross, 0.0)
    scale = 1.0 + rng.normal(0.0, 0.01, 3)
    a_to_raw = np.diag(scale) @ (np.eye(3) + cross) @ chip.inv().as_matrix()
    bias = rng.normal(0.0, 0.03, 3)
    # poses commanded through the model for the plate, as the station will for a plate of units: what is
    # left is the slot's own mounting, which the case-frame matrix takes out and the nominal one does not
    poses = {f: m.command(*p) for f, p in FACE_POSES.items()}

    def faces():
        return {f: _face_capture(a_to_raw, bias, case_rotation(t, slot, *p).inv().apply([0, 0, -1.0]), rng, noise)
                for f, p in poses.items()}
    bs = estimate_accel_bias_scale(faces())
    pass2 = faces()
    gm = estimate_case_gravity_matrix(pass2, bs, case_gravity_targets(m, slot, poses))
    k_case = np.linalg.inv(a_to_raw)  # bias-removed raw -> gravity in the case
    k_err = np.abs(gm.G @ np.diag(1.0 / bs.scale.value) - k_case)
    tilt = _level_tilt_deg(gm.G, bs, a_to_raw, bias)
    if noise == 0.0:
        # exact but for pass 1's bias: (up + down) / 2 is off where the faces are not exactly opposite
        assert np.max(k_err) < 1e-4 and tilt < 0.002
        nominal = estimate_gravity_matrix(pass2, bs)  # the face vectors: learns the slot's mounting too
        mount_tilt = np.degrees(np.hypot(*np.radians(t["mounts"][slot][:2])))
        assert abs(_level_tilt_deg(nominal.G, bs, a_to_raw, bias) - mount_tilt) < 0.005
    else:
        assert np.all(k_err < 4 * gm.sigma + 1e-4)
        assert tilt < 4 * float(gm.tilt_deg.sigma)
