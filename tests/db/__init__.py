"""Tests of the records store (db/), each on SQLite and on PostgreSQL."""
