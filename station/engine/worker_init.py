"""The analysis worker's initializer, in a module that imports nothing heavy: it is unpickled, and so runs,
before the worker loads numpy and scipy, which takes seconds on a loaded machine. A station killed in that
time must not leave its worker behind."""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading
import time

PR_SET_PDEATHSIG = 1  # linux/prctl.h


def worker_init(parent_pid: int, death_signal: bool) -> None:
    # Ctrl-C reaches the whole process group; the station decides when its worker ends (a traceback per
    # worker on the operator's terminal helps nobody)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # ...but a station that is killed (SIGKILL, a crash) ends nothing: the worker must notice on its own
    if death_signal and sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent_pid:
        os._exit(1)  # the station died before the death signal was armed
    threading.Thread(target=_watch_parent, args=(parent_pid,), name="watch-parent", daemon=True).start()


def _watch_parent(parent_pid: int) -> None:
    """The fallback where there is no death signal (not Linux, or spawned by a thread that may end first)."""
    while os.getppid() == parent_pid:
        time.sleep(0.5)
    os._exit(1)
