"""`python -m station.cli ...`: the `station` command (the tests and the benchmarks start it so)."""

import sys

from station.cli import main

sys.exit(main())
