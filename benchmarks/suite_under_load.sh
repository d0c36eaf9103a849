#!/usr/bin/env bash
# The whole suite (scripts/test.sh, CI=true) RUNS times in a row (default 3) while HOGS busy loops (default 2)
# keep both cores busy; the loops end with the script, however it ends. Stops at the first failing run.
#     bash benchmarks/suite_under_load.sh [pytest args]
set -euo pipefail
cd "$(dirname "$0")/.."
runs=${RUNS:-3}
hogs=${HOGS:-2}
pids=()
trap 'kill "${pids[@]}" 2>/dev/null || true' EXIT
for _ in $(seq "$hogs"); do
  timeout 4h python3 -c 'while True: pass' &  # bounded even if this script is killed with SIGKILL
  pids+=($!)
done
for i in $(seq "$runs"); do
  start=$(date +%s)
  if ! CI=true bash scripts/test.sh "$@"; then
    echo "suite_under_load: run $i of $runs FAILED after $(( $(date +%s) - start )) s, $hogs busy loops" >&2
    exit 1
  fi
  echo "suite_under_load: run $i of $runs passed in $(( $(date +%s) - start )) s, $hogs busy loops" >&2
done
