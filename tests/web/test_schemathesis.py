"""Schemathesis against the live dashboard's /openapi.json with every role's credentials (admin, technician,
operator, quality, a station's token, and nobody's): no operation may answer with a server error, whatever valid
or invalid input it gets, and answers must match the documented content types and schemas. Operations other
engineers add are picked up from the spec.

Bounded by who gets past the permission check. Each operation's cases (Schemathesis' coverage phase: boundary
and invalid values of every parameter and body field, plus MAX_EXAMPLES fuzzed ones) are generated once and
sent as every role whose permissions the route's `require` dependencies grant (web/permissions.py, read from the
app's routes): those are the requests that reach the handler and its body. A role the route refuses is answered
401/403 before any of that, whatever the input, so it gets only OTHER_EXAMPLES fuzzed cases per operation, in
`test_refused_roles_are_refused_cleanly`, which also fails if a refused role is ever answered with a success
(then the table is not what the route does, and the bound would be hiding a reachable body). A request with a
method the path does not have is answered 405 by the router before anyone is asked who they are, so it is sent
once, not once per role. The first role that reaches an operation (the admin, unless it is a station's) gets
every fuzzed case; the other roles that reach it get every coverage case and one fuzzed case in three (chosen by
the case's content), about what they got when each role had its own test. An operation the table does not know
is fuzzed fully as every role.

What that leaves out: two thirds of the fuzzed cases as the second and later roles that reach an operation; the
coverage phase's values as a refused role (when every role had its own test those were 8,000 requests, 57% of
the module's, and every one was answered 401, 403 or 405); and so the one input-dependent thing a refusal does
(a refused station report is recorded under its path's station) meets fuzzed station names only."""

from __future__ import annotations

import http.cookiejar
import tempfile
import zlib

import httpx
import pytest
import requests
import schemathesis
from fastapi.routing import APIRoute
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error
from schemathesis.core import NotSet
from schemathesis.generation.meta import TestPhase
from schemathesis.specs.openapi.checks import content_type_conformance, response_schema_conformance

from db.store import RecordStore
from tests.web.live import flat_routes, live_dashboard, route_permissions
from web.app import create_app
from web.config import WebConfig
from web.permissions import allowed


@pytest.fixture(scope="module")
def live_api(tmp_path_factory):
    root = tmp_path_factory.mktemp("schemathesis")
    store = RecordStore(f"sqlite:///{root / 'records.sqlite'}")
    try:
        with live_dashboard(store, recordings_roots=[root]) as (base, _app), requests.Session() as session:
            # one keep-alive connection instead of a new one for each request; no cookie is kept, so a request
            # carries only the credentials it is given (a login a fuzzed case might achieve stays its own)
            session.cookies.set_policy(http.cookiejar.DefaultCookiePolicy(allowed_domains=[]))
            tokens = {role: store.create_api_token(user, "schemathesis", actor="test") for role, user in ROLES.items()}
            yield base, tokens, session
    finally:
        store.close()


def _app_facts() -> tuple[dict, dict[tuple[str, str], frozenset[str]]]:
    """The app's OpenAPI document, built at collection so each operation becomes its own test, and the
    permissions each route's dependencies require. (Schemathesis' lazy `from_fixture` loader would fetch the
    document from the live server, but it breaks on pytest 9.) The live server serves the same document;
    `test_the_spec_is_the_live_one` checks that."""
    with tempfile.TemporaryDirectory() as d:
        store = RecordStore(f"sqlite:///{d}/spec.sqlite")
        try:
            app = create_app(WebConfig(db_url="(given)"), store)
            needs = {(method, route.path): frozenset(route_permissions(route))
                     for route, original in flat_routes(app) if isinstance(original, APIRoute)
                     for method in route.methods or ()}
            return app.openapi(), needs
        finally:
            store.close()


