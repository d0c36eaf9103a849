#!/usr/bin/env bash
# Install everything the tests need, then run every check: ruff, the import-layer contracts, pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh dev
.venv/bin/ruff check .
.venv/bin/lint-imports
exec .venv/bin/pytest -q "$@"
