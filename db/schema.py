"""SQLAlchemy Core tables: the one description of the schema that the queries use.

The Alembic migrations in db/migrations create exactly these tables (a test compares them); the migrations
are frozen copies, so editing this file means adding a migration.
"""

from __future__ import annotations

from datetime import UTC, datetime

import sqlalchemy as sa
from sqlalchemy.types import TypeDecorator

metadata = sa.MetaData()

# Tables the application only ever INSERTs into; the migration installs triggers refusing UPDATE/DELETE.
RECORD_TABLES = (
    "units", "runs", "measurements", "parameters", "audit_events", "dispositions", "fixture_models",
    "fixture_checks", "station_keys", "chain_heads",
)


class UTCDateTime(TypeDecorator):
    """Timezone-aware UTC in and out on both engines (SQLite keeps naive UTC text, PostgreSQL timestamptz)."""

    impl = sa.DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect):
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError("naive datetime given to a UTC column")
        value = value.astimezone(UTC)
        return value.replace(tzinfo=None) if dialect.name == "sqlite" else value

    def process_result_value(self, value: datetime | None, dialect):
        if value is None:
            return None
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


def _chain_columns() -> list[sa.Column]:
    return [
        sa.Column("seq", sa.BigInteger, nullable=False, unique=True),
        sa.Column("prev_hash", sa.String(64), nullable=False),
        sa.Column("row_hash", sa.String(64), nullable=False, unique=True),
    ]


units = sa.Table(
    "units",
    metadata,
    sa.Column("serial", sa.String(64), primary_key=True),
    sa.Column("product", sa.String(64), nullable=False),
    sa.Column("first_seen", UTCDateTime, nullable=False),
)

runs = sa.Table(
    "runs",
    metadata,
    sa.Column("run_id", sa.Uuid, primary_key=True),
    *_chain_columns(),
    sa.Column("serial", sa.String(64), sa.ForeignKey("units.serial"), nullable=False),
    sa.Column("product", sa.String(64), nullable=False),
    sa.Column("attempt", sa.Integer, nullable=False),
    sa.Column("station", sa.String(64), nullable=False),
    sa.Column("bay", sa.String(64), nullable=False),
    sa.Column("slot", sa.Integer, nullable=False),
    sa.Column("operator", sa.String(64), nullable=False),
    sa.Column("recipe_name", sa.String(128), nullable=False),
    sa.Column("recipe_version", sa.String(64), nullable=False),
    sa.Column("recipe_sha256", sa.String(64), nullable=False),
    sa.Column("software_version", sa.String(64), nullable=False),
    sa.Column("fixture_id", sa.String(64), nullable=False),
    sa.Column("fixture_model_version", sa.Integer),  # the fixture model the run calibrated with (0004)
    sa.Column("started_at", UTCDateTime, nullable=False),
    sa.Column("ended_at", UTCDateTime, nullable=False),
    sa.Column("outcome", sa.String(16), nullable=False),
    sa.Column("failure_code", sa.String(64)),
    sa.Column("failure_message", sa.Text),
    sa.Column("mcap_path", sa.Text),
    sa.Column("mcap_sha256", sa.String(64)),
    sa.Column("mcap_size", sa.BigInteger),
    sa.Column("stored_at", UTCDateTime, nullable=False),
    sa.UniqueConstraint("serial", "attempt", name="uq_runs_serial_attempt"),
    sa.CheckConstraint("outcome IN ('PASS','FAIL','ERROR','ABORTED','INTERRUPTED')", name="ck_runs_outcome"),
    sa.Index("ix_runs_started_at", "started_at"),
    sa.Index("ix_runs_station_started", "station", "started_at"),
    sa.Index("ix_runs_recipe_started", "recipe_name", "started_at"),
    # covering (PostgreSQL): a unit's latest attempt and its outcome without visiting the table (yields)
    sa.Index("ix_runs_serial_attempt_outcome", "serial", "attempt", postgresql_include=["run_id", "outcome"]),
)

measurements = sa.Table(
    "measurements",
    metadata,
    sa.Column("run_id", sa.Uuid, sa.ForeignKey("runs.run_id"), primary_key=True),
    sa.Column("idx", sa.Integer, primary_key=True),
    sa.Column("name", sa.String(200), nullable=False),
    sa.Column("value", sa.Float),
    sa.Column("unit", sa.String(32), nullable=False),
    sa.Column("low", sa.Float),
    sa.Column("high", sa.Float),
    sa.Column("outcome", sa.String(8), nullable=False),
    # covering (PostgreSQL): a time window's runs joined to their values by index-only probes (analytics)
    sa.Index("ix_measurements_run_values", "run_id", "name", postgresql_include=["value", "low", "high", "unit"]),
)

