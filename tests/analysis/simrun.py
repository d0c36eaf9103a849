"""Drive simulated units through the whole procedure, a few verification poses and one verification turn,
and collect what the engine would record for each: samples with ticks, windows, calibrations, link counts.

The capture windows come from a spy on the simulated firmware (simulation only): its capture starts at the
tick after the command arrives, which the host cannot see exactly because the simulator feeds samples in
blocks and the stream sends whole frames. With the exact window the host's estimates use the same samples
as the firmware's."""

from __future__ import annotations

import asyncio

import numpy as np

from fixtures.bay import BaySettings, SimBay
from fixtures.unit.procedure import CAPTURE_SAMPLES
from station.analysis import UnitRecording, Window
from station.protocol.messages import (
    FACES,
    TICK_HZ,
    CalData,
    CalResult,
    Cmd,
    Content,
    Status,
    StreamStart,
)
from tests.simclient import FACE_POSES, UnitClient, pumped_sleep

CONTENT = Content.RAW | Content.CAL | Content.EULER
VERIFY_POSES = {"level": (0.0, 0.0), "roll+30": (30.0, 0.0), "pitch-20": (0.0, -20.0), "upside": (180.0, 0.0)}
VERIFY_TURN = ("turn-x", "x", 360.0)
STEPS: list[tuple[str, str | None, tuple[float, float] | None]] = [
    ("gyro-bias", None, None), ("gyro-scale-start", None, None),
    ("turn-x", None, (360.0, 0.0)), ("turn-y", None, (360.0, 360.0)),
    *[("face-pass1", f, FACE_POSES[f]) for f in FACES],
    *[("face-pass2", f, FACE_POSES[f]) for f in FACES],
]


def spy_capture_starts(unit) -> list[int]:
    """Record the firmware's capture start tick for every accepted calibration command."""
    fw, starts = unit.firmware, []
    orig = fw._cmd_calibrate

    def spy(frame):
        out = orig(frame)
        if fw.capture is not None:
            starts.append(fw.capture.start_tick)
        return out

    fw._cmd_calibrate = spy
    return starts


async def move(bay, clients, outer: float, inner: float, velocity: float = 120.0, settle: float = 0.5) -> None:
    """simclient.move, but reading the ports meanwhile: a streaming unit would overflow its pty otherwise."""
    g = bay.gimbal
    for axis in (g.outer, g.inner):
        axis.enable()
    assert g.outer.start(outer, velocity) and g.inner.start(inner, velocity)
    end = max(g.outer.motion_end, g.inner.motion_end)
    await pumped_sleep(bay, clients, end - bay.clock.now() + settle)


def last_tick(c: UnitClient) -> int:
    return int(c.blocks[-1].ticks[-1]) if c.blocks else -1


async def clock_ticks(bay, clients, timeout: float = 60.0) -> list[int]:
    """Each unit's tick for the clock's now, once its samples up to there have arrived. Windows are taken from
    the clock, not from what has arrived, because a loaded machine lets the world (and the stream) lag."""
    ticks = [int(bay.clock.now() * TICK_HZ) - u._tick0 for u in bay.units]
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    # the stream sends whole frames of 10 samples: the last few ticks may wait for the next frame
    while any(last_tick(c) < t - 10 for c, t in zip(clients, ticks, strict=True)):
        assert loop.time() < deadline, "the stream stopped"
        for c in clients:
            c.pump()
        await asyncio.sleep(0.005)
    return [min(t, last_tick(c)) for c, t in zip(clients, ticks, strict=True)]


def samples_of(c: UnitClient) -> np.ndarray:
    ticks = np.concatenate([b.ticks for b in c.blocks])
    recs = np.concatenate([b.records for b in c.blocks])
    dt = np.dtype([("tick", np.int64), *[(n, recs.dtype[n]) for n in recs.dtype.names]])
    out = np.zeros(len(recs), dtype=dt)
    out["tick"] = ticks
    for n in recs.dtype.names:
        out[n] = recs[n]
    return out


async def request(c: UnitClient, cmd: int, payload: bytes = b"", tries: int = 4):
    """A command whose answer may be lost: on a loaded machine the world catches up in blocks of up to
    1000 samples, more than a pty holds, and the answer drops with the samples. Only idempotent commands
    are retried (a repeated CALIBRATE answers BUSY, which means the same: the capture runs)."""
    for attempt in range(tries):
        try:
            return await c.request(cmd, payload, timeout=2.0)
        except TimeoutError:
            if attempt == tries - 1:
                raise


