"""The role-permission matrix, generically: every API route the app has (whoever added it) is called by every
role, and must answer 403 exactly when the role lacks the permission its `require` dependency names. A route
under /api/v1 with no `require` fails the deny-by-default test, so a new route cannot forget its check."""

from __future__ import annotations

import httpx
import pytest
from fastapi.routing import APIRoute, APIWebSocketRoute

from tests.web.conftest import bearer, login
from tests.web.live import (
    API_PREFIX,
    PUBLIC_API,
    USERS,
    api_operations,
    flat_routes,
    probe,
    route_permissions,
    sample_url,
    station_token,
)
from web.permissions import PERMISSIONS, ROLE_PERMISSIONS, allowed

USER_OF_ROLE = {role: name for name, role in USERS.items()}


def test_every_role_has_a_test_user():
    assert set(USER_OF_ROLE) == set(ROLE_PERMISSIONS)


def test_deny_by_default_every_api_route_requires_a_permission(dashboard):
    _, app = dashboard
    missing, unknown, unchecked = [], [], []
    for route, original in flat_routes(app):
        path = getattr(route, "path", None) or ""
        if not path.startswith(API_PREFIX):
            continue
        if not isinstance(original, APIRoute | APIWebSocketRoute):
            unchecked.append(f"{type(original).__name__} {path}")
            continue
        methods = sorted(getattr(route, "methods", None) or {"WEBSOCKET"})
        perms = route_permissions(route)
        for m in methods:
            if (m, path) not in PUBLIC_API and not perms:
                missing.append(f"{m} {path}")
        unknown += [f"{path}: {p}" for p in perms if p not in PERMISSIONS]
    assert not missing, f"API routes without a require(permission) dependency: {missing}"
    assert not unknown, f"routes naming a permission web/permissions.py does not define: {unknown}"
    assert not unchecked, f"mounts or other routes under /api/v1 no permission test can see: {unchecked}"


def test_the_matrix_sees_the_users_routes(dashboard):
    """Guards the enumeration itself: if it found nothing, every matrix assertion would pass vacuously."""
    _, app = dashboard
    found = {(m, p): route_permissions(r) for m, p, r in api_operations(app)}
    assert found[("GET", "/api/v1/users")] == {"users.manage"}
    assert found[("DELETE", "/api/v1/tokens/{token_id}")] == {"users.manage"}
    assert len(found) >= 10


def test_anonymous_gets_401_everywhere(dashboard):
    base, app = dashboard
    c = httpx.Client(base_url=base, timeout=10)
    wrong = []
    for method, path, route in api_operations(app):
        if (method, path) in PUBLIC_API:
            continue
        status, body = probe(c, method, sample_url(route), **({} if method == "GET" else {"json": {}}))
        if status != 401:
            wrong.append(f"{method} {path}: {status} {body[:120]}")
    assert not wrong, "answered without a login:\n" + "\n".join(wrong)


@pytest.mark.parametrize("role", sorted(ROLE_PERMISSIONS))
def test_role_permission_matrix(dashboard, role):
    base, app = dashboard
    if role == "station":  # a station account has no session: it calls with its token
        client = bearer(base, station_token(app.state.store, "st1"))
    else:
        client = login(base, USER_OF_ROLE[role])
    wrong = []
    checked = 0
    for method, path, route in api_operations(app):
        perms = route_permissions(route)
        if not perms:
            continue  # the public session routes; the deny-by-default test fails any other
        checked += 1
        status, body = probe(client, method, sample_url(route), **({} if method == "GET" else {"json": {}}))
        lacking = sorted(p for p in perms if not allowed(role, p))
        if lacking and status != 403:
            wrong.append(f"{method} {path}: {role} lacks {lacking} but got {status} {body[:120]}")
        elif lacking and lacking[0] not in body:
            wrong.append(f"{method} {path}: 403 for {role} without naming {lacking[0]}: {body[:120]}")
        elif not lacking and status in (401, 403):
            wrong.append(f"{method} {path}: {role} holds {sorted(perms)} but got {status} {body[:120]}")
    assert checked, "no routes with a permission were found"
    assert not wrong, "\n".join(wrong)
    assert client.get("/api/v1/session").status_code == 200  # the session (or token) survived the sweep
