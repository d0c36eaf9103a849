"""Migrations run from an empty database on open, are idempotent, and build exactly db.schema."""

from __future__ import annotations

import sqlalchemy as sa
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext

from db.engine import make_engine
from db.schema import RECORD_TABLES, metadata
from db.store import RecordStore


def test_open_migrates_empty_database_to_head(empty_db_url):
    db_url = empty_db_url
    engine = make_engine(db_url)
    with engine.connect() as conn:
        assert sa.inspect(conn).get_table_names() == []
    engine.dispose()
    RecordStore(db_url).close()
    RecordStore(db_url).close()  # second open: already at head, nothing to do
    engine = make_engine(db_url)
    with engine.connect() as conn:
        assert MigrationContext.configure(conn).get_current_revision() == "0007"
        names = set(sa.inspect(conn).get_table_names())
        roles = {r.name for r in conn.execute(sa.text("SELECT name FROM roles"))}
    engine.dispose()
    assert set(metadata.tables) <= names
    assert roles == {"operator", "technician", "quality", "admin", "station"}


def test_migrated_schema_matches_table_definitions(store):
    with store.engine.connect() as conn:
        ctx = MigrationContext.configure(conn, opts={"compare_type": True})
        diffs = [d for d in compare_metadata(ctx, metadata) if not _ignorable(d)]
    assert diffs == []


def _ignorable(diff) -> bool:
    # The alembic_version table is Alembic's own, not part of db.schema.
    return diff[0] == "remove_table" and diff[1].name == "alembic_version"


def test_append_only_triggers_installed_on_every_record_table(store):
    with store.engine.connect() as conn:
        if store.dialect == "sqlite":
            q = "SELECT tbl_name FROM sqlite_master WHERE type = 'trigger'"
        else:
            q = "SELECT event_object_table FROM information_schema.triggers"
        tables = {r[0] for r in conn.execute(sa.text(q))}
    assert tables == set(RECORD_TABLES)


def test_sqlite_durability_settings(store):
    with store.engine.connect() as conn:
        if store.dialect == "sqlite":
            assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
            assert conn.exec_driver_sql("PRAGMA synchronous").scalar() == 2  # FULL
            assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
        else:
            assert conn.exec_driver_sql("SHOW synchronous_commit").scalar() == "on"


def test_schema_head_constant_matches_the_migration_scripts():
    from alembic.script import ScriptDirectory

    from db.engine import SCHEMA_HEAD, alembic_config

    assert ScriptDirectory.from_config(alembic_config()).get_current_head() == SCHEMA_HEAD
