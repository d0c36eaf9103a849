"""Every records test takes `db_url`, over SQLite (a temp file) and PostgreSQL (a temp database).

`db_url` is already migrated (a copy of a template migrated once per session, which saves a migration per
test); `empty_db_url` is a database with nothing in it, for the migration tests.
"""

from __future__ import annotations

import shutil

import pytest
from sqlalchemy.engine import make_url

from db.store import RecordStore
from tests.db.pg import temp_database

ENGINES = ["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)]


@pytest.fixture(scope="session")
def sqlite_template(tmp_path_factory):
    path = tmp_path_factory.mktemp("template") / "records.sqlite"
    RecordStore(f"sqlite:///{path}").close()  # the last close checkpoints the WAL into the file
    return path


@pytest.fixture(scope="session")
def pg_template():
    with temp_database("records_tmpl") as url:
        RecordStore(url).close()
        yield make_url(url).database


@pytest.fixture(params=ENGINES)
def empty_db_url(request, tmp_path):
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'var' / 'records.sqlite'}"
    else:
        with temp_database() as url:
            yield url


@pytest.fixture(params=ENGINES)
def db_url(request, tmp_path):
    if request.param == "sqlite":
        target = tmp_path / "var" / "records.sqlite"
        target.parent.mkdir()
        shutil.copyfile(request.getfixturevalue("sqlite_template"), target)
        yield f"sqlite:///{target}"
    else:
        with temp_database(template=request.getfixturevalue("pg_template")) as url:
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
