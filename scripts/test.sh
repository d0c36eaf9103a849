#!/usr/bin/env bash
# Install everything the tests need, then run every check: ruff, the import-layer contracts, the type checker,
# pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh dev
# programs from Debian the tests run: Chromium (through playwright, no browser download), Caddy (the TLS proxy),
# docker-compose (parses the compose file; no engine is started), psql and openssl
missing=()
for tool in chromium:chromium caddy:caddy docker-compose:docker-compose psql:postgresql-client openssl:openssl; do
  command -v "${tool%%:*}" >/dev/null || missing+=("${tool#*:}")
done
if [ ${#missing[@]} -gt 0 ]; then
  SUDO=$([ "$(id -u)" = 0 ] || echo sudo)
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
fi
.venv/bin/ruff check .
.venv/bin/lint-imports
.venv/bin/mypy  # [tool.mypy] in pyproject.toml: what it checks, and the modules not checked yet
# four workers on two cores: most tests wait on simulated links, sockets and subprocesses rather than compute
# (166 % of CPU with four, one core with one); worksteal keeps the long plates from ending last on one worker.
# TEST_WORKERS=0 runs in this process (a debugger, -x); arguments after the script's go to pytest.
exec .venv/bin/pytest -q -n "${TEST_WORKERS:-4}" --dist worksteal "$@"
