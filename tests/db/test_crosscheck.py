"""Rows outside the chain checked against it (db/crosscheck.py), as someone with the dashboard's database
password could change them (INSERT/UPDATE on users and api_tokens, INSERT on records); SQLite and PostgreSQL."""

from __future__ import annotations

import pytest

from db.store import RecordStore
from tests.db.helpers import make_record
from tests.db.test_tamper import raw


@pytest.fixture
def accounts(store: RecordStore):
    store.write_run(make_record("NTA000001", "PASS", 0))
    store.create_user("alice", "operator", "$argon2id$alice", actor="admin")
    store.create_user("st1", "station", "$argon2id$st1", actor="admin", station="ST-01")
    store.create_api_token("alice", "laptop", actor="admin")
    store.revoke_api_token(store.create_api_token("st1", "old", actor="admin"), actor="admin")
    store.set_password_hash("alice", "$argon2id$alice2", actor="alice")
    store.disable_user("st1", actor="admin")
    assert store.verify().ok, store.verify().problem
    return store


def found(store):
    p = store.verify().problem
    assert p is not None
    return p.kind, p.table, p.row_id


NOW = "'2026-01-01 00:00:00'"


@pytest.mark.parametrize("sql, expect", [
    (f"INSERT INTO users (username, role, password_hash, created_at) VALUES ('mallory', 'admin', 'x', {NOW})",
     ("altered", "users", "mallory")),
    ("UPDATE users SET role = 'admin' WHERE username = 'alice'", ("altered", "users", "alice")),
    ("UPDATE users SET password_hash = '$argon2id$known' WHERE username = 'alice'", ("altered", "users", "alice")),
    ("UPDATE users SET disabled_at = NULL WHERE username = 'st1'", ("altered", "users", "st1")),
    ("UPDATE api_tokens SET revoked_at = NULL", ("altered", "api_tokens", None)),
    (f"INSERT INTO api_tokens (token_sha256, username, label, created_at) VALUES ('{'ab' * 32}', 'alice', 'x', "
     f"{NOW})", ("altered", "api_tokens", "alice's token abababababab")),
    ("DELETE FROM api_tokens WHERE label = 'laptop'", ("missing", "api_tokens", None)),
    (f"INSERT INTO units (serial, product, first_seen) VALUES ('NTA999999', 'NT-ARS-200', {NOW})",
     ("altered", "units", "NTA999999")),
])
def test_a_change_past_the_application_is_found(accounts, sql, expect):
    raw(accounts, sql)
    kind, table, row_id = found(accounts)
    assert (kind, table) == expect[:2]
    if expect[2] is not None:
        assert row_id == expect[2]
