"""The paced reads of a streaming link: one timer on a grid shared by every link of the loop reads them all in
one wake-up, empty reads included; a link leaves the pacer when it must be read as soon as bytes come, and a
device gone while paced is still seen at once."""

from __future__ import annotations

import asyncio
import os
import pty
import tty

import numpy as np
import pytest

from station.devices.read_pacer import ReadPacer, pacer
from station.devices.unit_link import STREAM_READ_S, UnitLink
from station.protocol.framing import encode_frame
from station.protocol.messages import Event
from station.protocol.samples import SampleBlock, sample_dtype

pytestmark = pytest.mark.timeout(30)


class _Link:
    def __init__(self, log: list, pacer: ReadPacer, stay: int = 1000) -> None:
        self.log, self.pacer, self.stay = log, pacer, stay

    def _paced_read(self) -> bool:
        self.log.append((self, self.pacer.ticks))
        self.stay -= 1
        return self.stay > 0


async def test_links_added_apart_are_read_in_one_tick_on_the_grid() -> None:
    loop = asyncio.get_running_loop()
    p, log = ReadPacer(loop, 0.02), []
    a, b = _Link(log, p), _Link(log, p, stay=2)
    p.add(a)
    await asyncio.sleep(0.007)
    p.add(b)
    t_b = p.ticks
    await asyncio.sleep(0.1)
    times: dict[int, list] = {}
    for link, t in log:
        times.setdefault(t, []).append(link)
    after = sorted(t for t in times if t > t_b)
    assert [times[t] for t in after[:2]] == [[a, b], [a, b]]  # one callback read both, in the order they joined
    assert all(times[t] == [a] for t in after[2:]) and b not in p and a in p  # b left when it said so
    assert p._timer is not None and p._timer.when() > loop.time() - 0.02
    assert p._timer.when() / 0.02 == pytest.approx(round(p._timer.when() / 0.02), abs=1e-6)  # on the grid
    p.discard(a)
    n = len(log)
    await asyncio.sleep(0.05)
    assert len(log) == n  # no link, no reads
    assert pacer(loop, 0.02) is pacer(loop, 0.02)


def _frames(first: int, n: int) -> bytes:
    recs = np.zeros(10, dtype=sample_dtype(7))
    return b"".join(encode_frame(Event.SAMPLES, 0, SampleBlock(first + 10 * i, 1, 7, recs).pack()) for i in range(n))


async def _until(cond) -> None:
    while not cond():
        await asyncio.sleep(0.01)


async def _links(n: int) -> tuple[list[int], list[UnitLink]]:
    masters, links = [], []
    for _ in range(n):
        m, s = pty.openpty()
        tty.setraw(m)
        masters.append(m)
        link = UnitLink(os.ttyname(s))
        os.close(s)
        await link.open()
        link.streaming = True  # as after STREAM_START's answer: only the stream flows
        links.append(link)
    return masters, links


async def test_streaming_links_are_paced_together_and_keep_every_sample() -> None:
    masters, links = await _links(2)
    seen: list[tuple[int, int]] = []
    p = pacer(asyncio.get_running_loop(), STREAM_READ_S)
    try:
        for i, link in enumerate(links):
            read = link._paced_read

            def spy(i=i, read=read) -> bool:
                seen.append((i, p.ticks))
                return read()
            link._paced_read = spy  # type: ignore[method-assign]
        for k in range(5):  # a write every 100 ms: most paced reads find nothing
            for m in masters:
                os.write(m, _frames(20 * k, 2))
            await asyncio.sleep(0.1)
        await asyncio.wait_for(_until(lambda: all(link.samples.records == 100 for link in links)), 2.0)
        for link in links:
            s = link.link_stats()
            assert s["sample_gaps"] == 0 and s["paced_reads"] >= 10 and link.link_ok
        by_time: dict[int, list[int]] = {}
        for i, t in seen:
            by_time.setdefault(t, []).append(i)
        both = [v for t, v in sorted(by_time.items()) if t >= min(t for i, t in seen if i == 1)]
        assert len(both) >= 10 and all(v == [0, 1] for v in both)  # one wake-up read both links
        assert p._timer is not None and p._timer.when() / STREAM_READ_S == pytest.approx(
            round(p._timer.when() / STREAM_READ_S), abs=1e-6)  # on the grid of the loop's clock
    finally:
        for link in links:
            await link.close()
        for m in masters:
            os.close(m)


async def test_a_device_gone_while_paced_fails_the_port_at_once() -> None:
    masters, links = await _links(1)
    link = links[0]
    try:
        os.write(masters[0], _frames(0, 1))
        await asyncio.sleep(0.1)
        assert link.link_stats()["paced_reads"] > 0 and link.link_ok
        os.close(masters[0])  # the device goes: the next read fails, though nothing woke the reader
        await asyncio.wait_for(link.link_lost.wait(), 0.5)
        assert link.link_reason.startswith("port failed") and not link.streaming
    finally:
        await link.close()