parameters = sa.Table(
    "parameters",
    metadata,
    sa.Column("run_id", sa.Uuid, sa.ForeignKey("runs.run_id"), primary_key=True),
    sa.Column("idx", sa.Integer, primary_key=True),
    sa.Column("name", sa.String(200), nullable=False),
    sa.Column("source", sa.String(8), nullable=False),
    sa.Column("value", sa.Float, nullable=False),
    sa.Column("sigma", sa.Float),
    sa.Column("unit", sa.String(32), nullable=False),
    sa.Index("ix_parameters_run_values", "run_id", "name", "source", postgresql_include=["value", "unit"]),
)

audit_events = sa.Table(
    "audit_events",
    metadata,
    sa.Column("event_id", sa.Uuid, primary_key=True),
    *_chain_columns(),
    sa.Column("at", UTCDateTime, nullable=False),
    sa.Column("actor", sa.String(64), nullable=False),
    sa.Column("action", sa.String(64), nullable=False),
    sa.Column("target_table", sa.String(64), nullable=False),
    sa.Column("target_id", sa.String(64), nullable=False),
    sa.Column("before", sa.Text),  # canonical JSON, kept as text so the hash covers the exact bytes
    sa.Column("after", sa.Text),
    sa.Index("ix_audit_target", "target_table", "target_id"),
)

dispositions = sa.Table(
    "dispositions",
    metadata,
    sa.Column("disposition_id", sa.Uuid, primary_key=True),
    sa.Column("run_id", sa.Uuid, sa.ForeignKey("runs.run_id"), nullable=False),
    sa.Column("serial", sa.String(64), sa.ForeignKey("units.serial"), nullable=False),
    sa.Column("kind", sa.String(16), nullable=False),
    sa.Column("actor", sa.String(64), nullable=False),
    sa.Column("justification", sa.Text, nullable=False),
    sa.Column("new_outcome", sa.String(16)),
    sa.Column("details", sa.Text),
    sa.Column("at", UTCDateTime, nullable=False),
    sa.Column("audit_event_id", sa.Uuid, sa.ForeignKey("audit_events.event_id"), nullable=False),
    sa.CheckConstraint("kind IN ('override','retest','scrap','correction')", name="ck_dispositions_kind"),
    sa.Index("ix_dispositions_serial", "serial"),
    sa.Index("ix_dispositions_run", "run_id"),
)

# A fixture's metrology (station.calib.fixture.FixtureModel.to_dict(), with σ), versioned per fixture and
# in the hash chain like runs: a run names the version it calibrated with.
fixture_models = sa.Table(
    "fixture_models",
    metadata,
    sa.Column("model_id", sa.Uuid, primary_key=True),
    *_chain_columns(),
    sa.Column("fixture_id", sa.String(64), nullable=False),
    sa.Column("version", sa.Integer, nullable=False),
    sa.Column("model", sa.Text, nullable=False),  # canonical JSON, so the hash covers the exact bytes
    sa.Column("made_by", sa.String(64), nullable=False),
    sa.Column("made_at", UTCDateTime, nullable=False),
    sa.Column("recording_path", sa.Text),
    sa.Column("recording_sha256", sa.String(64)),
    sa.UniqueConstraint("fixture_id", "version", name="uq_fixture_models_version"),
)

# One check of a fixture against one of its models with the reference unit.
fixture_checks = sa.Table(
    "fixture_checks",
    metadata,
    sa.Column("check_id", sa.Uuid, primary_key=True),
    *_chain_columns(),
    sa.Column("fixture_id", sa.String(64), nullable=False),
    sa.Column("model_version", sa.Integer, nullable=False),
    sa.Column("at", UTCDateTime, nullable=False),
    sa.Column("made_by", sa.String(64), nullable=False),
    sa.Column("passed", sa.Boolean, nullable=False),
    sa.Column("residuals", sa.Text, nullable=False),  # canonical JSON
    sa.Column("recording_path", sa.Text),
    sa.Index("ix_fixture_checks_fixture_at", "fixture_id", "seq"),
)

# Each station's Ed25519 public key (db/signing.py), registered by the station itself on first use; the
# registration is also a `station.key` audit event in the chain, and verify checks the two against each other.
station_keys = sa.Table(
    "station_keys",
    metadata,
    sa.Column("station", sa.String(64), primary_key=True),
    sa.Column("public_key", sa.String(64), primary_key=True),  # raw 32 bytes, hex
    sa.Column("registered_at", UTCDateTime, nullable=False),
    sa.Column("audit_event_id", sa.Uuid, sa.ForeignKey("audit_events.event_id"), nullable=False),
)

