"""Users, roles and API tokens: hashes only, every change audited in the chain."""

from __future__ import annotations

from datetime import timedelta

import pytest
import sqlalchemy as sa

from db.models import utcnow
from db.schema import api_tokens, audit_events


def test_users_roles_and_audit(store):
    u = store.create_user("alice", "admin", "$argon2id$hash", actor="bootstrap")
    assert u["role"] == "admin" and u["password_hash"] == "$argon2id$hash"
    with pytest.raises(ValueError, match="role"):
        store.create_user("bob", "boss", "h")
    with pytest.raises(ValueError, match="exists"):
        store.create_user("alice", "admin", "h")
    store.set_user_role("alice", "quality", actor="root")
    store.set_password_hash("alice", "$argon2id$new", actor="alice")
    assert store.get_user("alice")["password_hash"] == "$argon2id$new"
    with store.engine.connect() as conn:
        events = conn.execute(sa.select(audit_events).order_by(audit_events.c.seq)).all()
    assert [e.action for e in events] == ["user.create", "user.role", "user.password"]
    assert all("argon2" not in (e.before or "") + (e.after or "") for e in events)
    assert store.verify().ok and store.verify().audit_events == 3


def test_api_tokens_store_only_a_hash(store):
    store.create_user("svc", "technician", "h")
    token = store.create_api_token("svc", "line-dashboard", actor="admin")
    expired = store.create_api_token("svc", "old", actor="admin", expires_at=utcnow() - timedelta(seconds=1))
    with store.engine.connect() as conn:
        stored = [r.token_sha256 for r in conn.execute(sa.select(api_tokens))]
    assert token not in stored and len(stored) == 2
    assert store.token_user(token)["username"] == "svc"
    assert store.token_user(expired) is None and store.token_user("forged") is None
    store.revoke_api_token(token, actor="admin")
    assert store.token_user(token) is None
    store.disable_user("svc", actor="admin")
    assert store.get_user("svc")["disabled_at"] is not None


def test_token_list_and_revoke_by_id(store):
    store.create_user("svc", "technician", "h")
    store.create_user("bot", "operator", "h")
    t1 = store.create_api_token("svc", "dash", actor="admin")
    store.create_api_token("bot", "ci", actor="admin")
    listed = store.list_api_tokens()
    assert {t["label"] for t in listed} == {"dash", "ci"}
    assert all(t1 not in str(t) and len(t["id"]) == 16 for t in listed)
    (svc_tok,) = store.list_api_tokens("svc")
    assert svc_tok["revoked_at"] is None
    assert store.revoke_api_token_id(svc_tok["id"], actor="admin") == {"username": "svc", "label": "dash"}
    assert store.token_user(t1) is None and store.list_api_tokens("svc")[0]["revoked_at"] is not None
    store.revoke_api_token_id(svc_tok["id"], actor="admin")  # a second revoke changes nothing
    for bad in ("0" * 16, "%" * 16, svc_tok["id"][:8]):
        with pytest.raises(KeyError):
            store.revoke_api_token_id(bad, actor="admin")
    with store.engine.connect() as conn:
        revokes = conn.execute(sa.select(audit_events).where(audit_events.c.action == "token.revoke")).all()
    assert len(revokes) == 1 and store.verify().ok
