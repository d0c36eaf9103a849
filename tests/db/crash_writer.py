"""Subprocess for the crash test: write a batch, print each run_id once write_run has returned (committed).

python -m tests.db.crash_writer URL FIRST COUNT
"""

from __future__ import annotations

import sys

from db.store import RecordStore
from tests.db.helpers import make_record


def main(url: str, first: int, count: int) -> None:
    store = RecordStore(url)
    for i in range(first, first + count):
        rec = make_record(f"NTC{i:06d}", "PASS" if i % 7 else "FAIL", i)
        store.write_run(rec)
        sys.stdout.write(f"{rec.run_id}\n")
        sys.stdout.flush()
    store.close()


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]))
