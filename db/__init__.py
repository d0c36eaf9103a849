"""Calibration records store: append-only, hash-chained, SQLite on the station, PostgreSQL for the line.

Entry points: `db.store.RecordStore(url)`, `db.forward.ForwardingStore(local_url, central_url)` (both
`RecordsWriter`s, see `db.models`), `db.queries`, `db.export`, `db.cli.add_records_parser`.
See docs/records.md.
"""
