"""Calibration records store: append-only, hash-chained, SQLite on the station, PostgreSQL for the line.

Entry points: `db.store.RecordStore(url)`, `db.forward.ForwardingStore(local_url, central_url)` (both
`RecordsWriter`s, see `db.models`), `db.queries`, `db.export`
(the `station records` command: station/cli/records.py).
See docs/records.md.
"""
