"""Station logins bound to their station: a station's PostgreSQL role may write only its own station's runs.

`station_logins` maps a login role to the one station it is (filled by `station records grant`, as the owner).
On PostgreSQL a trigger on runs, measurements, parameters and dispositions refuses a row whose run names another
station when the inserting role is a bound station login; roles not in the table (the dashboard, the owner) are
not limited. Every name in the functions is schema-qualified and their search_path ends with pg_temp, so a
temporary table of the station's own cannot stand in for the binding.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-17
"""

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None

BOUND_TABLES = ("runs", "measurements", "parameters", "dispositions")


def upgrade() -> None:
    op.create_table(
        "station_logins",
        sa.Column("role_name", sa.String(63), primary_key=True),
        sa.Column("station", sa.String(64), nullable=False),
    )
    if op.get_bind().dialect.name != "postgresql":
        return  # a SQLite store is one station's own file: no logins to bind
    op.execute(
        """
        CREATE FUNCTION records_station_binding() RETURNS trigger LANGUAGE plpgsql
        SET search_path = pg_catalog, public, pg_temp AS $$
        DECLARE
            bound text;
            named text;
        BEGIN
            SELECT b.station INTO bound FROM public.station_logins b
                WHERE b.role_name IN (current_user, session_user) LIMIT 1;
            IF bound IS NULL THEN
                RETURN NEW;
            END IF;
            IF TG_TABLE_NAME = 'runs' THEN
                named := NEW.station;
            ELSE
                SELECT r.station INTO named FROM public.runs r WHERE r.run_id = NEW.run_id;
            END IF;
            IF named IS DISTINCT FROM bound THEN
                RAISE EXCEPTION 'the login % is station %: it may not write % of station %',
                    session_user, bound, TG_TABLE_NAME, coalesce(named, '(no such run)')
                    USING ERRCODE = 'insufficient_privilege';
            END IF;
            RETURN NEW;
        END $$
        """
    )
    for t in BOUND_TABLES:
        op.execute(f"CREATE TRIGGER {t}_station_binding BEFORE INSERT ON {t} "
                   "FOR EACH ROW EXECUTE FUNCTION records_station_binding()")


def downgrade() -> None:
    if op.get_bind().dialect.name == "postgresql":
        for t in BOUND_TABLES:
            op.execute(f"DROP TRIGGER {t}_station_binding ON {t}")
        op.execute("DROP FUNCTION records_station_binding()")
    op.drop_table("station_logins")
