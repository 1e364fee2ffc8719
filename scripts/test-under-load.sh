#!/usr/bin/env bash
# Run the test suite (the same pytest command as scripts/test.sh) beside busy processes, so that
# a test relying on an idle machine (wall-clock luck, assumed UDP delivery) fails here first.
# The busy loops are killed at the end whatever happens: success, failure or Ctrl-C.
# Usage: scripts/test-under-load.sh [pytest args...]
# REVNM_LOAD_PROCS: number of busy processes (default 2); REVNM_LOAD_NICE: their nice level
# (default 0, full competition; on a shared workstation 10 keeps them polite; pytest is never
# reniced).
set -euo pipefail
cd "$(dirname "$0")/.."
n=${REVNM_LOAD_PROCS:-2}
niceness=${REVNM_LOAD_NICE:-0}
pids=()
cleanup() {
    for pid in "${pids[@]}"; do
        kill "$pid" 2>/dev/null || true
    done
    for pid in "${pids[@]}"; do
        wait "$pid" 2>/dev/null || true
    done
}
trap cleanup EXIT
trap 'exit 130' INT TERM
for _ in $(seq "$n"); do
    nice -n "$niceness" .venv/bin/python -c 'while True: pass' &
    pids+=("$!")
done
echo "test-under-load: ${n} busy processes at nice ${niceness} (pids ${pids[*]}), load $(cut -d' ' -f1-3 /proc/loadavg)"
start=$(date +%s)
status=0
.venv/bin/python -m pytest -n "${REVNM_TEST_WORKERS:-2}" --dist loadfile "$@" || status=$?
echo "test-under-load: pytest exit ${status}, wall $(( $(date +%s) - start )) s," \
    "load $(cut -d' ' -f1-3 /proc/loadavg)"
exit "$status"
