#!/usr/bin/env bash
# Set up the environment and run the whole test suite plus the linter.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check .
.venv/bin/ruff format --check .
# Two workers (pytest-xdist), each taking whole files (a module's fixtures are built once):
# the suite is written for a busy machine (lockstep, counted drops: scripts/test-under-load.sh),
# so it may share the two cores with itself. REVNM_TEST_WORKERS=0 runs it in one process.
.venv/bin/python -m pytest -n "${REVNM_TEST_WORKERS:-2}" --dist loadfile "$@"
