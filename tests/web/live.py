"""A real dashboard on a real socket: uvicorn in a thread on 127.0.0.1, an ephemeral port."""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager

import uvicorn
from argon2 import PasswordHasher

from web.app import create_app
from web.config import WebConfig
from web.security import Passwords
from web.serving import server_config

# cheap argon2 parameters for tests only; the product uses the library's defaults
FAST_PASSWORDS = Passwords(PasswordHasher(time_cost=1, memory_cost=1024, parallelism=1))
USERS = {"olga": "operator", "tess": "technician", "quinn": "quality", "ada": "admin", "svc.st1": "station"}


def password_of(username: str) -> str:
    return f"{username}-pw-123"


def seed_users(store, passwords: Passwords = FAST_PASSWORDS) -> None:
    for name, role in USERS.items():
        if store.get_user(name) is None:  # the station account is bound to st1 (and can never log in)
            store.create_user(name, role, passwords.hash(password_of(name)), actor="test",
                              station="st1" if role == "station" else None)


def station_token(store, station: str, username: str | None = None) -> str:
    """An API token of the station account bound to `station` (created on first use), as deploy/init.sh does."""
    username = username or f"svc.{station.lower()}"[:32]
    if store.get_user(username) is None:
        store.create_user(username, "station", "!", actor="test", station=station)
    return store.create_api_token(username, f"station service {station}", actor="test")


@contextmanager
def serve(app):
    # the transport settings `station web` uses (web/serving.py), on an ephemeral port of 127.0.0.1
    cfg = app.state.cfg.model_copy(update={"host": "127.0.0.1", "port": 0})
    server = uvicorn.Server(server_config(app, cfg, lifespan="on"))
    thread = threading.Thread(target=server.run, name="uvicorn", daemon=True)
    thread.start()
    deadline = time.monotonic() + 10
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise RuntimeError("the dashboard did not start")
        time.sleep(0.01)
    port = server.servers[0].sockets[0].getsockname()[1]
    try:
        yield f"{'https' if cfg.tls_cert else 'http'}://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(10)


@contextmanager
def live_dashboard(store, hub=None, **cfg):
    seed_users(store)
    app = create_app(WebConfig(db_url="(given)", **cfg), store, hub=hub, passwords=FAST_PASSWORDS)
    with serve(app) as base:
        yield base, app


# --- the app's API routes, for the generic permission, CSRF and schema tests --------------------------------

API_PREFIX = "/api/v1"
# the only API routes anyone may call without a permission: logging in, out, and asking who one is
PUBLIC_API = {("POST", "/api/v1/session"), ("DELETE", "/api/v1/session"), ("GET", "/api/v1/session")}
UNSAFE_METHODS = ("POST", "PUT", "PATCH", "DELETE")


def route_permissions(route) -> set[str]:
    """The permissions a route's `require` dependencies name, found through nested dependencies too."""
    found: set[str] = set()
    stack = list(route.dependant.dependencies)
    while stack:
        dep = stack.pop()
        perm = getattr(dep.call, "permission", None)
        if perm is not None:
            found.add(perm)
        stack.extend(dep.dependencies)
    return found


def flat_routes(app) -> list[tuple[object, object]]:
    """(effective route, original route) for every route of the app. FastAPI >= 0.16x keeps included routers
    as nested objects in `app.routes`; its `iter_route_contexts` yields each route with the prefix and the
    router's dependencies applied, which is what a request meets."""
    try:
        from fastapi.routing import iter_route_contexts
    except ImportError:  # older FastAPI: app.routes is already flat
        return [(r, r) for r in app.routes]
    return [(ctx, ctx.original_route) for ctx in iter_route_contexts(app.routes)]


def api_operations(app) -> list[tuple[str, str, object]]:
    """(method, path, route) for every HTTP operation under /api/v1, in a stable order."""
    from fastapi.routing import APIRoute

    ops = [(m, r.path, r) for r, original in flat_routes(app)
           if isinstance(original, APIRoute) and (r.path or "").startswith(API_PREFIX)
           for m in sorted(set(r.methods or ()) - {"HEAD", "OPTIONS"})]
    return sorted(ops, key=lambda o: (o[1], o[0]))


def sample_url(route) -> str:
    """The route's path with every parameter filled by a value no real object has: the request reaches the
    route's dependencies (where the permission is checked) and then fails validation or finds nothing."""
    path = route.path
    for p in route.dependant.path_params:
        path = path.replace("{" + p.name + ":path}", "zz-matrix").replace("{" + p.name + "}", "zz-matrix")
    return path


def probe(client, method: str, url: str, **kw) -> tuple[int, str]:
    """Send one request and return (status, start of body) without waiting for a streaming body to end
    (an event stream never does)."""
    with client.stream(method, url, **kw) as r:
        body = b""
        if r.headers.get("content-type", "").startswith("application/json"):
            body = r.read()[:500]
        return r.status_code, body.decode("utf-8", "replace")
