"""Writer processes for the crash test.

`python -m tests.db.crash_writer URL FIRST COUNT` writes a batch and prints each run_id only once write_run
has returned (committed). `--zygote URL` imports everything once, then for each `FIRST COUNT` line on stdin
forks a fresh writer process (printing `pid N`, the run_ids, then `exit STATUS`): a fork costs milliseconds
where a new interpreter costs half a second, which keeps 20 kills per engine inside the test-time budget.
The zygote itself never opens the database, so each writer starts from nothing but imported modules.
"""

from __future__ import annotations

import os
import sys

from db.store import RecordStore
from tests.db.helpers import make_record


def write_batch(url: str, first: int, count: int) -> None:
    store = RecordStore(url)
    for i in range(first, first + count):
        rec = make_record(f"NTC{i:06d}", "PASS" if i % 7 else "FAIL", i)
        store.write_run(rec)
        sys.stdout.write(f"{rec.run_id}\n")
        sys.stdout.flush()
    store.close()


def zygote(url: str) -> None:
    for line in sys.stdin:
        first, count = (int(x) for x in line.split())
        sys.stdout.flush()
        pid = os.fork()
        if pid == 0:
            try:
                write_batch(url, first, count)
            finally:
                os._exit(0)
        sys.stdout.write(f"pid {pid}\n")
        sys.stdout.flush()
        _, status = os.waitpid(pid, 0)
        sys.stdout.write(f"exit {status}\n")
        sys.stdout.flush()


if __name__ == "__main__":
    if sys.argv[1] == "--zygote":
        zygote(sys.argv[2])
    else:
        write_batch(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]))
