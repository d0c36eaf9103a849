"""The line's batch queue: batches and their items.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-13
"""

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None

TS = sa.DateTime(timezone=True)


def upgrade() -> None:
    op.create_table(
        "batches",
        sa.Column("batch_id", sa.Uuid, primary_key=True),
        sa.Column("created_at", TS, nullable=False),
        sa.Column("created_by", sa.String(64), nullable=False),
        sa.Column("note", sa.String(500), nullable=False),
        sa.Column("total", sa.Integer, nullable=False),
    )
    op.create_table(
        "batch_items",
        sa.Column("item_id", sa.BigInteger().with_variant(sa.Integer, "sqlite"), primary_key=True,
                  autoincrement=True),
        sa.Column("batch_id", sa.Uuid, sa.ForeignKey("batches.batch_id"), nullable=False),
        sa.Column("position", sa.Integer, nullable=False),
        sa.Column("serial", sa.String(64), nullable=False),
        sa.Column("state", sa.String(16), nullable=False),
        sa.Column("station", sa.String(64)),
        sa.Column("bay", sa.String(64)),
        sa.Column("command_id", sa.String(64)),
        sa.Column("acked", sa.Boolean, nullable=False),
        sa.Column("assigned_at", TS),
        sa.Column("finished_at", TS),
        sa.Column("outcome", sa.String(16)),
        sa.Column("run_id", sa.String(64)),
        sa.Column("tries", sa.Integer, nullable=False),
        sa.Column("message", sa.String(500)),
        sa.CheckConstraint("state IN ('queued','assigned','done','refused','cancelled')",
                           name="ck_batch_items_state"),
    )
    op.create_index("ix_batch_items_state", "batch_items", ["state", "item_id"])
    op.create_index("ix_batch_items_batch", "batch_items", ["batch_id"])
    op.create_index("ix_batch_items_command", "batch_items", ["command_id"])
    op.create_index("ix_batch_items_serial", "batch_items", ["serial"])


def downgrade() -> None:
    op.drop_table("batch_items")
    op.drop_table("batches")
