"""Print the golden frames as the codec encodes them, laid out for docs/protocol.md.

`python -m tests.protocol.gen_golden` prints the dumps and exits 1 if any differs from the frozen hex in
golden.py (that hex is edited by hand, and only for an intended wire change)."""

from __future__ import annotations

import sys

from station.protocol.framing import HEADER, SYNC, encode_frame
from tests.protocol.golden import VECTORS, Golden


def _hx(b: bytes) -> str:
    return " ".join(f"{x:02X}" for x in b)


def dump(g: Golden) -> str:
    wire = encode_frame(g.ftype, g.seq, g.payload)
    n = len(SYNC) + HEADER.size
    head, payload, crc = wire[:n], wire[n:-2], wire[-2:]
    lines = [f"{g.title} ({len(wire)} bytes):", "```", _hx(wire) if len(wire) <= 24 else "", ]
    if len(wire) > 24:
        lines.pop()
        lines += [_hx(wire[i : i + 16]) for i in range(0, len(wire), 16)]
    lines += [
        "",
        f"sync {_hx(head[:2])} | len {_hx(head[2:4])} ({len(payload)}) | type {head[4]:02X}"
        f" | seq {head[5]:02X}",
    ]
    if payload:
        lines += [f"payload {_hx(payload[i : i + 16])}" if i == 0 else f"        {_hx(payload[i : i + 16])}"
                  for i in range(0, len(payload), 16)]
    lines += [f"crc {_hx(crc)} (0x{int.from_bytes(crc, 'little'):04X})", "```"]
    return "\n".join(lines)


def main() -> int:
    bad = 0
    for g in VECTORS:
        wire = encode_frame(g.ftype, g.seq, g.payload).hex()
        if wire != g.hex:
            bad += 1
        print(f"#### {g.name}\n{dump(g)}\n")
    if bad:
        print(f"{bad} vector(s) differ from golden.py", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
