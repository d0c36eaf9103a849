"""Fixture metrology records: fixture models and fixture checks (hash-chained, append-only), and the fixture
model version each run calibrated with.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-17
"""

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None

TS = sa.DateTime(timezone=True)
NEW_RECORD_TABLES = ("fixture_models", "fixture_checks")


def _chain() -> list[sa.Column]:
    return [
        sa.Column("seq", sa.BigInteger, nullable=False, unique=True),
        sa.Column("prev_hash", sa.String(64), nullable=False),
        sa.Column("row_hash", sa.String(64), nullable=False, unique=True),
    ]


def _triggers() -> None:
    # The same refusal as revision 0001's record tables (its PostgreSQL function is reused).
    for t in NEW_RECORD_TABLES:
        if op.get_bind().dialect.name == "postgresql":
            op.execute(
                f"CREATE TRIGGER {t}_append_only BEFORE UPDATE OR DELETE ON {t} "
                "FOR EACH ROW EXECUTE FUNCTION records_append_only()"
            )
            op.execute(
                f"CREATE TRIGGER {t}_no_truncate BEFORE TRUNCATE ON {t} "
                "FOR EACH STATEMENT EXECUTE FUNCTION records_append_only()"
            )
        else:
            for verb in ("UPDATE", "DELETE"):
                op.execute(
                    f"CREATE TRIGGER {t}_no_{verb.lower()} BEFORE {verb} ON {t} "
                    f"BEGIN SELECT RAISE(ABORT, 'records table {t} is append-only: {verb} refused'); END"
                )


def upgrade() -> None:
    op.add_column("runs", sa.Column("fixture_model_version", sa.Integer))
    op.create_table(
        "fixture_models",
        sa.Column("model_id", sa.Uuid, primary_key=True),
        *_chain(),
        sa.Column("fixture_id", sa.String(64), nullable=False),
        sa.Column("version", sa.Integer, nullable=False),
        sa.Column("model", sa.Text, nullable=False),
        sa.Column("made_by", sa.String(64), nullable=False),
        sa.Column("made_at", TS, nullable=False),
        sa.Column("recording_path", sa.Text),
        sa.Column("recording_sha256", sa.String(64)),
        sa.UniqueConstraint("fixture_id", "version", name="uq_fixture_models_version"),
    )
    op.create_table(
        "fixture_checks",
        sa.Column("check_id", sa.Uuid, primary_key=True),
        *_chain(),
        sa.Column("fixture_id", sa.String(64), nullable=False),
        sa.Column("model_version", sa.Integer, nullable=False),
        sa.Column("at", TS, nullable=False),
        sa.Column("made_by", sa.String(64), nullable=False),
        sa.Column("passed", sa.Boolean, nullable=False),
        sa.Column("residuals", sa.Text, nullable=False),
        sa.Column("recording_path", sa.Text),
    )
    op.create_index("ix_fixture_checks_fixture_at", "fixture_checks", ["fixture_id", "seq"])
    _triggers()


def downgrade() -> None:
    # Like revision 0001: dropping records is not offered.
    raise RuntimeError("the fixture records cannot be downgraded")
