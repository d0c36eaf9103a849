"""An advisory lock per unit port, so two station processes (a run and `station unit`, two bays configured on
one port) never share a line: the second one gets a clear "in use" error instead of stealing the first one's
answers.

A tty path is also opened with pyserial's `exclusive=True` (flock on the device, which other pyserial
programs respect); a URL such as socket:// has no device to lock, so every port also takes a lock file under
$STATION_LOCK_DIR (default: the temp dir's nt-ars-ports/). The file holds the holder's pid, for the message.
The kernel drops a flock when its process dies, so a killed station never leaves a port locked."""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import re
import tempfile
from pathlib import Path


class PortInUse(Exception):
    """Another process (or another driver in this one) holds the port."""


def lock_dir() -> Path:
    return Path(os.environ.get("STATION_LOCK_DIR") or Path(tempfile.gettempdir()) / "nt-ars-ports")


def _lock_path(port: str) -> Path:
    key = os.path.realpath(port) if "://" not in port else port
    safe = re.sub(r"[^A-Za-z0-9._-]+", "_", key).strip("_")[-60:]
    return lock_dir() / f"{safe}-{hashlib.sha256(key.encode()).hexdigest()[:12]}.lock"


class PortLock:
    """`acquire()` raises PortInUse when the port is held; `release()` is idempotent."""

    def __init__(self, port: str) -> None:
        self.port = port
        self.path = _lock_path(port)
        self._fd: int | None = None

    def acquire(self) -> None:
        if self._fd is not None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
        except PermissionError:  # another user's lock file: a read-only descriptor can still flock it
            fd = os.open(self.path, os.O_RDONLY)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_holder(fd)
            os.close(fd)
            raise PortInUse(f"port {self.port} is in use by another process{holder}") from None
        except BaseException:
            os.close(fd)
            raise
        with contextlib.suppress(OSError):
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd

    def release(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            with contextlib.suppress(OSError):
                os.close(fd)  # closing drops the flock; the file stays (removing it would race a new holder)


def _read_holder(fd: int) -> str:
    with contextlib.suppress(OSError, ValueError):
        pid = int(os.pread(fd, 32, 0).decode().strip() or "0")
        if pid:
            return f" (pid {pid})"
    return ""
