"""Alembic environment: migrations always run on a connection handed in by db.engine.migrate.

Running `alembic -c db/alembic.ini upgrade head` by hand also works: it then opens its own connection from
`sqlalchemy.url` (or the STATION_DB environment variable).
"""

import os

import sqlalchemy as sa
from alembic import context

config = context.config


def _run(connection) -> None:
    context.configure(connection=connection, target_metadata=None, render_as_batch=True)
    with context.begin_transaction():
        context.run_migrations()


connection = config.attributes.get("connection")
if connection is not None:
    _run(connection)
else:
    from db.engine import make_engine

    url = os.environ.get("STATION_DB") or config.get_main_option("sqlalchemy.url")
    engine = make_engine(url) if url else sa.create_engine("sqlite://")
    with engine.begin() as conn:
        _run(conn)
