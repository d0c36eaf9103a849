"""Dashboard tests run against a live server (real socket) over SQLite; tests marked for both engines take
`db_url` from the records tests' fixture."""

from __future__ import annotations

from contextlib import contextmanager

import httpx
import pytest

from db.store import RecordStore
from tests.db.conftest import db_url, empty_db_url, pg_template, sqlite_template  # noqa: F401
from tests.web.browser import browser  # noqa: F401 - the shared headless Chromium fixture
from tests.web.live import live_dashboard, password_of


@pytest.fixture
def web_store(tmp_path):
    s = RecordStore(f"sqlite:///{tmp_path / 'records.sqlite'}")
    yield s
    s.close()


@pytest.fixture
def dashboard(web_store):
    with live_dashboard(web_store, recordings_roots=[web_store_dir(web_store)]) as (base, app):
        yield base, app


def web_store_dir(store):
    from pathlib import Path

    return Path(store.engine.url.database).parent


def login(base: str, username: str) -> httpx.Client:
    """A client holding a session for `username`, sending the CSRF header on every request."""
    c = httpx.Client(base_url=base, timeout=10)
    r = c.post("/api/v1/session", json={"username": username, "password": password_of(username)})
    r.raise_for_status()
    c.headers["X-CSRF-Token"] = r.json()["csrf_token"]
    return c


def bearer(base: str, token: str) -> httpx.Client:
    """A client that authenticates with an API token only (no cookies, no CSRF header)."""
    return httpx.Client(base_url=base, timeout=10, headers={"Authorization": f"Bearer {token}"})


def admin_token(store, username: str = "ada", label: str = "tests") -> str:
    """An API token for a seeded user, issued through the store (as `station users token` does)."""
    return store.create_api_token(username, label, actor="test")


@contextmanager
def session(base: str, username: str):
    """`login` as a context manager: the client is closed whatever the test does."""
    c = login(base, username)
    try:
        yield c
    finally:
        c.close()
