"""Walk the hash chain (runs, audit events, fixture models and checks in seq order) and name the first row
that is not as written.

For each row: is its stored hash the hash of its content (else *altered*), is it chained to the row before it
(else *reordered* if the row it was chained to is elsewhere in the table, *missing* if the sequence has a
gap, or *altered* if the predecessor was re-hashed)? Then the dispositions are compared with the audit
events that recorded them, both ways (a row differing from its event, an event whose row is gone), so are
units, users and API tokens (db/crosscheck.py), and an
exported head (`seq:hash`) is checked to still be in the chain, which is what catches rows removed from the
end or a chain rewritten from some point on. Signed heads (db/heads.py) do that without being handed one: the
database's head log and the heads file outside it, each head's signature checked against its station's key.
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import sqlalchemy as sa
from sqlalchemy.engine import Connection

from db import chain, crosscheck, heads
from db.append import CHAIN_TABLES
from db.models import ChainHead
from db.schema import audit_events, dispositions, fixture_checks, fixture_models, measurements, parameters, runs

BATCH = 2000


@dataclass
class Problem:
    kind: str  # altered | missing | reordered | forged (a head not signed by its station's registered key)
    table: str | None
    seq: int | None
    row_id: str | None
    detail: str

    def __str__(self) -> str:
        where = f"{self.table or 'chain'} seq {self.seq}" + (f" ({self.row_id})" if self.row_id else "")
        return f"{self.kind.upper()}: {where}: {self.detail}"


@dataclass
class VerifyResult:
    rows: int = 0
    runs: int = 0
    audit_events: int = 0
    fixture_models: int = 0
    fixture_checks: int = 0
    signed_heads: int = 0
    head: ChainHead | None = None
    problem: Problem | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.problem is None


def _children(conn: Connection, table: sa.Table, lo: int, hi: int) -> dict:
    out: dict = defaultdict(list)
    q = (
        sa.select(table)
        .join(runs, runs.c.run_id == table.c.run_id)
        .where(runs.c.seq >= lo, runs.c.seq < hi)
        .order_by(runs.c.seq, table.c.idx)
    )
    for row in conn.execute(q).mappings():
        out[row["run_id"]].append(row)
    return out


def _chain_rows(conn: Connection, lo: int, hi: int):
    """(seq, table, row_id, prev_hash, row_hash, content) for lo <= seq < hi, in seq order."""
    meas, pars = _children(conn, measurements, lo, hi), _children(conn, parameters, lo, hi)
    rows = []
    for r in conn.execute(sa.select(runs).where(runs.c.seq >= lo, runs.c.seq < hi)).mappings():
        content = chain.run_content(r, meas.get(r["run_id"], ()), pars.get(r["run_id"], ()))
        rows.append((r["seq"], "runs", str(r["run_id"]), r["prev_hash"], r["row_hash"], content))
    for a in conn.execute(
        sa.select(audit_events).where(audit_events.c.seq >= lo, audit_events.c.seq < hi)
    ).mappings():
        rows.append(
            (
                a["seq"],
                "audit_events",
                str(a["event_id"]),
                a["prev_hash"],
                a["row_hash"],
                chain.audit_content(a),
            )
        )
    for table, key, content_of in (
        (fixture_models, "model_id", chain.fixture_model_content),
        (fixture_checks, "check_id", chain.fixture_check_content),
    ):
        for f in conn.execute(sa.select(table).where(table.c.seq >= lo, table.c.seq < hi)).mappings():
            rows.append((f["seq"], table.name, str(f[key]), f["prev_hash"], f["row_hash"], content_of(f)))
    rows.sort(key=lambda x: (x[0], x[1]))
    return rows


def _find_hash(conn: Connection, h: str) -> tuple[str, int] | None:
    for t in CHAIN_TABLES:
        seq = conn.execute(sa.select(t.c.seq).where(t.c.row_hash == h)).scalar()
        if seq is not None:
            return t.name, seq
    return None


def _seq_bounds(conn: Connection) -> tuple[int, int]:
    lo, hi = [], []
    for t in CHAIN_TABLES:
        a, b = conn.execute(sa.select(sa.func.min(t.c.seq), sa.func.max(t.c.seq))).one()
        if a is not None:
            lo.append(a)
            hi.append(b)
    return (min(lo), max(hi)) if lo else (1, 0)


def _walk(conn: Connection, res: VerifyResult, hashes: dict[int, str]) -> None:
    lo, hi = _seq_bounds(conn)
    expected, prev = 1, chain.GENESIS
    prev_row: tuple[str, int, str] | None = None
    for start in range(min(lo, 1), hi + 1, BATCH):
        for seq, table, rid, stored_prev, stored_hash, content in _chain_rows(conn, start, start + BATCH):
            here = (table, seq, rid)
            if seq > expected:
                res.problem = Problem(
                    "missing",
                    None,
                    expected,
                    None,
                    f"seq {expected}..{seq - 1} absent; next present is {table} seq {seq} ({rid})",
                )
                return
            if seq < expected:
                res.problem = Problem("reordered", *here, f"seq {seq} appears again after seq {expected - 1}")
                return
            self_ok = chain.row_hash(table, seq, stored_prev, content) == stored_hash
            if stored_prev != prev:
                found = _find_hash(conn, stored_prev)
                if found is not None:
                    detail = (
                        f"it was chained after {found[0]} seq {found[1]}, which is now elsewhere in the order"
                    )
                    res.problem = Problem("reordered", *here, detail)
                elif not self_ok or prev_row is None:
                    res.problem = Problem("altered", *here, "its content or chain link differs from its hash")
                else:
                    res.problem = Problem(
                        "altered",
                        *prev_row,
                        f"differs from the row seq {seq} was chained to (re-hashed after edit)",
                    )
                return
            if not self_ok:
                res.problem = Problem("altered", *here, "its content no longer matches its stored hash")
                return
            if seq in hashes:
                hashes[seq] = stored_hash
            res.rows += 1
            res.runs += table == "runs"
            res.audit_events += table == "audit_events"
            res.fixture_models += table == "fixture_models"
            res.fixture_checks += table == "fixture_checks"
            expected, prev, prev_row = seq + 1, stored_hash, here
    if prev_row is not None:  # the last row walked, set with the first one (res.rows > 0)
        res.head = ChainHead(seq=expected - 1, row_hash=prev, table=prev_row[0], row_id=prev_row[2])


def _check_dispositions(conn: Connection, res: VerifyResult) -> None:
    """Both ways: every disposition row matches the audit event that recorded it, and every `disposition.*`
    event (in the chain) still has its row (a deleted scrap or override would otherwise pass)."""
    orphan = conn.execute(
        sa.select(audit_events.c.seq, audit_events.c.event_id, audit_events.c.action)
        .join(dispositions, dispositions.c.audit_event_id == audit_events.c.event_id, isouter=True)
        .where(audit_events.c.action.startswith("disposition."), dispositions.c.disposition_id.is_(None))
        .order_by(audit_events.c.seq).limit(1)
    ).first()
    if orphan is not None:
        res.problem = Problem("missing", "dispositions", orphan.seq, str(orphan.event_id),
                              f"the audit event {orphan.action} has no disposition row: it was deleted")
        return

    q = sa.select(dispositions, audit_events.c.after, audit_events.c.seq).join(
        audit_events, audit_events.c.event_id == dispositions.c.audit_event_id, isouter=True
    )
    for d in conn.execute(q.order_by(audit_events.c.seq)).mappings():
        row = dict(d)
        row["details"] = None if d["details"] is None else json.loads(d["details"])
        if d["after"] is None or json.loads(d["after"]) != chain.disposition_content(row):
            res.problem = Problem(
                "altered",
                "dispositions",
                d["seq"],
                str(d["disposition_id"]),
                "the disposition differs from the audit event that recorded it",
            )
            return


def parse_head(text: str) -> tuple[int, str]:
    seq, _, h = text.strip().partition(":")
    if not seq.isdigit() or len(h) != 64:
        raise ValueError(f"expected a head as SEQ:SHA256, got {text!r}")
    return int(seq), h


def verify_chain(conn: Connection, expect_head: str | None = None, heads_file: Path | str | None = None,
                 chain_name: str = "central") -> VerifyResult:
    """`heads_file`: the append-only file of signed heads (db/signing.py); its heads of `chain_name` (this
    database's chain: "local" for a station's own store) are checked with the head log's."""
    res = VerifyResult()
    want = parse_head(expect_head) if expect_head else None
    signed = heads.db_heads(conn)
    if heads_file is not None and Path(heads_file).is_file():
        try:
            in_file, other = heads.file_heads(Path(heads_file), chain_name)
        except heads.HeadsFileError as exc:
            res.problem = Problem("altered", None, None, None, str(exc))
            return res
        signed += in_file
        res.notes.append(f"heads file {heads_file}: {len(in_file)} heads of the {chain_name} chain"
                         + (f" ({other} of another chain)" if other else ""))
    elif heads_file is not None:
        res.notes.append(f"no heads file at {heads_file}")
    hashes: dict[int, str] = {h.seq: "" for h in signed}
    if want:
        hashes[want[0]] = ""
    _walk(conn, res, hashes)
    if res.problem is None:
        _check_dispositions(conn, res)
    if res.problem is None and (found := crosscheck.first_finding(conn, res.notes)) is not None:
        res.problem = Problem(found[0], found[1], None, found[2], found[3])
    if res.problem is None:
        _check_signed_heads(conn, res, signed, hashes)
    if res.problem is None and want is not None:
        _check_expected(res, want, hashes)
    return res