async def calibrate(bay, c: UnitClient) -> int:
    """The command's result: its event, or the status' last result if the event was lost the same way."""
    n = len(c.events)
    await request(c, Cmd.CALIBRATE)
    end = bay.clock.now() + 2.0 * CAPTURE_SAMPLES / TICK_HZ
    while len(c.events) <= n:
        if bay.clock.now() > end:
            st = Status.unpack((await request(c, Cmd.STATUS)).payload)
            if st.last_result != CalResult.PENDING:
                return int(st.last_result)
            end = bay.clock.now() + 0.5
        c.pump()
        await asyncio.sleep(0.005)
    return int(c.events[n].result)


async def _calibrate(bay, clients, starts, windows, phase, face):
    results = await asyncio.gather(*(calibrate(bay, c) for c in clients))
    for i, r in enumerate(results):
        first = starts[i][-1]
        windows[i].append(Window("calibrate", first, first + CAPTURE_SAMPLES - 1, phase=phase, face=face,
                                 result=r))
    return results


async def run_station(units: int = 2, speed: float = 40, seed: int = 21, defects: dict | None = None,
                      save: bool = True, steps=STEPS) -> tuple[list[UnitRecording], list[dict]]:
    """The recordings of every unit and the simulator's truth for each."""
    # about the analysis, not the fixture: the ideal one (exact axes, a level base)
    settings = BaySettings(units=units, speed=speed, seed=seed, defects=defects or {}, ideal_fixture=True)
    async with SimBay(settings) as bay:
        clients = [UnitClient(u.port.path) for u in bay.units]
        starts = [spy_capture_starts(u) for u in bay.units]
        windows: list[list[Window]] = [[] for _ in clients]
        await bay.clock.sleep(0.3)
        previous = [CalData.unpack((await request(c, Cmd.GET_CAL, b"\x01")).payload).values for c in clients]
        # every port at once: a port nobody reads while another waits for its answer overflows its pty
        await asyncio.gather(*(request(c, Cmd.STREAM_START, StreamStart(500, CONTENT).pack()) for c in clients))
        await pumped_sleep(bay, clients, 0.5)
        for phase, face, pose in steps:
            if pose is not None:
                await move(bay, clients, *pose)
            await _calibrate(bay, clients, starts, windows, phase, face)
        for name, pose in VERIFY_POSES.items():
            await move(bay, clients, *pose)
            firsts = await clock_ticks(bay, clients)
            await pumped_sleep(bay, clients, 1.0)
            for i, last in enumerate(await clock_ticks(bay, clients)):
                windows[i].append(Window("verify_pose", firsts[i] + 1, last, name=name, pose=pose))
        await move(bay, clients, 0.0, 0.0)
        firsts = await clock_ticks(bay, clients)  # at rest: the turn starts after these
        name, axis, degrees = VERIFY_TURN
        await move(bay, clients, degrees, 0.0)
        for i, last in enumerate(await clock_ticks(bay, clients)):
            windows[i].append(Window("verify_turn", firsts[i], last, name=name, axis=axis, degrees=degrees))
        await asyncio.gather(*(request(c, Cmd.STREAM_STOP) for c in clients))
        await pumped_sleep(bay, clients, 0.2)
        recs = []
        for i, c in enumerate(clients):
            unit_cal = {k: list(v) for k, v in (await c.get_cal(0)).values.items()}
            stored = None
            if save and all(w.result == CalResult.OK for w in windows[i] if w.kind == "calibrate"):
                await c.request(Cmd.SAVE)
                stored = {k: list(v) for k, v in (await c.get_cal(1)).values.items()}
            s = samples_of(c)
            span = int(s["tick"][-1] - s["tick"][0] + 1)
            link = {"frames": len(c.blocks), "crc_errors": c.parser.crc_errors, "gaps": span - len(s),
                    "expected": span}
            recs.append(UnitRecording(bay.units[i].serial, s, windows[i], unit_cal, stored,
                                      {k: list(v) for k, v in previous[i].items()}, link))
            c.close()
        return recs, [bay.truth(u.serial) for u in bay.units]
