"""Every records test takes `db_url`, over SQLite (a temp file) and PostgreSQL (a temp database)."""

from __future__ import annotations

import pytest

from db.store import RecordStore
from tests.db.pg import temp_database

ENGINES = ["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)]


@pytest.fixture(params=ENGINES)
def db_url(request, tmp_path):
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'var' / 'records.sqlite'}"
    else:
        with temp_database() as url:
            yield url


@pytest.fixture
def store(db_url):
    s = RecordStore(db_url)
    yield s
    s.close()


@pytest.fixture
def quality_user(store) -> str:
    store.create_user("qe1", "quality", "$argon2id$v=19$m=65536,t=3,p=4$fake$fake", actor="admin")
    return "qe1"
