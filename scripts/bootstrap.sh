#!/usr/bin/env bash
# Make .venv with Python 3.11 and install exactly the locked dependencies (requirements/lock*.txt, with hashes),
# then the project itself. Idempotent. `dev` adds the test tools. scripts/lock.sh regenerates the locks.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-$(command -v python3.11 || command -v python3)}
"$PY" -c 'import sys; assert sys.version_info[:2] == (3, 11), f"Python 3.11 needed, found {sys.version}"'
[ -x .venv/bin/python ] || "$PY" -m venv .venv
lock=requirements/lock.txt
[ "${1:-run}" = dev ] && lock=requirements/lock-dev.txt
stamp=.venv/.installed-$(cat pyproject.toml "$lock" | sha256sum | cut -c1-16)-${1:-run}
if [ ! -f "$stamp" ]; then
  # --require-hashes: every package, direct or not, at its locked version and with a known hash
  .venv/bin/pip install -q --require-hashes -r "$lock"
  # the project only (its dependencies are the lock's); the build backend is locked too, hence no isolation
  .venv/bin/pip install -q --no-deps --no-build-isolation -e .
  touch "$stamp"
fi
