"""Verify's side of the signed heads (db/signing.py): the registered keys and every published head.

- Keys both ways: each `station_keys` row has its `station.key` audit event and each event its row.
- Each head, from the database's head log and from the heads file: its signature is valid under a key
  registered for its station, and the chain still holds that hash at that seq (else the chain was rewritten
  after the head was published) and still reaches that seq (else rows were removed from the end).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import sqlalchemy as sa
from sqlalchemy.engine import Connection

from db.schema import audit_events, chain_heads, station_keys
from db.signing import signature_ok


@dataclass(frozen=True)
class Head:
    station: str
    chain: str
    seq: int
    row_hash: str
    at: datetime
    public_key: str
    signature: str
    source: str  # "head log" or "FILE line N", for the message


class HeadsFileError(ValueError):
    pass


def db_heads(conn: Connection) -> list[Head]:
    q = sa.select(chain_heads).order_by(chain_heads.c.seq, chain_heads.c.at)
    return [Head(r["station"], r["chain"], int(r["seq"]), r["row_hash"], r["at"], r["public_key"],
                 r["signature"], "head log") for r in conn.execute(q).mappings()]


def file_heads(path: Path, chain_name: str) -> tuple[list[Head], int]:
    """The heads of `chain_name` in the file, and how many lines are of other chains."""
    out, other = [], 0
    with open(path, encoding="ascii", errors="replace") as f:
        for n, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                d = json.loads(line)
                at = datetime.fromisoformat(d["at"].replace("Z", "+00:00"))
                head = Head(str(d["station"]), str(d["chain"]), int(d["seq"]), str(d["row_hash"]), at,
                            str(d["public_key"]), str(d["signature"]), f"{path} line {n}")
            except (ValueError, KeyError, TypeError, AttributeError) as exc:
                raise HeadsFileError(f"{path} line {n} is not a head ({exc}): the file was edited") from exc
            if head.chain == chain_name:
                out.append(head)
            else:
                other += 1
    return out, other


def registered_keys(conn: Connection) -> tuple[dict[str, set[str]], str | None]:
    """station -> its registered public keys, and the first disagreement between keys and their events."""
    keys: dict[str, set[str]] = {}
    rows = conn.execute(
        sa.select(station_keys.c.station, station_keys.c.public_key, audit_events.c.after, audit_events.c.seq)
        .join(audit_events, audit_events.c.event_id == station_keys.c.audit_event_id, isouter=True)
    ).all()
    for station, public_key, after, _ in rows:
        if after is None or json.loads(after) != {"station": station, "public_key": public_key}:
            return keys, f"the key {public_key[:16]}... of station {station} has no matching station.key event"
        keys.setdefault(station, set()).add(public_key)
    orphan = conn.execute(
        sa.select(audit_events.c.seq, audit_events.c.after)
        .join(station_keys, station_keys.c.audit_event_id == audit_events.c.event_id, isouter=True)
        .where(audit_events.c.action == "station.key", station_keys.c.station.is_(None))
        .order_by(audit_events.c.seq).limit(1)
    ).first()
    if orphan is not None:
        return keys, f"the station.key event seq {orphan.seq} has no station_keys row: it was deleted"
    return keys, None


def check_head(head: Head, keys: dict[str, set[str]], hashes: dict[int, str], end: int) -> tuple[str, str] | None:
    """(kind, detail) of what is wrong with one head, or None."""
    where = f"the head seq {head.seq} of station {head.station} ({head.source})"
    if head.public_key not in keys.get(head.station, set()):
        return "forged", f"{where} is signed by a key not registered for that station"
    if not signature_ok(head.public_key, head.signature, head.station, head.chain, head.seq, head.row_hash,
                        head.at):
        return "forged", f"{where} does not carry the station's signature"
    if head.seq > end:
        return "missing", f"{where} is beyond the chain's end at seq {end}: rows were removed from the end"
    if hashes.get(head.seq) != head.row_hash:
        return "altered", f"the chain holds another hash at {where}: it was rewritten after that head"
    return None
