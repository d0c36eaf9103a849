"""Logins, sessions, throttling, users and API tokens, and `station users`, against a live dashboard."""

from __future__ import annotations

import argparse
import io
import json
import time
from datetime import timedelta

import httpx
import pytest

from db.models import utcnow
from db.store import RecordStore
from station.cli.users import add_parser as add_users_parser
from tests.web.conftest import admin_token, bearer, login
from tests.web.live import FAST_PASSWORDS, live_dashboard, password_of

LOGIN = "/api/v1/session"


def _login(base, username, password):
    return httpx.post(base + LOGIN, json={"username": username, "password": password}, timeout=10)


def test_login_good_bad_unknown_and_me(dashboard):
    base, _ = dashboard
    assert _login(base, "olga", "wrong-password").status_code == 401
    unknown = _login(base, "nobody", "whatever-pw")
    assert unknown.status_code == 401 and unknown.json()["detail"] == "wrong username or password"
    c = login(base, "olga")
    me = c.get(LOGIN).json()
    assert me["username"] == "olga" and me["role"] == "operator" and me["via"] == "session"
    assert "users.manage" not in me["permissions"] and "run.start" in me["permissions"]
    assert 0 < me["expires_in_s"] <= 12 * 3600
    assert httpx.get(base + LOGIN).status_code == 401  # no cookie, no session


def test_session_cookie_flags(dashboard):
    base, _ = dashboard
    r = _login(base, "olga", password_of("olga"))
    cookies = {h.split("=", 1)[0]: h.lower() for h in r.headers.get_list("set-cookie")}
    session, csrf = cookies["nt_session"], cookies["nt_csrf"]
    assert "httponly" in session and "samesite=strict" in session and "path=/" in session and "max-age=" in session
    # the page scripts must read the CSRF cookie, so it is not HttpOnly; it is still SameSite=Strict
    assert "httponly" not in csrf and "samesite=strict" in csrf
    assert r.json()["csrf_token"] == r.cookies["nt_csrf"]


def test_disabled_user_cannot_log_in_and_loses_session(dashboard):
    base, _ = dashboard
    c = login(base, "tess")
    admin = login(base, "ada")
    assert admin.post("/api/v1/users/tess/disable").json()["disabled"] is True
    assert c.get(LOGIN).status_code == 401  # dropped at once, in this process
    r = _login(base, "tess", password_of("tess"))
    assert r.status_code == 401 and r.json()["detail"] == "wrong username or password"  # says no more


def test_user_disabled_elsewhere_loses_session_on_recheck(dashboard, web_store):
    base, app = dashboard
    app.state.sessions.recheck_s = 0.0
    c = login(base, "quinn")
    assert c.get(LOGIN).status_code == 200
    web_store.disable_user("quinn", actor="cli:test")  # as `station users disable`, in another process
    assert c.get(LOGIN).status_code == 401


def test_throttling_after_five_failures(dashboard):
    base, app = dashboard
    throttle = app.state.sessions.throttle
    now = [1000.0]
    throttle.clock = lambda: now[0]
    for _ in range(5):
        assert _login(base, "olga", "not-the-password").status_code == 401
    r = _login(base, "olga", password_of("olga"))  # even the right password: guessing must gain nothing
    assert r.status_code == 429 and 1 <= int(r.headers["retry-after"]) <= 300
    assert "try again" in r.json()["detail"]
    assert _login(base, "tess", password_of("tess")).status_code == 200  # per username
    now[0] += 301
    assert _login(base, "olga", password_of("olga")).status_code == 200
    for _ in range(4):  # a success cleared the count: four more failures do not lock
        assert _login(base, "olga", "not-the-password").status_code == 401
    assert _login(base, "olga", password_of("olga")).status_code == 200


def test_logout_needs_csrf_and_ends_the_session(dashboard):
    base, _ = dashboard
    c = login(base, "olga")
    good = c.headers.pop("X-CSRF-Token")
    assert c.delete(LOGIN).status_code == 403  # a forged request must not log anyone out
    assert c.get(LOGIN).status_code == 200
    r = c.delete(LOGIN, headers={"X-CSRF-Token": good})
    assert r.status_code == 204
    assert any(h.startswith("nt_session=") and "max-age=0" in h.lower() for h in r.headers.get_list("set-cookie"))
    assert c.get(LOGIN).status_code == 401


