"""Signed chain heads: each station's Ed25519 public key and the head log (both append-only).

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-17
"""

import sqlalchemy as sa
from alembic import op

revision = "0007"
down_revision = "0006"
branch_labels = None
depends_on = None

TS = sa.DateTime(timezone=True)
NEW_RECORD_TABLES = ("station_keys", "chain_heads")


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
    op.create_table(
        "station_keys",
        sa.Column("station", sa.String(64), primary_key=True),
        sa.Column("public_key", sa.String(64), primary_key=True),
        sa.Column("registered_at", TS, nullable=False),
        sa.Column("audit_event_id", sa.Uuid, sa.ForeignKey("audit_events.event_id"), nullable=False),
    )
    op.create_table(
        "chain_heads",
        sa.Column("head_id", sa.Uuid, primary_key=True),
        sa.Column("station", sa.String(64), nullable=False),
        sa.Column("chain", sa.String(16), nullable=False),
        sa.Column("seq", sa.BigInteger, nullable=False),
        sa.Column("row_hash", sa.String(64), nullable=False),
        sa.Column("at", TS, nullable=False),
        sa.Column("public_key", sa.String(64), nullable=False),
        sa.Column("signature", sa.String(128), nullable=False),
    )
    op.create_index("ix_chain_heads_station_seq", "chain_heads", ["station", "seq"])
    _triggers()


def downgrade() -> None:
    # Like revision 0001: dropping records is not offered.
    raise RuntimeError("the head log cannot be downgraded")
