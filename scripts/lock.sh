#!/usr/bin/env bash
# Regenerate requirements/lock.txt (what the station needs) and requirements/lock-dev.txt (and the test tools)
# from pyproject.toml's pins, with hashes. Run after changing a dependency in pyproject.toml; commit the locks.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-$(command -v python3.11 || command -v python3)}
tools=$(mktemp -d)
trap 'rm -rf "$tools"' EXIT
"$PY" -m venv "$tools"
"$tools/bin/pip" install -q pip-tools==7.7.0
opts=(-q --generate-hashes --allow-unsafe --strip-extras --no-emit-index-url --no-emit-find-links)
"$tools/bin/pip-compile" "${opts[@]}" -o requirements/lock.txt pyproject.toml requirements/build.in
"$tools/bin/pip-compile" "${opts[@]}" --extra dev -o requirements/lock-dev.txt pyproject.toml requirements/build.in
