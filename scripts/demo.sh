#!/usr/bin/env bash
# Install, then the demo: a simulated bay of 8 units, the station service, the SQLite store under
# ./var/demo and the dashboard on http://127.0.0.1:8080, calibrating batch after batch (Ctrl-C stops it).
# It prints the demo users' passwords. SPEED=10 makes the simulated fixture ten times faster than real time.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
exec .venv/bin/station demo --speed "${SPEED:-5}" "$@"
