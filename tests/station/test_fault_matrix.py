"""The fault matrix (issue 10): one fault at each of 10 points of the standard recipe, against a separate
`station-sim` process with 2 units, every fault injected from outside the station (a raw Modbus master, a cut
Modbus link, a tap on each unit's wire, signals). After each run, from the wire and the store: the gimbal's
final state, every unit's RAM and NVM, one record per unit with its outcome and code, no process left.

FAULT_MATRIX_TABLE=FILE appends each case's row of the table in docs/operations.md ("Fault matrix")."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.db.tcp_proxy import TcpProxy
from tests.station.faultkit import (
    BIN,
    CALIBRATE,
    GET_CAL,
    REBOOT,
    SAVE,
    Sim,
    UnitTap,
    cal_get,
    frame,
    group,
    kill_group,
    records,
    wait_for,
)
from tests.station.plate import STANDARD, ideal_model_file
from tests.station.simproc import OutsideMaster

pytestmark = pytest.mark.timeout(300)
SPEED = "10"
BAD_PARAMETER, ESTOP = 8, 5


@dataclass
class Bench:
    sim: Sim
    master: OutsideMaster  # straight to the simulator: what the drives themselves say
    link: TcpProxy  # the station's Modbus link, to cut
    taps: list[UnitTap]
    data: Path
    p: subprocess.Popen | None = None
    halted: dict | None = None


# --- faults --------------------------------------------------------------------------------------------------

def estop(b: Bench) -> None:
    for axis in ("outer", "inner"):
        b.master.command(axis, "estop")  # mbpoll -r 11 ... 4
    b.halted = b.master.read_all()  # where it stopped: it must not move from there


def alarm(b: Bench) -> None:
    # an undefined command bit: the drive latches BAD_PARAMETER (8) and stops; the only alarm a master can raise
    b.master.clients["outer"].write_single_register(10, 128)


def gimbal_drop(b: Bench) -> None:
    b.link.down()  # cut, and refuse reconnects


def unit_drop(b: Bench) -> None:
    b.taps[0].cut()


def unit_reset(b: Bench) -> None:
    b.taps[0].inject(frame(REBOOT, 0xEE))  # the unit reboots: RAM from NVM, deaf while it boots


def sigint(b: Bench) -> None:
    os.killpg(b.p.pid, signal.SIGINT)  # a terminal's Ctrl-C reaches the whole group


def sigkill(b: Bench) -> None:
    os.kill(b.p.pid, signal.SIGKILL)  # the station only, as the OOM killer would


# --- points: each waits (on the wire) until the run is there, then calls the fault -------------------------

def calibrates(n: int, delay: float = 0.05) -> Callable:
    def at(b: Bench, fault) -> None:
        wait_for(lambda: b.taps[0].count(CALIBRATE) >= n, 120, f"CALIBRATE #{n}", b.p)
        time.sleep(delay)
        fault(b)
    return at


def turning(b: Bench, fault) -> None:
    def on_the_turn():
        r = b.master.read("outer")
        return r.bit("MOVING") and abs(r.encoder_mdeg) > 60_000
    wait_for(on_the_turn, 120, "the x turn", b.p)
    fault(b)


def verify_pose(b: Bench, fault) -> None:
    wait_for(lambda: b.taps[0].count(CALIBRATE) >= 16, 120, "the last face", b.p)

    def at_pose():  # at rest with one axis at +-30 deg (mod 360): roll_p30, roll_m30, ...
        rs = b.master.read_all().values()
        near = [abs(abs((r.encoder_mdeg + 180_000) % 360_000 - 180_000) - 30_000) < 500 for r in rs]
        return any(near) and not any(r.bit("MOVING") for r in rs)
    wait_for(at_pose, 120, "a verification pose", b.p)
    time.sleep(0.05)
    fault(b)


def on_command(ftype: int, after: int | None = None) -> Callable:
    """The fault strikes in the tap, just before the first `ftype` command (after an `after` one) reaches the
    unit."""
    def arm(b: Bench, fault) -> None:
        def pred(log):
            types = [t for _, t in log]
            return types[-1] == ftype and (after is None or after in types[:-1])
        b.taps[0].before(pred, lambda _tap: fault(b))
        wait_for(lambda: b.p.poll() is not None, 180, "the station to end")
    return arm


def preflight(b: Bench, fault) -> None:
    pass  # the fault is in place before the station starts


POINTS = {"preflight": preflight, "gyro-bias": calibrates(1), "x turn": turning, "pass 1": calibrates(6),
          "pass 2": calibrates(13), "verify pose": verify_pose, "save": on_command(SAVE),
          "read-back": on_command(GET_CAL, after=SAVE)}


@dataclass
class Case:
    fault: Callable
    point: str
    outcomes: tuple[tuple[str, str | None], tuple[str, str | None]]  # unit 1 (the tapped one), unit 2
    gimbal: str  # "estop" / "alarm": latched where it stopped; "parked": at 0, 0; "rest": stopped anywhere
    saved: tuple[bool, bool] = (False, False)  # the unit's NVM holds a new calibration


PARKED_PASS = "parked", (False, True)  # the other unit went on, passed and was saved; the gimbal parked after
CASES = {
    "unit-drop@preflight": Case(unit_drop, "preflight", (("ERROR", "UNIT_ERROR"), ("PASS", None)), *PARKED_PASS),
    "unit-reset@gyro-bias": Case(unit_reset, "gyro-bias", (("ERROR", "UNIT_REBOOTED"), ("PASS", None)),
                                 *PARKED_PASS),
    "estop@x-turn": Case(estop, "x turn", (("ABORTED", "ESTOP"),) * 2, "estop"),
    "sigint@pass-1": Case(sigint, "pass 1", (("ABORTED", "ABORTED"),) * 2, "parked"),
    "gimbal-drop@pass-1": Case(gimbal_drop, "pass 1", (("ERROR", "GIMBAL_LINK"),) * 2, "rest"),
    "alarm@pass-2": Case(alarm, "pass 2", (("ERROR", "GIMBAL_BAD_PARAMETER"),) * 2, "alarm"),
    "sigkill@pass-2": Case(sigkill, "pass 2", (("INTERRUPTED", "STATION_STOPPED"),) * 2, "rest"),
    "estop@verify-pose": Case(estop, "verify pose", (("ABORTED", "ESTOP"),) * 2, "estop"),
    "unit-reset@save": Case(unit_reset, "save", (("ERROR", "UNIT_REBOOTED"), ("PASS", None)), *PARKED_PASS),
    # the first unit's NVM holds its new calibration (SAVE went through) but it was never read back: ERROR
    "unit-drop@read-back": Case(unit_drop, "read-back", (("ERROR", "LINK_LOST"), ("PASS", None)), "parked",
                                (True, True)),
}


def station_run(b: Bench, *extra: str) -> subprocess.Popen:
    """`station run` through the taps and the cuttable link; the operator has scanned every unit."""
    units = [a for t in b.taps for a in ("--unit", t.url)]
    serials = [a for s in b.sim.serials for a in ("--serial", s)]
    with open(b.data.parent / "stderr", "ab") as err:
        return subprocess.Popen([str(BIN / "station"), "run", "--recipe", str(STANDARD), "--speed", SPEED,
                                 "--gimbal", f"tcp://127.0.0.1:{b.link.port}", *units, "--json",
                                 "--fixture-model", ideal_model_file(),
                                 "--data-dir", str(b.data), *(extra or serials)],
                                stdout=subprocess.DEVNULL, stderr=err, start_new_session=True)


def gimbal_state(b: Bench) -> str:
    regs = b.master.read_all()
    moving = any(r.bit("MOVING") for r in regs.values())
    alarms = {r.alarm for r in regs.values() if r.bit("ALARM")}
    where = "/".join(f"{r.encoder_mdeg / 1000:g}" for r in regs.values())
    return f"{'moving' if moving else 'still'} at {where} deg" + (f", latched {sorted(alarms)}" if alarms else "")


def table_row(name: str, case: Case, gimbal: str, cals: list, nvm0: list, outcomes: list, orphans: list) -> str:
    units = " ; ".join(f"{'RAM=NVM' if c['active'] == c['stored'] else 'RAM CHANGED'}, "
                       f"NVM {'new' if c['stored'] != n else 'as before'}" for c, n in zip(cals, nvm0, strict=True))
    recs = " ; ".join(f"{o} {c or ''}".strip() for o, c in outcomes)
    return f"| {name.split('@')[0]} | {case.point} | {gimbal} | {units} | {recs} | {len(orphans)} |"


@pytest.mark.parametrize("name", list(CASES))
def test_fault(name, tmp_path):
    case = CASES[name]
    sim = Sim(2, SPEED)
    link = TcpProxy((sim.host, sim.port))
    link.up()
    b = Bench(sim, OutsideMaster(sim.host, sim.port), link, [UnitTap(p) for p in sim.ports], tmp_path / "data")
    try:
        nvm0 = [cal_get(p, SPEED)["stored"] for p in sim.ports]
        if case.point == "preflight":
            case.fault(b)
        b.p = station_run(b)
        POINTS[case.point](b, case.fault)
        b.p.wait(120)
        deadline = time.monotonic() + 30  # its children notice its end by themselves
        while (orphans := group(b.p.pid)) and time.monotonic() < deadline:
            time.sleep(0.1)
        if case.fault is sigkill:  # the next start records the attempt; a serial it refuses ends it right after
            again = station_run(b, "--serial", "bad serial!")
            assert again.wait(120) == 2
            kill_group(again)
        err = (tmp_path / "stderr").read_text()
        for t in b.taps:
            t.close()
        regs = b.master.read_all()
        cals = [cal_get(p, SPEED) for p in sim.ports]
        got = {s: (o, c) for s, o, c in records(b.data)}
        row = table_row(name, case, gimbal_state(b), cals, nvm0, [got.get(s, ("none", None)) for s in sim.serials],
                        orphans)
        print(row)
        if table := os.environ.get("FAULT_MATRIX_TABLE"):
            with open(table, "a") as f:
                f.write(row + "\n")

        assert "Traceback" not in err, err[-3000:]
        assert orphans == [], orphans
        assert len(records(b.data)) == 2 and set(got) == set(sim.serials), got
        for serial, want in zip(sim.serials, case.outcomes, strict=True):
            o, c = got[serial]
            assert (o, c) == want, (serial, got[serial], err[-2000:])
        for c, n, saved in zip(cals, nvm0, case.saved, strict=True):
            assert c["active"] == c["stored"], c  # no unit is left with its RAM changed
            assert (c["stored"] != n) == saved, (c, n)
        assert not any(r.bit("MOVING") for r in regs.values()), regs
        if case.gimbal in ("estop", "alarm"):
            code = ESTOP if case.gimbal == "estop" else BAD_PARAMETER
            assert all(r.alarm == code and r.bit("ALARM") for a, r in regs.items()
                       if case.gimbal == "estop" or a == "outer"), regs
        else:
            assert not any(r.bit("ALARM") for r in regs.values()), regs
        if b.halted is not None:
            assert {a: r.encoder_mdeg for a, r in regs.items()} == \
                {a: r.encoder_mdeg for a, r in b.halted.items()}, (b.halted, regs)
        if case.gimbal == "parked":
            assert all(r.encoder_mdeg % 360_000 == 0 for r in regs.values()), regs
    finally:
        if b.p is not None:
            kill_group(b.p)
        for t in b.taps:
            t.close()
        b.master.close()
        link.close()
        sim.stop()
