"""What every `station` command shares: the exit codes and where the station's data and records live. A leaf
of station/cli/ (nothing of the commands' own), so a command module imports it without importing the package's
`main`, which imports every command."""

from __future__ import annotations

import os
from pathlib import Path

EXIT_OK, EXIT_NOT_PASSED, EXIT_USAGE = 0, 1, 2
EXIT_STDOUT_CLOSED = 128 + 13  # what a shell reports for a writer killed by SIGPIPE


def data_dir(args) -> Path:
    return Path(getattr(args, "data_dir", None) or os.environ.get("STATION_DATA_DIR") or "./var")


def db_url(args) -> str:
    from db.engine import default_url

    return getattr(args, "db", None) or os.environ.get("STATION_DB") or default_url(str(data_dir(args)))
