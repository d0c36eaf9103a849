"""Initial records schema: units, runs, measurements, audit, dispositions, users; append-only triggers.

Revision ID: 0001
Revises:
Create Date: 2025-01-01
"""

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None

RECORD_TABLES = ("units", "runs", "measurements", "parameters", "audit_events", "dispositions")
TS = sa.DateTime(timezone=True)


def _chain() -> list[sa.Column]:
    return [
        sa.Column("seq", sa.BigInteger, nullable=False, unique=True),
        sa.Column("prev_hash", sa.String(64), nullable=False),
        sa.Column("row_hash", sa.String(64), nullable=False, unique=True),
    ]


def _tables() -> None:
    op.create_table(
        "units",
        sa.Column("serial", sa.String(64), primary_key=True),
        sa.Column("product", sa.String(64), nullable=False),
        sa.Column("first_seen", TS, nullable=False),
    )
    op.create_table(
        "runs",
        sa.Column("run_id", sa.Uuid, primary_key=True),
        *_chain(),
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
        sa.Column("started_at", TS, nullable=False),
        sa.Column("ended_at", TS, nullable=False),
        sa.Column("outcome", sa.String(16), nullable=False),
        sa.Column("failure_code", sa.String(64)),
        sa.Column("failure_message", sa.Text),
        sa.Column("mcap_path", sa.Text),
        sa.Column("mcap_sha256", sa.String(64)),
        sa.Column("mcap_size", sa.BigInteger),
        sa.Column("stored_at", TS, nullable=False),
        sa.UniqueConstraint("serial", "attempt", name="uq_runs_serial_attempt"),
        sa.CheckConstraint(
            "outcome IN ('PASS','FAIL','ERROR','ABORTED','INTERRUPTED')", name="ck_runs_outcome"
        ),
    )
    op.create_index("ix_runs_started_at", "runs", ["started_at"])
    op.create_index("ix_runs_station_started", "runs", ["station", "started_at"])
    op.create_index("ix_runs_recipe_started", "runs", ["recipe_name", "started_at"])
    op.create_table(
        "measurements",
        sa.Column("run_id", sa.Uuid, sa.ForeignKey("runs.run_id"), primary_key=True),
        sa.Column("idx", sa.Integer, primary_key=True),
        sa.Column("name", sa.String(200), nullable=False),
        sa.Column("value", sa.Float),
        sa.Column("unit", sa.String(32), nullable=False),
        sa.Column("low", sa.Float),
        sa.Column("high", sa.Float),
        sa.Column("outcome", sa.String(8), nullable=False),
    )
    op.create_table(
        "parameters",
        sa.Column("run_id", sa.Uuid, sa.ForeignKey("runs.run_id"), primary_key=True),
        sa.Column("idx", sa.Integer, primary_key=True),
        sa.Column("name", sa.String(200), nullable=False),
        sa.Column("source", sa.String(8), nullable=False),
        sa.Column("value", sa.Float, nullable=False),
        sa.Column("sigma", sa.Float),
        sa.Column("unit", sa.String(32), nullable=False),
    )
    op.create_table(
        "audit_events",
        sa.Column("event_id", sa.Uuid, primary_key=True),
        *_chain(),
        sa.Column("at", TS, nullable=False),
        sa.Column("actor", sa.String(64), nullable=False),
        sa.Column("action", sa.String(64), nullable=False),
        sa.Column("target_table", sa.String(64), nullable=False),
        sa.Column("target_id", sa.String(64), nullable=False),
        sa.Column("before", sa.Text),
        sa.Column("after", sa.Text),
    )
    op.create_index("ix_audit_target", "audit_events", ["target_table", "target_id"])
    op.create_table(
        "dispositions",
        sa.Column("disposition_id", sa.Uuid, primary_key=True),
        sa.Column("run_id", sa.Uuid, sa.ForeignKey("runs.run_id"), nullable=False),
        sa.Column("serial", sa.String(64), sa.ForeignKey("units.serial"), nullable=False),
        sa.Column("kind", sa.String(16), nullable=False),
        sa.Column("actor", sa.String(64), nullable=False),
        sa.Column("justification", sa.Text, nullable=False),
        sa.Column("new_outcome", sa.String(16)),
        sa.Column("details", sa.Text),
        sa.Column("at", TS, nullable=False),
        sa.Column("audit_event_id", sa.Uuid, sa.ForeignKey("audit_events.event_id"), nullable=False),
        sa.CheckConstraint("kind IN ('override','retest','scrap','correction')", name="ck_dispositions_kind"),
    )
    op.create_index("ix_dispositions_serial", "dispositions", ["serial"])
    op.create_index("ix_dispositions_run", "dispositions", ["run_id"])
    roles = op.create_table(
        "roles",
        sa.Column("name", sa.String(32), primary_key=True),
        sa.Column("description", sa.Text, nullable=False),
    )
    op.bulk_insert(
        roles,
        [
            {"name": "operator", "description": "runs calibrations"},
            {"name": "technician", "description": "maintains fixtures and stations"},
            {"name": "quality", "description": "dispositions: overrides, retests, scrap"},
            {"name": "admin", "description": "manages users and tokens"},
        ],
    )
    op.create_table(
        "users",
        sa.Column("username", sa.String(64), primary_key=True),
        sa.Column("role", sa.String(32), sa.ForeignKey("roles.name"), nullable=False),
        sa.Column("password_hash", sa.Text, nullable=False),
        sa.Column("created_at", TS, nullable=False),
        sa.Column("disabled_at", TS),
    )
    op.create_table(
        "api_tokens",
        sa.Column("token_sha256", sa.String(64), primary_key=True),
        sa.Column("username", sa.String(64), sa.ForeignKey("users.username"), nullable=False),
        sa.Column("label", sa.String(128), nullable=False),
        sa.Column("created_at", TS, nullable=False),
        sa.Column("expires_at", TS),
        sa.Column("revoked_at", TS),
    )
    op.create_table(
        "forward_state",
        sa.Column("target", sa.String(255), primary_key=True),
        sa.Column("forwarded_seq", sa.BigInteger, nullable=False),
        sa.Column("updated_at", TS, nullable=False),
        sa.Column("last_error", sa.Text),
        sa.Column("last_error_at", TS),
    )


