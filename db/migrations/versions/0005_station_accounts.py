"""Station accounts: a `station` role no person has, and each station account bound to one station name.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-17
"""

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def upgrade() -> None:
    roles = sa.table("roles", sa.column("name", sa.String), sa.column("description", sa.Text))
    op.bulk_insert(roles, [{"name": "station", "description": "a station service, bound to one station"}])
    op.add_column("users", sa.Column("station", sa.String(64)))
    # SQLite cannot add a CHECK to an existing table without copying it (and api_tokens refers to it): there
    # db.users enforces the binding alone
    if op.get_bind().dialect.name == "postgresql":
        op.create_check_constraint("ck_users_station_binding", "users", "(role = 'station') = (station IS NOT NULL)")


def downgrade() -> None:
    if op.get_bind().dialect.name == "postgresql":
        op.drop_constraint("ck_users_station_binding", "users", type_="check")
    op.drop_column("users", "station")
    op.execute("DELETE FROM roles WHERE name = 'station'")
