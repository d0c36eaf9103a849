"""Fixture metrology records on the RecordStore: versioned fixture models and the checks made against them.

Both are append-only and in the hash chain with the runs: a new characterisation is a new version, never an
edit, and a run names the version it calibrated with (RunRecord.fixture_model_version).
"""

from __future__ import annotations

import json
import re
import uuid
from collections.abc import Callable
from datetime import datetime
from typing import Any

import sqlalchemy as sa

from db import append, chain
from db.schema import fixture_checks, fixture_models

_SHA256 = re.compile(r"^[0-9a-f]{64}$")


def _fixture_id(fixture_id: str) -> str:
    if not isinstance(fixture_id, str) or not fixture_id.strip() or len(fixture_id) > 64:
        raise ValueError(f"a fixture id must be 1..64 characters, got {fixture_id!r}")
    return fixture_id


def _who(made_by: str) -> str:
    if not made_by or not made_by.strip() or len(made_by) > 64:
        raise ValueError("a fixture record needs who made it (1..64 characters)")
    return made_by


def model_row(r: Any) -> dict:
    """A stored model as the API gives it: its fields, the model itself parsed, and its chain position."""
    return {
        "model_id": str(r["model_id"]), "fixture_id": r["fixture_id"], "version": r["version"],
        "model": json.loads(r["model"]), "made_by": r["made_by"], "made_at": r["made_at"],
        "recording_path": r["recording_path"], "recording_sha256": r["recording_sha256"],
        "seq": r["seq"], "row_hash": r["row_hash"],
    }


def check_row(r: Any) -> dict:
    return {
        "check_id": str(r["check_id"]), "fixture_id": r["fixture_id"], "model_version": r["model_version"],
        "at": r["at"], "made_by": r["made_by"], "passed": bool(r["passed"]),
        "residuals": json.loads(r["residuals"]), "recording_path": r["recording_path"],
        "seq": r["seq"], "row_hash": r["row_hash"],
    }


class FixtureRecordsMixin:
    """Needs `self.engine`, `self.write_engine` and `self.clock` (RecordStore)."""

    engine: sa.Engine
    write_engine: sa.Engine
    clock: Callable[[], datetime]

    def add_fixture_model(self, fixture_id: str, model: dict, made_by: str, recording_path: str | None = None,
                          recording_sha256: str | None = None) -> int:
        """Store a new version of the fixture's model (version = previous + 1); returns the version."""
        _fixture_id(fixture_id)
        _who(made_by)
        if not isinstance(model, dict) or not model:
            raise ValueError("a fixture model must be a non-empty dict (FixtureModel.to_dict())")
        if recording_sha256 is not None and not _SHA256.match(recording_sha256):
            raise ValueError("recording_sha256 must be 64 lowercase hex digits")
        text = chain.canonical_json(model)  # refuses NaN/inf: they are not JSON and would break the hash
        with self.write_engine.begin() as conn:
            append.lock_chain(conn)
            n = conn.execute(sa.select(sa.func.max(fixture_models.c.version))
                             .where(fixture_models.c.fixture_id == fixture_id)).scalar()
            version = int(n or 0) + 1
            row = {"model_id": uuid.uuid4(), "fixture_id": fixture_id, "version": version, "model": text,
                   "made_by": made_by, "made_at": self.clock(), "recording_path": recording_path,
                   "recording_sha256": recording_sha256}
            append.append_row(conn, fixture_models, row, chain.fixture_model_content)
        return version

    def fixture_model(self, fixture_id: str, version: int) -> dict | None:
        with self.engine.connect() as conn:
            r = conn.execute(sa.select(fixture_models).where(fixture_models.c.fixture_id == fixture_id,
                                                             fixture_models.c.version == version)).mappings().first()
        return None if r is None else model_row(r)

    def latest_fixture_model(self, fixture_id: str) -> dict | None:
        with self.engine.connect() as conn:
            r = conn.execute(sa.select(fixture_models).where(fixture_models.c.fixture_id == fixture_id)
                             .order_by(fixture_models.c.version.desc()).limit(1)).mappings().first()
        return None if r is None else model_row(r)

    def fixture_models(self, fixture_id: str) -> list[dict]:
        """Every version of the fixture's model, oldest first."""
        with self.engine.connect() as conn:
            rows = conn.execute(sa.select(fixture_models).where(fixture_models.c.fixture_id == fixture_id)
                                .order_by(fixture_models.c.version)).mappings().all()
        return [model_row(r) for r in rows]

    def add_fixture_check(self, fixture_id: str, model_version: int, passed: bool, residuals: dict,
                          made_by: str, recording_path: str | None = None) -> str:
        """Record one check of the fixture against a stored model version; returns the check id."""
        _fixture_id(fixture_id)
        _who(made_by)
        if not isinstance(residuals, dict):
            raise ValueError("residuals must be a dict")
        text = chain.canonical_json(residuals)
        with self.write_engine.begin() as conn:
            append.lock_chain(conn)
            known = conn.execute(sa.select(fixture_models.c.seq).where(
                fixture_models.c.fixture_id == fixture_id, fixture_models.c.version == int(model_version))).first()
            if known is None:
                raise KeyError(f"no fixture model {fixture_id} version {model_version}")
            row = {"check_id": uuid.uuid4(), "fixture_id": fixture_id, "model_version": int(model_version),
                   "at": self.clock(), "made_by": made_by, "passed": bool(passed), "residuals": text,
                   "recording_path": recording_path}
            append.append_row(conn, fixture_checks, row, chain.fixture_check_content)
        return str(row["check_id"])

    def fixture_checks(self, fixture_id: str, limit: int | None = None) -> list[dict]:
        """The fixture's checks, newest first (chain order: the store's clock may step back, the chain not)."""
        q = (sa.select(fixture_checks).where(fixture_checks.c.fixture_id == fixture_id)
             .order_by(fixture_checks.c.seq.desc()))
        if limit is not None:
            q = q.limit(int(limit))
        with self.engine.connect() as conn:
            return [check_row(r) for r in conn.execute(q).mappings().all()]
