"""The process's analysis worker, shared by every run and bay: a spawned process with numpy and scipy warmed,
so a unit's seconds of analysis never fight the event loop for the GIL (station.engine.unit_steps uses it)."""

from __future__ import annotations

import multiprocessing
import os
import threading
from concurrent.futures import ProcessPoolExecutor

from station.engine.worker_init import worker_init

ANALYSIS_HOLD_WALL_S = 120.0  # a simulated world waits this long at most for one unit's analysis

_shared_pool: ProcessPoolExecutor | None = None
_shared_lock = threading.Lock()


def shared_analysis_pool() -> ProcessPoolExecutor:
    """The process's analysis worker: in a thread the analysis would fight the event loop for the GIL. Spawned
    (never forked: the station has threads) once and warmed, then shared by every run and bay of the process:
    spawning one per run cost each start a second of CPU (numpy and scipy imports), which on a loaded
    two-core machine starved the bays' first commands."""
    global _shared_pool
    with _shared_lock:
        if _shared_pool is None:
            # the worker is spawned by this thread (at the first submit): a death signal tied to a thread that
            # may end before the process would kill a live station's worker, so only the main thread's asks
            on_main = threading.current_thread() is threading.main_thread()
            _shared_pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                               initializer=worker_init, initargs=(os.getpid(), on_main))
            _shared_pool.submit(_warm_up)
        return _shared_pool


def shutdown_analysis_pool() -> None:
    """End the process's analysis worker (a test or an embedding program that must leave no process)."""
    with _shared_lock:
        pool = _shared_pool
    if pool is not None:
        _discard_shared_pool(pool)
        pool.shutdown(wait=True, cancel_futures=True)


def _discard_shared_pool(pool) -> None:
    global _shared_pool
    with _shared_lock:
        if _shared_pool is pool:
            _shared_pool = None
    pool.shutdown(wait=False, cancel_futures=True)


def _warm_up() -> None:
    import station.analysis  # noqa: F401  (numpy and scipy load now, not at SAVE)