# The head log (0006): chain heads of this database, each signed by the station that published it. Not in
# the chain itself (the signature, not a hash, is what protects a head); append-only like the records.
chain_heads = sa.Table(
    "chain_heads",
    metadata,
    sa.Column("head_id", sa.Uuid, primary_key=True),
    sa.Column("station", sa.String(64), nullable=False),
    sa.Column("chain", sa.String(16), nullable=False),  # "local" (a station's own store) or "central"
    sa.Column("seq", sa.BigInteger, nullable=False),
    sa.Column("row_hash", sa.String(64), nullable=False),
    sa.Column("at", UTCDateTime, nullable=False),
    sa.Column("public_key", sa.String(64), nullable=False),
    sa.Column("signature", sa.String(128), nullable=False),  # Ed25519 over db.signing.statement(), hex
    sa.Index("ix_chain_heads_station_seq", "station", "seq"),
)

roles = sa.Table(
    "roles",
    metadata,
    sa.Column("name", sa.String(32), primary_key=True),
    sa.Column("description", sa.Text, nullable=False),
)

users = sa.Table(
    "users",
    metadata,
    sa.Column("username", sa.String(64), primary_key=True),
    sa.Column("role", sa.String(32), sa.ForeignKey("roles.name"), nullable=False),
    sa.Column("password_hash", sa.Text, nullable=False),  # argon2 hash computed by the web layer
    sa.Column("created_at", UTCDateTime, nullable=False),
    sa.Column("disabled_at", UTCDateTime),
    # a station account's one station (0005): its token may report only as that station
    sa.Column("station", sa.String(64)),
    sa.CheckConstraint("(role = 'station') = (station IS NOT NULL)", name="ck_users_station_binding"),
)

# Which PostgreSQL login role is which station (0006, filled by `station records grant`): a trigger lets a bound
# role write only its own station's runs (and their measurements, parameters, dispositions). Empty on SQLite.
station_logins = sa.Table(
    "station_logins",
    metadata,
    sa.Column("role_name", sa.String(63), primary_key=True),
    sa.Column("station", sa.String(64), nullable=False),
)

api_tokens = sa.Table(
    "api_tokens",
    metadata,
    sa.Column("token_sha256", sa.String(64), primary_key=True),  # never the token itself
    sa.Column("username", sa.String(64), sa.ForeignKey("users.username"), nullable=False),
    sa.Column("label", sa.String(128), nullable=False),
    sa.Column("created_at", UTCDateTime, nullable=False),
    sa.Column("expires_at", UTCDateTime),
    sa.Column("revoked_at", UTCDateTime),
)

# Store-and-forward progress, kept in the *local* database: the highest local run seq known to be stored
# centrally, plus the last error so `station records forward-status` can show it from another process.
forward_state = sa.Table(
    "forward_state",
    metadata,
    sa.Column("target", sa.String(255), primary_key=True),
    sa.Column("forwarded_seq", sa.BigInteger, nullable=False),
    sa.Column("updated_at", UTCDateTime, nullable=False),
    sa.Column("last_error", sa.Text),
    sa.Column("last_error_at", UTCDateTime),
)

# The line's batch queue (kept in the central database so any station may take the next plate and a
# restarted dashboard forgets nothing). Work state, not records: rows change state, so no triggers here.
batches = sa.Table(
    "batches",
    metadata,
    sa.Column("batch_id", sa.Uuid, primary_key=True),
    sa.Column("created_at", UTCDateTime, nullable=False),
    sa.Column("created_by", sa.String(64), nullable=False),
    sa.Column("note", sa.String(500), nullable=False),
    sa.Column("total", sa.Integer, nullable=False),
)

batch_items = sa.Table(
    "batch_items",
    metadata,
    sa.Column("item_id", sa.BigInteger().with_variant(sa.Integer, "sqlite"), primary_key=True, autoincrement=True),
    sa.Column("batch_id", sa.Uuid, sa.ForeignKey("batches.batch_id"), nullable=False),
    sa.Column("position", sa.Integer, nullable=False),
    sa.Column("serial", sa.String(64), nullable=False),
    sa.Column("state", sa.String(16), nullable=False),
    sa.Column("station", sa.String(64)),
    sa.Column("bay", sa.String(64)),
    sa.Column("command_id", sa.String(64)),
    sa.Column("acked", sa.Boolean, nullable=False, default=False),
    sa.Column("assigned_at", UTCDateTime),
    sa.Column("finished_at", UTCDateTime),
    sa.Column("outcome", sa.String(16)),
    sa.Column("run_id", sa.String(64)),
    sa.Column("tries", sa.Integer, nullable=False, default=0),
    sa.Column("message", sa.String(500)),
    sa.CheckConstraint("state IN ('queued','assigned','done','refused','cancelled')", name="ck_batch_items_state"),
    sa.Index("ix_batch_items_state", "state", "item_id"),
    sa.Index("ix_batch_items_batch", "batch_id"),
    sa.Index("ix_batch_items_command", "command_id"),
    sa.Index("ix_batch_items_serial", "serial"),
)
