#!/usr/bin/env bash
# Create (or update) the project's virtual environment in .venv with everything the demo,
# the tools and the tests need. Safe to run again; it only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
# (a venv whose creation was interrupted has a python but no pip: made anew, not reused)
if [ ! -x .venv/bin/python ] || ! .venv/bin/python -m pip --version >/dev/null 2>&1; then
    "$PY" -m venv --clear .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
# PyTorch first and pinned: 2.13.0 is the CPU build on this workplace's local disk; any other
# torch requirement would pull a multi-GB CUDA build. Only the training tools use it.
.venv/bin/python -m pip install --quiet "torch==2.13.0"
# The extras listed here are the workstation set; an edge controller installs `.[daemon]` only.
.venv/bin/python -m pip install --quiet -e ".[daemon,hil,tools,train,dev]"