SPEC, NEEDS = _app_facts()
# about 700 fuzzed cases in all, however many operations the app grows to: 8 to 25 per operation, sent as the
# first role that reaches it (one in three also as the others that do); 3 to 8 per operation for the roles it
# refuses
_OPERATIONS = sum(len(ops) for ops in SPEC["paths"].values())
MAX_EXAMPLES = max(8, min(25, 700 // max(1, _OPERATIONS)))
OTHER_EXAMPLES = max(3, min(8, 200 // max(1, _OPERATIONS)))
# the seeded users of tests/web/live.py, one per role; svc.st1 is the station account bound to st1
ROLES = {"admin": "ada", "technician": "tess", "operator": "olga", "quality": "quinn", "station": "svc.st1"}
ALL_ROLES = [*ROLES, "anonymous"]


def reaching(operation) -> list[str]:
    """The roles the operation's route lets past its permission check: every role if it requires nothing (or
    is not among the app's routes, so its requirements are unknown), none but roles granted all it requires."""
    needs = NEEDS.get((operation.method.upper(), operation.path))
    if needs is None:
        return list(ALL_ROLES)
    return [role for role in ALL_ROLES if all(allowed(role if role in ROLES else None, p) for p in needs)]


def refused(operation) -> list[str]:
    return [role for role in ALL_ROLES if role not in reaching(operation)]


def _never_ends(ctx) -> bool:
    """Event streams: a request would wait for the stream's end, which does not come."""
    responses = (ctx.operation.definition.raw or {}).get("responses", {})
    return any("text/event-stream" in (r.get("content") or {}) for r in responses.values())


def _operations(config=None):
    return (
        schemathesis.openapi.from_dict(SPEC, config=config)
        .exclude(_never_ends)
        .exclude(path_regex=r"/stream$")  # in case a stream does not declare its media type
        .exclude(method="DELETE", path="/api/v1/session")  # logging out is not worth fuzzing, and has no body
    )


schema = _operations()
# for the refused roles: no coverage phase (its values never get past the permission check), fuzzed cases only
refusals = _operations(schemathesis.Config.from_dict({"phases": {"coverage": {"enabled": False}}})).include(
    lambda ctx: bool(refused(ctx.operation)))


def schema_conformance(ctx, response, case):
    """Responses match their documented schema, except a 422 whose `detail` is a sentence: the routes raise
    HTTPException(422, "...") for a rule the models cannot express (a window too long, since after until), while
    FastAPI documents every 422 as its validation error list. That is a documentation gap, not a broken answer;
    everything else is checked."""
    if response.status_code == 422:
        try:
            detail = response.json().get("detail")
        except Exception:
            detail = None
        if isinstance(detail, str) and detail:
            return None
    return response_schema_conformance(ctx, response, case)


def _call(case, live_api, role: str):
    base, tokens, session = live_api
    try:
        return case.call_and_validate(
            base_url=base,
            session=session,
            headers={"Authorization": f"Bearer {tokens[role]}"} if role in tokens else {},
            checks=[not_a_server_error, content_type_conformance, schema_conformance],
            timeout=10,
        )
    except BaseException as exc:
        exc.add_note(f"(sent as {role})")
        raise


def _fuzzed(case) -> bool:
    return case.meta is not None and case.meta.phase.name == TestPhase.FUZZING


def _digest(case) -> int:
    """The same number for the same case, in any run: which fuzzed cases the other roles get does not depend on
    the order Hypothesis draws or replays them in."""
    body = None if isinstance(case.body, NotSet) else case.body  # NOT_SET's repr is its address
    return zlib.crc32(repr((case.method, case.path_parameters, case.query, case.headers, body)).encode())


_HEALTH = [HealthCheck.too_slow, HealthCheck.filter_too_much, HealthCheck.function_scoped_fixture]
# 3 s a request, and a case is sent as up to every role
_DEADLINE = 3000 * len(ALL_ROLES)


@schema.parametrize()
@settings(max_examples=MAX_EXAMPLES, deadline=_DEADLINE, suppress_health_check=_HEALTH)
def test_api_conforms_and_never_fails(case, live_api):
    roles = reaching(case.operation)
    if case.method.upper() != case.operation.method.upper():
        roles = roles[:1]  # a method the path lacks: the router answers 405 before it asks who is calling
    elif _fuzzed(case) and _digest(case) % 3:
        roles = roles[:1]  # two fuzzed cases in three go to the first role only (see the module's docstring)
    for role in roles:
        _call(case, live_api, role)


@refusals.parametrize()
@settings(max_examples=OTHER_EXAMPLES, deadline=_DEADLINE, suppress_health_check=_HEALTH)
def test_refused_roles_are_refused_cleanly(case, live_api):
    for role in refused(case.operation):
        response = _call(case, live_api, role)
        assert not 200 <= response.status_code < 300, (
            f"{case.operation.label} answered {response.status_code} to {role}, whom its permissions refuse: "
            "the bound of this module assumes the route refuses it")


def test_the_spec_is_the_live_one(live_api):
    """The fuzzing tests above are only as good as the spec and the permission table they read: if either
    listed nothing, nothing would be tested."""
    base, tokens, _ = live_api
    token = tokens["admin"]
    assert httpx.get(f"{base}/openapi.json").status_code == 401  # not without a login
    assert httpx.get(f"{base}/openapi.json", headers={"Authorization": f"Bearer {token}"}).json() == SPEC
    paths = SPEC["paths"]
    assert "/api/v1/users" in paths and "/api/v1/tokens/{token_id}" in paths
    assert all("password_hash" not in str(v) for v in paths.values())
    operations = [(method.upper(), path) for path, ops in paths.items() for method in ops]
    assert all(op in NEEDS for op in operations)  # every operation's permissions are known, none guessed
    reached = {role for result in schema.get_all_operations() for role in reaching(result.ok())}
    assert reached == set(ALL_ROLES)  # every role gets some operation's bodies fuzzed
