"""Signed chain heads: each station's Ed25519 key, and publishing its heads where a rewrite cannot follow.

A head (`seq`, `row_hash`) commits to every row up to `seq`: whoever rewrites a row and re-hashes everything
after it changes the hash at every later seq. Anyone with the database's owner or superuser login can do that
and leave plain hashes consistent; what they cannot do without the station's private key is sign the new
heads. So a station signs the heads it sees and publishes them twice: into the database's head log
(`chain_heads`, append-only, checked against the registered key) and into an append-only file outside the
store, which a database login cannot reach. `db.heads` checks both when verifying.

The key is made on first use in the station's data dir (`station-key.pem`, PKCS#8, mode 0600); its public
half is registered in each database the station publishes to (`station_keys`, with a `station.key` audit
event in the chain).
"""

from __future__ import annotations

import logging
import os
import stat
import uuid
from datetime import datetime
from pathlib import Path

import sqlalchemy as sa
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from db import append, chain
from db.models import utcnow
from db.schema import chain_heads, station_keys

KEY_FILE = "station-key.pem"
CHAINS = ("local", "central")
log = logging.getLogger(__name__)


def default_heads_file(data_dir: Path | str) -> Path:
    """$STATION_HEADS_FILE, else beside the data dir, not in it: `var/` -> `var.heads.jsonl` (so a copy or
    a wipe of the data dir alone leaves it)."""
    if os.environ.get("STATION_HEADS_FILE"):
        return Path(os.environ["STATION_HEADS_FILE"])
    d = Path(data_dir).absolute()
    return d.parent / f"{d.name}.heads.jsonl"


def statement(station: str, chain_name: str, seq: int, row_hash: str, at: datetime) -> bytes:
    """Exactly the bytes a head's signature covers."""
    return chain.canonical_json(
        {"v": 1, "station": station, "chain": chain_name, "seq": int(seq), "row_hash": row_hash,
         "at": chain.ts(at)}
    ).encode("ascii")


def signature_ok(public_key: str, signature: str, station: str, chain_name: str, seq: int, row_hash: str,
                 at: datetime) -> bool:
    try:
        key = Ed25519PublicKey.from_public_bytes(bytes.fromhex(public_key))
        key.verify(bytes.fromhex(signature), statement(station, chain_name, seq, row_hash, at))
    except (InvalidSignature, ValueError):
        return False
    return True


class StationKey:
    """One station's signing key, kept in its data dir."""

    def __init__(self, station: str, private: Ed25519PrivateKey, path: Path | None = None) -> None:
        self.station = station
        self.path = path
        self._private = private
        self.public_key = private.public_key().public_bytes(
            serialization.Encoding.Raw, serialization.PublicFormat.Raw
        ).hex()

    @classmethod
    def load_or_create(cls, station: str, data_dir: Path | str, key_file: Path | str | None = None) -> StationKey:
        path = Path(key_file) if key_file is not None else Path(data_dir) / KEY_FILE
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            # O_EXCL: two processes starting at once must not each make a key and overwrite the other's
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except FileExistsError:
            return cls._load(station, path)
        private = Ed25519PrivateKey.generate()
        pem = private.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                    serialization.NoEncryption())
        with os.fdopen(fd, "wb") as f:
            f.write(pem)
            f.flush()
            os.fsync(f.fileno())
        log.info("station %s: new signing key %s (public %s)", station, path, private.public_key()
                 .public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw).hex())
        return cls(station, private, path)

    @classmethod
    def _load(cls, station: str, path: Path) -> StationKey:
        mode = stat.S_IMODE(path.stat().st_mode)
        if mode & 0o077:
            raise PermissionError(f"{path} is readable by others (mode {mode:o}): chmod 600 {path}")
        private = serialization.load_pem_private_key(path.read_bytes(), password=None)
        if not isinstance(private, Ed25519PrivateKey):
            raise ValueError(f"{path} is not an Ed25519 private key")
        return cls(station, private, path)

    def sign(self, chain_name: str, seq: int, row_hash: str, at: datetime) -> str:
        return self._private.sign(statement(self.station, chain_name, seq, row_hash, at)).hex()


def register_key(conn: sa.Connection, key: StationKey, at: datetime) -> bool:
    """Record the station's public key in this database once (with its audit event); True if it was new."""
    append.lock_chain(conn)
    known = conn.execute(sa.select(station_keys.c.station).where(
        station_keys.c.station == key.station, station_keys.c.public_key == key.public_key)).first()
    if known is not None:
        return False
    after = {"station": key.station, "public_key": key.public_key}
    event_id, _, _ = append.append_audit(conn, at, key.station, "station.key", "station_keys", key.station,
                                         None, after)
    conn.execute(station_keys.insert().values(station=key.station, public_key=key.public_key,
                                              registered_at=at, audit_event_id=event_id))
    return True


class HeadPublisher:
    """Signs heads with one station's key and publishes each to a database's head log and to the file."""

    def __init__(self, key: StationKey, heads_file: Path | str | None, clock=utcnow) -> None:
        self.key = key
        self.heads_file = None if heads_file is None else Path(heads_file)
        self.clock = clock
        self._registered: set[str] = set()
        self.published = 0

    @classmethod
    def for_station(cls, station: str, data_dir: Path | str, heads_file: Path | str | None = None,
                    key_file: Path | str | None = None) -> HeadPublisher:
        return cls(StationKey.load_or_create(station, data_dir, key_file),
                   heads_file or default_heads_file(data_dir))

    def publish(self, engine: sa.Engine, chain_name: str, seq: int | None = None,
                row_hash: str | None = None) -> dict | None:
        """Sign and publish one head of the chain in `engine` (its current tail when not given). Raises on
        failure; callers that have just committed a run log it instead (the run is stored either way)."""
        if chain_name not in CHAINS:
            raise ValueError(f"chain must be one of {CHAINS}, got {chain_name!r}")
        at = self.clock()
        with engine.begin() as conn:
            key_id = engine.url.render_as_string(hide_password=True)
            if key_id not in self._registered:
                register_key(conn, self.key, at)
                self._registered.add(key_id)
            if seq is None or row_hash is None:
                seq, row_hash = append.chain_tail(conn)
                if seq == 0:
                    return None
            head = {"station": self.key.station, "chain": chain_name, "seq": int(seq), "row_hash": row_hash,
                    "at": at, "public_key": self.key.public_key,
                    "signature": self.key.sign(chain_name, seq, row_hash, at)}
            conn.execute(chain_heads.insert().values(head_id=uuid.uuid4(), **head))
        if self.heads_file is not None:
            append_head_line(self.heads_file, head)
        self.published += 1
        return head


def append_head_line(path: Path, head: dict) -> None:
    """One JSON line, appended (O_APPEND) and synced: the file is evidence, so it must survive a power cut."""
    path.parent.mkdir(parents=True, exist_ok=True)
    line = chain.canonical_json({**head, "at": chain.ts(head["at"])}) + "\n"
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o640)
    try:
        os.write(fd, line.encode("ascii"))
        os.fsync(fd)
    finally:
        os.close(fd)


def publish_quietly(publisher: HeadPublisher | None, engine: sa.Engine, chain_name: str,
                    seq: int | None = None, row_hash: str | None = None) -> None:
    """After a commit: a head that could not be published is logged, never raised (the run is stored)."""
    if publisher is None:
        return
    try:
        publisher.publish(engine, chain_name, seq, row_hash)
    except Exception as exc:
        log.warning("could not publish the %s chain head: %s: %s", chain_name, type(exc).__name__, exc)
