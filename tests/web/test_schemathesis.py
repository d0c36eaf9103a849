"""Schemathesis against the live dashboard's /openapi.json with every role's credentials (admin, technician,
operator, quality, a station's token, and nobody's): no operation may answer with a server error, whatever valid
or invalid input it gets, and answers must match the documented content types and schemas. Operations other
engineers add are picked up from the spec.

Bounded to a few minutes: the admin, who reaches every operation's body, gets about 700 requests in all; each
other role about 200 (it is refused early by most operations, so fewer examples find what there is)."""

from __future__ import annotations

import tempfile

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import content_type_conformance, response_schema_conformance

from db.store import RecordStore
from tests.web.live import live_dashboard
from web.app import create_app
from web.config import WebConfig


@pytest.fixture(scope="module")
def live_api(tmp_path_factory):
    root = tmp_path_factory.mktemp("schemathesis")
    store = RecordStore(f"sqlite:///{root / 'records.sqlite'}")
    try:
        with live_dashboard(store, recordings_roots=[root]) as (base, app):
            tokens = {role: store.create_api_token(user, "schemathesis", actor="test") for role, user in ROLES.items()}
            yield base, tokens, app
    finally:
        store.close()


def _spec() -> dict:
    """The app's OpenAPI document, built at collection so each operation becomes its own test. (Schemathesis'
    lazy `from_fixture` loader would fetch it from the live server, but it breaks on pytest 9.) The live
    server serves the same document; `test_the_spec_is_the_live_one` checks that."""
    with tempfile.TemporaryDirectory() as d:
        store = RecordStore(f"sqlite:///{d}/spec.sqlite")
        try:
            return create_app(WebConfig(db_url="(given)"), store).openapi()
        finally:
            store.close()


SPEC = _spec()
# about 700 requests in all for the admin, however many operations the app grows to: 8 to 25 examples per
# operation; about 200 for each other role: 3 to 8
_OPERATIONS = sum(len(ops) for ops in SPEC["paths"].values())
MAX_EXAMPLES = max(8, min(25, 700 // max(1, _OPERATIONS)))
OTHER_EXAMPLES = max(3, min(8, 200 // max(1, _OPERATIONS)))
# the seeded users of tests/web/live.py, one per role; svc.st1 is the station account bound to st1
ROLES = {"admin": "ada", "technician": "tess", "operator": "olga", "quality": "quinn", "station": "svc.st1"}
OTHER_ROLES = [*(r for r in ROLES if r != "admin"), "anonymous"]


def _never_ends(ctx) -> bool:
    """Event streams: a request would wait for the stream's end, which does not come."""
    responses = (ctx.operation.definition.raw or {}).get("responses", {})
    return any("text/event-stream" in (r.get("content") or {}) for r in responses.values())


schema = (
    schemathesis.openapi.from_dict(SPEC)
    .exclude(_never_ends)
    .exclude(path_regex=r"/stream$")  # in case a stream does not declare its media type
    .exclude(method="DELETE", path="/api/v1/session")  # logging out is not worth fuzzing, and has no body
)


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


def _call(case, live_api, role: str) -> None:
    base, tokens, _ = live_api
    case.call_and_validate(
        base_url=base,
        headers={"Authorization": f"Bearer {tokens[role]}"} if role in tokens else {},
        checks=[not_a_server_error, content_type_conformance, schema_conformance],
        timeout=10,
    )


_HEALTH = [HealthCheck.too_slow, HealthCheck.filter_too_much, HealthCheck.function_scoped_fixture]


@schema.parametrize()
@settings(max_examples=MAX_EXAMPLES, deadline=3000, suppress_health_check=_HEALTH)
def test_api_conforms_and_never_fails(case, live_api):
    _call(case, live_api, "admin")


@pytest.mark.parametrize("role", OTHER_ROLES)
@schema.parametrize()
@settings(max_examples=OTHER_EXAMPLES, deadline=3000, suppress_health_check=_HEALTH)
def test_api_never_fails_for_any_role(case, live_api, role):
    _call(case, live_api, role)


def test_the_spec_is_the_live_one(live_api):
    """The fuzzing test above is only as good as the spec: if it listed nothing, nothing would be tested."""
    base, tokens, _ = live_api
    token = tokens["admin"]
    assert httpx.get(f"{base}/openapi.json").status_code == 401  # not without a login
    assert httpx.get(f"{base}/openapi.json", headers={"Authorization": f"Bearer {token}"}).json() == SPEC
    paths = SPEC["paths"]
    assert "/api/v1/users" in paths and "/api/v1/tokens/{token_id}" in paths
    assert all("password_hash" not in str(v) for v in paths.values())
