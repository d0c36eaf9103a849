"""Reading a unit's port without blocking: all that is there, bounded, in as few system calls as it takes."""

from __future__ import annotations

import os
import select

import serial

READ_BUDGET = 1 << 18  # bytes taken per wake-up at most


def read_available(ser, readable: bool | None = True) -> bytes:
    """All the port holds (bounded), so a reader woken rarely still keeps up with a fast stream. `readable`:
    whether the reader was woken by the port's bytes (True: an empty read then means trouble), by a timer
    (False) or does not know (None: an empty tty read looks, a gone device polls readable)."""
    chunks: list[bytes] = []
    total = 0
    if type(ser) is serial.Serial:  # a tty: read its fd directly, without pyserial's select per call
        fd: int = ser.fd
        while total < READ_BUDGET:
            try:
                data = os.read(fd, 65536)
            except BlockingIOError:
                break
            if not data:  # a tty with VMIN 0 reads empty when idle; pyserial's read tells a device gone
                if readable is None and not chunks:
                    readable = bool(select.select([fd], [], [], 0)[0])
                if readable and not chunks and (data := ser.read(65536)):
                    chunks.append(data)
                break
            chunks.append(data)
            total += len(data)
        return b"".join(chunks)
    while total < READ_BUDGET and (data := ser.read(65536)):  # timeout=0: what is there
        chunks.append(data)
        total += len(data)
    return b"".join(chunks)


def fileno(ser) -> int | None:
    """The port's file descriptor for the event loop to watch, or None (then the reader polls)."""
    try:
        return ser.fileno()
    except (AttributeError, NotImplementedError, OSError, ValueError, serial.SerialException):
        return None
