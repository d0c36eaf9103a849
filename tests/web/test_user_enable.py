"""Enable a disabled user: through the API (admin only), the CLI, and what comes back (the login) and what not
(tokens from before the disable)."""

from __future__ import annotations

import httpx

from tests.web.conftest import bearer, login
from tests.web.live import password_of


def _login(base, username):
    return httpx.post(f"{base}/api/v1/session", json={"username": username, "password": password_of(username)})


def test_enable_brings_the_login_back_but_not_the_old_tokens(dashboard, web_store):
    base, _ = dashboard
    admin = login(base, "ada")
    old = web_store.create_api_token("tess", "bench", actor="test")
    assert bearer(base, old).get("/api/v1/session").status_code == 200
    assert admin.post("/api/v1/users/tess/disable").json()["disabled"] is True
    assert _login(base, "tess").status_code == 401

    assert login(base, "olga").post("/api/v1/users/tess/enable").status_code == 403  # an operator may not
    r = admin.post("/api/v1/users/tess/enable")
    assert r.status_code == 200 and r.json()["disabled"] is False and r.json()["disabled_at"] is None
    assert _login(base, "tess").status_code == 200
    assert bearer(base, old).get("/api/v1/session").status_code == 401  # revoked at the disable, for good
    assert admin.post("/api/v1/users/tess/enable").status_code == 200  # enabling an enabled user: no change
    assert admin.post("/api/v1/users/nobody/enable").status_code == 404

    trail = login(base, "quinn").get("/api/v1/audit", params={"target_table": "users", "target_id": "tess"})
    actions = [e["action"] for e in trail.json()["events"]]
    assert "user.disable" in actions and "user.enable" in actions and "token.revoke" in actions
    res = web_store.verify()  # the users table still agrees with its replayed audit events
    assert res.ok, res.problem


def test_cli_enable(dashboard, web_store, capsys):
    import argparse

    from station.cli.users import add_parser as add_users_parser

    base, _ = dashboard
    url = str(web_store.engine.url)
    p = argparse.ArgumentParser()
    add_users_parser(p.add_subparsers(dest="command"))
    web_store.disable_user("quinn", actor="test")
    args = p.parse_args(["users", "--db", url, "enable", "quinn"])
    assert args.func(args) == 0
    assert "enabled quinn" in capsys.readouterr().out
    assert _login(base, "quinn").status_code == 200
    args = p.parse_args(["users", "--db", url, "enable", "nobody"])
    assert args.func(args) == 1
