#!/usr/bin/env bash
# Install, then the demo: calibrate a plate of 8 simulated units (a bay on Modbus TCP and 8 ptys) with the
# standard recipe, store the records in SQLite under ./var, and show them.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
SPEED=${SPEED:-5}
SEED=${SEED:-$(( $(date +%s) % 1000 ))}
.venv/bin/station run --recipe recipes/nt-ars-standard.toml --sim 8 --speed "$SPEED" --seed "$SEED" \
  --defect 8=noisy "$@" || true   # slot 8 is a bad unit on purpose: the demo shows a FAIL too
.venv/bin/station records verify
.venv/bin/station records show "NTA$(printf %03d "$SEED")0001"