def _check_signed_heads(conn: Connection, res: VerifyResult, signed: list, hashes: dict[int, str]) -> None:
    keys, bad = heads.registered_keys(conn)
    if bad is not None:
        res.problem = Problem("missing", "station_keys", None, None, bad)
        return
    end = res.head.seq if res.head else 0
    checked: set[tuple] = set()
    for h in signed:
        same = (h.station, h.chain, h.seq, h.row_hash, h.at, h.public_key, h.signature)
        if same in checked:  # the file's copy of a head-log head: one signature check for both
            continue
        checked.add(same)
        found = heads.check_head(h, keys, hashes, end)
        if found is not None:
            res.problem = Problem(found[0], "chain_heads", h.seq, h.station, found[1])
            return
    res.signed_heads = len(signed)
    if signed:
        newest = max(signed, key=lambda h: h.seq)
        stations = sorted({h.station for h in signed})
        res.notes.append(f"{len(signed)} signed heads intact (stations {', '.join(stations)}); the newest at "
                         f"seq {newest.seq}, rows after it are covered by no signature yet")
    else:
        res.notes.append("no signed heads published: a rewrite re-hashed to the end would not show")


def _check_expected(res: VerifyResult, want: tuple[int, str], hashes: dict[int, str]) -> None:
    seq, h = want
    if res.head is None or res.head.seq < seq:
        res.problem = Problem(
            "missing",
            None,
            seq,
            None,
            f"the exported head is seq {seq} but the chain ends at "
            f"{res.head.seq if res.head else 0}: rows were removed from the end",
        )
    elif hashes.get(seq) != h:
        res.problem = Problem(
            "altered",
            None,
            seq,
            None,
            "the row at the exported head's seq has another hash: the chain was rewritten",
        )
    else:
        res.notes.append(f"exported head seq {seq} is intact")
