"""The document bus: a bounded subscriber drops only event pages, never a start, descriptor or stop, keeps the
order of what it keeps, and the bus closes whatever the queues hold."""

from __future__ import annotations

import asyncio

import pytest

from station.engine.documents import Descriptor, DocumentBus, EventPage, Start, Stop


def run_docs(pages_per_stream: int = 20) -> list:
    """A run's documents as the engine emits them: start, then per stream a descriptor before its pages (a new
    descriptor may appear mid-run, as a unit's do), then stop."""
    docs: list = [Start("uid", 0.0, "st", "A", "olga", {}, "0", "fx", [])]
    for k in range(3):
        docs.append(Descriptor(f"d{k}", f"d{k}", {"x": {"dtype": "number"}}))
        docs += [EventPage(f"d{k}", [float(i)], {"x": [i]}) for i in range(pages_per_stream)]
    docs.append(Stop("uid", 1.0, "success", "completed"))
    return docs


async def drain(sub) -> list:
    return [d async for d in sub]


@pytest.mark.parametrize("maxsize", [1, 2, 3, 5, 25, 1000])
async def test_a_full_queue_at_every_point_of_a_run_keeps_the_structure_in_order(maxsize):
    docs = run_docs()
    # the consumer falls behind from the k-th document on: everything after it arrives on a full queue
    for k in range(len(docs)):
        bus = DocumentBus()
        sub = bus.subscribe("live", maxsize=maxsize)
        head = docs[:k]
        for d in head:
            bus.emit(d)
        got = [await sub.get() for _ in range(sub.qsize())]  # it kept up so far
        for d in docs[k:]:
            bus.emit(d)
        bus.close()  # never raises, however full the queue
        got += await asyncio.wait_for(drain(sub), 5)
        structure = [d for d in docs if d.kind != "event_page"]
        assert [d for d in got if d.kind != "event_page"] == structure, (maxsize, k)
        # every page kept comes after its descriptor and in the order emitted; the drops are counted
        order = {id(d): i for i, d in enumerate(docs)}
        assert [order[id(d)] for d in got] == sorted(order[id(d)] for d in got)
        assert len(got) + sub.dropped == len(docs)
        if maxsize >= len(docs):
            assert sub.dropped == 0


async def test_an_unbounded_queue_keeps_everything_and_the_stop_ends_iteration():
    bus = DocumentBus()
    sub = bus.subscribe("recorder")
    docs = run_docs(500)
    for d in docs:
        bus.emit(d)
    bus.close()
    assert await drain(sub) == docs and sub.dropped == 0


async def test_a_waiting_consumer_is_woken_by_each_document_and_by_close():
    bus = DocumentBus()
    sub = bus.subscribe("live", maxsize=2)
    task = asyncio.create_task(drain(sub))
    await asyncio.sleep(0)
    docs = run_docs(2)
    for d in docs:
        bus.emit(d)
        await asyncio.sleep(0)  # the consumer keeps up: nothing is dropped
    bus.close()
    assert await asyncio.wait_for(task, 5) == docs and sub.dropped == 0
