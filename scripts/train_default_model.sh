#!/usr/bin/env bash
# Reproduce the shipped default model daemon/revnm_daemon/models/excavator-39t.onnx:
# 2000 emulated excitation runs (10 simulated hours, seed 1), the default state set and
# preprocessing, training on this machine's CPU (torch 2.13 CPU build, 2 threads) for at most
# 480 s, export with parity check, atomic deploy into the package's model folder.
# Training reports, checkpoint and plots go to out/model/.
# The hybrid controller's tuned gains belong to the model (their file records its sha256, a
# test checks it): after a new model, re-tune with
#   .venv/bin/python tools/tune_gains.py hybrid --budget 60 --seed 0 --start tuned
#
# The weights are bit-for-bit reproducible for the same epochs on the same torch build; with
# a time budget the number of epochs depends on the computer's speed and load (the JSON
# report out/model/excavator-39t.json records them: pass --epochs to train.py to fix them).
set -euo pipefail
cd "$(dirname "$0")/.."
[ -x .venv/bin/python ] || bash scripts/setup.sh
mkdir -p out/model
.venv/bin/python tools/train.py --runs 2000 --duration 18 --seed 1 --time-budget 480 \
  --out out/model/excavator-39t "$@"
.venv/bin/python tools/export_onnx.py --checkpoint out/model/excavator-39t.pt \
  --out daemon/revnm_daemon/models