def test_session_expires(dashboard):
    base, app = dashboard
    app.state.sessions.ttl_s = 0.5
    c = login(base, "olga")
    assert c.get(LOGIN).status_code == 200
    time.sleep(0.7)
    assert c.get(LOGIN).status_code == 401
    r = httpx.get(base + "/admin", cookies=c.cookies, follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == "/login?next=/admin"


def test_users_api(dashboard):
    base, _ = dashboard
    admin = login(base, "ada")
    r = admin.post("/api/v1/users", json={"username": "otto", "role": "operator", "password": "otto-secret-1"})
    assert r.status_code == 201 and r.json()["role"] == "operator"
    assert admin.post("/api/v1/users", json={"username": "otto", "role": "operator",
                                             "password": "otto-secret-1"}).status_code == 409
    listing = admin.get("/api/v1/users")
    assert "otto" in [u["username"] for u in listing.json()]
    assert "password" not in listing.text and "argon2" not in listing.text  # never a hash
    otto = httpx.Client(base_url=base, timeout=10)
    assert otto.post(LOGIN, json={"username": "otto", "password": "otto-secret-1"}).status_code == 200
    assert admin.put("/api/v1/users/otto/role", json={"role": "quality"}).json()["role"] == "quality"
    assert otto.get(LOGIN).status_code == 401  # a role change ends the sessions
    assert admin.put("/api/v1/users/otto/password", json={"password": "otto-secret-2"}).status_code == 204
    assert _login(base, "otto", "otto-secret-1").status_code == 401
    assert _login(base, "otto", "otto-secret-2").json()["role"] == "quality"
    assert admin.get("/api/v1/users/nobody").status_code == 404
    assert admin.put("/api/v1/users/nobody/role", json={"role": "admin"}).status_code == 404


@pytest.mark.parametrize(("body", "field", "words"), [
    ({"username": "Bad Name", "role": "operator", "password": "long-enough-1"}, "username", "pattern"),
    ({"username": "x", "role": "operator", "password": "long-enough-1"}, "username", "at least 2"),
    ({"username": "okname", "role": "boss", "password": "long-enough-1"}, "role", "operator"),
    ({"username": "okname", "role": "operator", "password": "short"}, "password", "at least 10"),
    ({"username": "okname-long", "role": "operator", "password": "okname-long"}, None, "not be the username"),
])
def test_bad_user_input_is_422_with_a_reason(dashboard, body, field, words):
    base, _ = dashboard
    r = login(base, "ada").post("/api/v1/users", json=body)
    assert r.status_code == 422
    errors = r.json()["detail"]
    hit = [e for e in errors if field is None or e["loc"][-1] == field]
    assert hit and words in hit[0]["msg"], errors


def test_the_last_admin_stays(dashboard):
    base, _ = dashboard
    admin = login(base, "ada")
    assert admin.post("/api/v1/users/ada/disable").status_code == 409
    assert admin.put("/api/v1/users/ada/role", json={"role": "operator"}).status_code == 409
    admin.post("/api/v1/users", json={"username": "root2", "role": "admin", "password": "root2-secret"})
    assert admin.put("/api/v1/users/root2/role", json={"role": "technician"}).json()["role"] == "technician"
    assert admin.post("/api/v1/users/root2/disable").json()["disabled"] is True


def test_tokens_create_use_revoke(dashboard, web_store):
    base, _ = dashboard
    admin = login(base, "ada")
    r = admin.post("/api/v1/users/tess/tokens", json={"label": "line-bot"})
    assert r.status_code == 201
    created = r.json()
    token = created["token"]
    assert created["active"] and created["expires_at"] is None and created["username"] == "tess"
    listed = admin.get("/api/v1/tokens", params={"username": "tess"}).json()
    assert [t["id"] for t in listed] == [created["id"]] and token not in json.dumps(listed)  # shown once
    bot = bearer(base, token)
    me = bot.get(LOGIN).json()
    assert me["via"] == "token" and me["username"] == "tess" and me["csrf_token"] is None
    assert bot.get("/api/v1/users").status_code == 403  # a technician's token can do what a technician can
    assert admin.delete(f"/api/v1/tokens/{created['id']}").status_code == 204
    r = bot.get(LOGIN)
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    assert admin.get("/api/v1/tokens", params={"active": "false"}).json()[0]["revoked_at"] is not None
    assert admin.delete("/api/v1/tokens/0000000000000000").status_code == 404
    assert bearer(base, "forged").get(LOGIN).status_code == 401


def test_tokens_expire_and_die_with_their_user(dashboard, web_store):
    base, _ = dashboard
    admin = login(base, "ada")
    token = admin.post("/api/v1/users/olga/tokens", json={"label": "short", "expires_in_days": 1}).json()["token"]
    admin_tok = admin_token(web_store)
    assert bearer(base, token).get(LOGIN).status_code == 200
    real_clock = web_store.clock
    web_store.clock = lambda: real_clock() + timedelta(days=1, seconds=1)
    try:
        assert bearer(base, token).get(LOGIN).status_code == 401
        assert bearer(base, admin_tok).get(LOGIN).status_code == 200  # no expiry
    finally:
        web_store.clock = real_clock
    other = web_store.create_api_token("quinn", "q", actor="test", expires_at=utcnow() + timedelta(days=9))
    assert bearer(base, other).get(LOGIN).status_code == 200
    bearer(base, admin_tok).post("/api/v1/users/quinn/disable").raise_for_status()
    assert bearer(base, other).get(LOGIN).status_code == 401
    assert admin.post("/api/v1/users/quinn/tokens", json={"label": "x"}).status_code == 409


# --- station users ------------------------------------------------------------------------------------------


def _cli(argv, monkeypatch, stdin=""):
    parser = argparse.ArgumentParser(prog="station")
    add_users_parser(parser.add_subparsers(dest="command", required=True))
    monkeypatch.setattr("sys.stdin", io.StringIO(stdin))
    args = parser.parse_args(argv)
    return args.func(args)


def test_cli_users_end_to_end(tmp_path, monkeypatch, capsys):
    url = f"sqlite:///{tmp_path / 'station.db'}"
    monkeypatch.setenv("NTARS_DB", url)  # the default --db
    monkeypatch.setattr("station.cli.users.Passwords", lambda: FAST_PASSWORDS)
    assert _cli(["users", "create-admin", "boss", "--password-stdin"], monkeypatch, "boss-secret-1\n") == 0
    assert _cli(["users", "create-admin", "boss", "--password-stdin"], monkeypatch, "boss-secret-1\n") == 1
    assert "already exists" in capsys.readouterr().err
    assert _cli(["users", "add", "shorty", "--role", "operator", "--password-stdin"], monkeypatch, "short\n") == 1
    assert "at least 10" in capsys.readouterr().err

    answers = iter(["pat-secret-1", "pat-secret-2"])  # typed twice, differently
    monkeypatch.setattr("getpass.getpass", lambda prompt="": next(answers))
    assert _cli(["users", "add", "pat", "--role", "technician"], monkeypatch) == 1
    assert "differ" in capsys.readouterr().err
    answers = iter(["pat-secret-1", "pat-secret-1"])
    assert _cli(["users", "add", "pat", "--role", "technician"], monkeypatch) == 0
    assert _cli(["users", "add", "gen", "--role", "quality", "--generate-password"], monkeypatch) == 0
    gen_password = capsys.readouterr().out.split("password: ")[1].strip()

    assert _cli(["users", "list", "--json"], monkeypatch) == 0
    rows = json.loads(capsys.readouterr().out)
    assert {r["username"]: r["role"] for r in rows} == {"boss": "admin", "pat": "technician", "gen": "quality"}
    assert _cli(["users", "token", "pat", "--label", "ci", "--db", url], monkeypatch) == 0
    token = capsys.readouterr().out.strip()
    assert _cli(["users", "--db", url, "disable", "gen"], monkeypatch) == 0
    assert _cli(["users", "list"], monkeypatch) == 0
    table = capsys.readouterr().out
    assert "gen" in table and "pat" in table and "technician" in table

    with pytest.raises(SystemExit):
        _cli(["users", "add", "Not Valid", "--role", "operator"], monkeypatch)
    with pytest.raises(SystemExit):
        _cli(["users", "add", "fine", "--role", "boss"], monkeypatch)

    # what the CLI made works on a dashboard over the same store
    store = RecordStore(url)
    try:
        with live_dashboard(store) as (base, _):
            assert _login(base, "boss", "boss-secret-1").json()["role"] == "admin"
            assert _login(base, "pat", "pat-secret-1").status_code == 200
            assert _login(base, "gen", gen_password).status_code == 401  # disabled
            assert bearer(base, token).get(LOGIN).json()["username"] == "pat"
    finally:
        store.close()
    assert [e.actor.startswith("cli") for e in _audit(url)].count(True) >= 5


def _audit(url):
    import sqlalchemy as sa

    from db.schema import audit_events

    engine = sa.create_engine(url)
    try:
        with engine.connect() as conn:
            return conn.execute(sa.select(audit_events)).all()
    finally:
        engine.dispose()


# --- the login and admin pages, in headless Chromium --------------------------------------------------------


@pytest.fixture
def page(browser):
    ctx = browser.new_context()
    pg = ctx.new_page()
    pg.set_default_timeout(10_000)
    yield pg
    ctx.close()


def _page_login(page, base, username, password, next_path=None):
    page.goto(f"{base}/login" + (f"?next={next_path}" if next_path else ""))
    page.fill("#username", username)
    page.fill("#password", password)
    page.click("#submit")


def test_login_page_goes_to_next_only_if_local(dashboard, page):
    base, _ = dashboard
    page.goto(f"{base}/admin")
    assert page.url == f"{base}/login?next=/admin"  # no session: to the login page, remembering where
    page.fill("#username", "ada")
    page.fill("#password", "not-it-at-all")
    page.click("#submit")
    page.wait_for_selector("#message:not([hidden])")
    assert "Wrong user name or password" in page.inner_text("#message")
    page.fill("#password", password_of("ada"))
    page.click("#submit")
    page.wait_for_url(f"{base}/admin")
    # leave the admin page first: its requests still in flight would meet the cleared session with a 401 and
    # send the page back to /login?next=/admin, racing the login below
    page.goto("about:blank")
    page.context.clear_cookies()
    _page_login(page, base, "olga", password_of("olga"), next_path="//evil.example/x")
    page.wait_for_url(f"{base}/")


def test_admin_page_manages_users_and_tokens(dashboard, page, web_store):
    base, _ = dashboard
    _page_login(page, base, "ada", password_of("ada"), next_path="/admin")
    page.wait_for_selector("#users tr[data-user=olga]")
    page.fill("#new-username", "nina")
    page.select_option("#new-role", "technician")
    page.fill("#new-password", "nina-secret-1")
    page.click("#add-user button")
    page.wait_for_selector("#users tr[data-user=nina]")
    assert web_store.get_user("nina")["role"] == "technician"

    page.select_option("#users tr[data-user=nina] select", "quality")
    page.wait_for_selector("#notice:has-text('nina is now quality')")
    assert web_store.get_user("nina")["role"] == "quality"

    page.select_option("#token-user", "nina")
    page.fill("#token-label", "mes-bridge")
    page.click("#add-token button")
    page.wait_for_selector("#new-token:not([hidden])")
    token = page.input_value("#new-token-value")
    assert bearer(base, token).get(LOGIN).json()["username"] == "nina"
    row = page.wait_for_selector("#tokens tr:has-text('mes-bridge')")
    assert token not in row.inner_text()

    page.on("dialog", lambda d: d.accept())
    page.click("#tokens tr:has-text('mes-bridge') button")
    page.wait_for_selector("#tokens tr.disabled:has-text('mes-bridge')")
    assert bearer(base, token).get(LOGIN).status_code == 401
    page.click("#users tr[data-user=nina] button:has-text('Disable')")
    page.wait_for_selector("#users tr.disabled[data-user=nina]")
    assert web_store.get_user("nina")["disabled_at"] is not None
    assert page.query_selector("#users tr[data-user=ada] button:has-text('Disable')") is None  # not oneself


def test_admin_page_refuses_an_operator(dashboard, page):
    base, _ = dashboard
    _page_login(page, base, "olga", password_of("olga"), next_path="/admin")
    page.wait_for_selector("#message:not([hidden])")
    assert "may not manage users" in page.inner_text("#message")
    assert "Admin" not in page.inner_text("#nav")



def test_a_refused_password_is_not_echoed_in_the_validation_error(dashboard):
    base, _ = dashboard
    ada = login(base, "ada")
    secret = "short-Zq9"  # under the 10-character minimum: refused with 422
    r = ada.post("/api/v1/users", json={"username": "newbie", "role": "operator", "password": secret})
    assert r.status_code == 422 and "password" in r.text
    assert secret not in r.text
    r = httpx.post(f"{base}/api/v1/session", json={"username": "ada", "password": ""})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "password"