def _triggers() -> None:
    if op.get_bind().dialect.name == "postgresql":
        op.execute(
            """
            CREATE FUNCTION records_append_only() RETURNS trigger LANGUAGE plpgsql AS $$
            BEGIN
                RAISE EXCEPTION 'records table % is append-only: % refused', TG_TABLE_NAME, TG_OP
                    USING ERRCODE = 'integrity_constraint_violation';
            END $$
            """
        )
        for t in RECORD_TABLES:
            op.execute(
                f"CREATE TRIGGER {t}_append_only BEFORE UPDATE OR DELETE ON {t} "
                "FOR EACH ROW EXECUTE FUNCTION records_append_only()"
            )
            op.execute(
                f"CREATE TRIGGER {t}_no_truncate BEFORE TRUNCATE ON {t} "
                "FOR EACH STATEMENT EXECUTE FUNCTION records_append_only()"
            )
    else:
        for t in RECORD_TABLES:
            for verb in ("UPDATE", "DELETE"):
                op.execute(
                    f"CREATE TRIGGER {t}_no_{verb.lower()} BEFORE {verb} ON {t} "
                    f"BEGIN SELECT RAISE(ABORT, 'records table {t} is append-only: {verb} refused'); END"
                )


def upgrade() -> None:
    _tables()
    _triggers()


def downgrade() -> None:
    # Dropping the records is deliberately not offered: a downgrade past revision 1 would destroy them.
    raise RuntimeError("the initial records schema cannot be downgraded")
