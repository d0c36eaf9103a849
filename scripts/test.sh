#!/usr/bin/env bash
# Install everything the tests need, then run every check: ruff, the import-layer contracts, pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh dev
if [ ! -x /usr/bin/chromium ] && [ "$(id -u)" = 0 ]; then
  # the browser tests drive Debian's chromium through playwright (never `playwright install`)
  (apt-get update -qq && apt-get install -y -qq chromium >/dev/null) || echo "warning: could not install chromium"
fi
.venv/bin/ruff check .
.venv/bin/lint-imports
exec .venv/bin/pytest -q "$@"
