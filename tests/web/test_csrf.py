"""CSRF, generically: every unsafe API operation (whoever added it) refuses a session request that does not
echo the session's CSRF token, and accepts a bearer token without one (a browser never sends that header on
its own, so there is nothing to forge)."""

from __future__ import annotations

import pytest

from tests.web.conftest import admin_token, bearer, login
from tests.web.live import UNSAFE_METHODS, api_operations, probe, route_permissions, sample_url
from web.permissions import allowed

CSRF_WORDS = "CSRF token missing or wrong"
LOGIN = ("POST", "/api/v1/session")  # makes the session, so it has no CSRF token to check yet


def _unsafe(app, admin_may: bool = False):
    """`admin_may`: only the operations an admin's permissions allow (not a station's report)."""
    ops = [(m, p, r) for m, p, r in api_operations(app) if m in UNSAFE_METHODS and (m, p) != LOGIN
           and (not admin_may or all(allowed("admin", perm) for perm in route_permissions(r)))]
    assert len(ops) >= 5, ops  # the users routes alone have more: an empty list would pass vacuously
    return ops


@pytest.mark.parametrize("header", [None, "wrong-token", "other-session"])
def test_unsafe_requests_with_a_session_need_the_csrf_token(dashboard, header):
    base, app = dashboard
    client = login(base, "ada")  # admin: holds every permission, so only CSRF can refuse
    if header is None:
        del client.headers["X-CSRF-Token"]
    elif header == "other-session":  # a real token, of someone else's session
        client.headers["X-CSRF-Token"] = login(base, "olga").headers["X-CSRF-Token"]
    else:
        client.headers["X-CSRF-Token"] = header
    wrong = []
    for method, path, route in _unsafe(app):
        status, body = probe(client, method, sample_url(route), json={})
        if status != 403 or CSRF_WORDS not in body:
            wrong.append(f"{method} {path}: {status} {body[:120]}")
    assert not wrong, "accepted without the right X-CSRF-Token:\n" + "\n".join(wrong)
    assert client.get("/api/v1/session").status_code == 200  # a refused logout did not log out


def test_unsafe_requests_with_the_right_csrf_token_pass_the_check(dashboard):
    base, app = dashboard
    client = login(base, "ada")
    wrong = []
    for method, path, route in _unsafe(app, admin_may=True):
        if (method, path) == ("DELETE", "/api/v1/session"):
            continue  # would log the client out for the rest of the loop
        status, body = probe(client, method, sample_url(route), json={})
        if status in (401, 403):
            wrong.append(f"{method} {path}: {status} {body[:120]}")
    assert not wrong, "\n".join(wrong)


def test_bearer_token_needs_no_csrf(dashboard, web_store):
    base, app = dashboard
    client = bearer(base, admin_token(web_store))
    wrong = []
    for method, path, route in _unsafe(app, admin_may=True):
        status, body = probe(client, method, sample_url(route), json={})
        if status in (401, 403):
            wrong.append(f"{method} {path}: {status} {body[:120]}")
    assert not wrong, "\n".join(wrong)
    # a session cookie riding along with a bearer token changes nothing: the token decides
    session = login(base, "olga")
    r = session.post("/api/v1/users", json={}, headers={"Authorization": f"Bearer {admin_token(web_store)}",
                                                         "X-CSRF-Token": ""})
    assert r.status_code == 422
