"""Covering indexes for the dashboard's analytics: a run's measurements and parameters by run_id, with the
columns the window queries read (yield, Cpk, control charts, histograms, names), so that joining a time
window's runs to their values is an index-only probe per run instead of a scan of the whole values table.

Without them PostgreSQL joined the last 7 days' runs (~19 k of 1 M) to all 12 M measurements by a sequential
scan (the primary key's heap order is random to the planner, run_ids being random UUIDs): Cpk took ~9 s.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-13
"""

from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_index("ix_runs_serial_attempt_outcome", "runs", ["serial", "attempt"],
                    postgresql_include=["run_id", "outcome"])
    op.create_index("ix_measurements_run_values", "measurements", ["run_id", "name"],
                    postgresql_include=["value", "low", "high", "unit"])
    op.create_index("ix_parameters_run_values", "parameters", ["run_id", "name", "source"],
                    postgresql_include=["value", "unit"])


def downgrade() -> None:
    op.drop_index("ix_parameters_run_values", table_name="parameters")
    op.drop_index("ix_measurements_run_values", table_name="measurements")
    op.drop_index("ix_runs_serial_attempt_outcome", table_name="runs")
