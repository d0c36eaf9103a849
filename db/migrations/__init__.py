"""Alembic migrations for the records store (run in code by db.engine.migrate; see db/alembic.ini)."""
