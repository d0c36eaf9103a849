#!/usr/bin/env bash
# Install everything the tests need, then run every check: ruff, the import-layer contracts, the type checker,
# pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh dev
# the browser tests drive Debian's Chromium through playwright (no browser download)
if [ ! -x /usr/bin/chromium ]; then
  SUDO=$([ "$(id -u)" = 0 ] || echo sudo)
  $SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq chromium >/dev/null
fi
.venv/bin/ruff check .
.venv/bin/lint-imports
.venv/bin/mypy  # [tool.mypy] in pyproject.toml: what it checks, and the modules not checked yet
exec .venv/bin/pytest -q "$@"
