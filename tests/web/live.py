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

# cheap argon2 parameters for tests only; the product uses the library's defaults
FAST_PASSWORDS = Passwords(PasswordHasher(time_cost=1, memory_cost=1024, parallelism=1))
USERS = {"olga": "operator", "tess": "technician", "quinn": "quality", "ada": "admin"}


def password_of(username: str) -> str:
    return f"{username}-pw-123"


def seed_users(store, passwords: Passwords = FAST_PASSWORDS) -> None:
    for name, role in USERS.items():
        if store.get_user(name) is None:
            store.create_user(name, role, passwords.hash(password_of(name)), actor="test")


@contextmanager
def serve(app):
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=0, log_level="warning", lifespan="on"))
    thread = threading.Thread(target=server.run, name="uvicorn", daemon=True)
    thread.start()
    deadline = time.monotonic() + 10
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise RuntimeError("the dashboard did not start")
        time.sleep(0.01)
    port = server.servers[0].sockets[0].getsockname()[1]
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(10)


@contextmanager
def live_dashboard(store, hub=None, **cfg):
    seed_users(store)
    app = create_app(WebConfig(db_url="(given)", **cfg), store, hub=hub, passwords=FAST_PASSWORDS)
    with serve(app) as base:
        yield base, app
