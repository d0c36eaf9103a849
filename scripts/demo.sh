#!/usr/bin/env bash
# Install, then run the demo: a simulated bay of 8 units.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
exec .venv/bin/station-sim --units 8 --speed "${SPEED:-5}" "$@"
