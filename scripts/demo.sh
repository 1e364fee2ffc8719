#!/usr/bin/env bash
# Set up the environment and run the main demo: the emulated excavator's step responses,
# dead-zone/hysteresis loop and pump start phase (PNGs in out/plant/), plus its benchmark.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/revnm-plant-demo --out out/plant
.venv/bin/python tools/bench_plant.py --runs 2000
