#!/usr/bin/env bash
# Set up the environment and run the main job: Table 2 on the bench rig with the shipped model.
# revnm-hil (the emulated cab computer and excavator) and revnm-daemon (the controller) run as
# real processes over loopback UDP, in lockstep; every controller (the manufacturer's PD, PD
# with dead-zone compensation, the hybrid RevNM controller, PD-comp and the hybrid with the
# damping option, and both with damping and contour feedback, each with its tuned gains) runs
# on every path: the tuning set (both circles
# of the paper, a fast lift stroke and a slow S curve: the only paths the gain search saw), the
# held-out set (ten paths of other kinds: grading, wall, circles large and small, figure eight,
# fast and short strokes, a ramp, a second digging pass, a levelling stroke at loading height) and the shipped line and digging pass; three HIL seeds on a clean
# network, then one with 5 % loss and 10 +- 5 ms jitter. Then the contour hybrid learns each
# held-out path over 8 passes (revnm.control.learning, tools/learn_pass.py bench) and the
# learned tables are scored on HIL seeds no pass saw. The tables are printed; report.json,
# table.md, figures and the runs' telemetry go to out/evaluation/, out/evaluation-net5/ and
# out/learning/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
controllers=(pd pd_compensated hybrid pd_compensated_damped hybrid_damped
  pd_compensated_contour hybrid_contour)
.venv/bin/revnm-evaluate --controllers "${controllers[@]}" --path-set all --seeds 0 1 2 \
  --faults none --jobs 2 --out out/evaluation
.venv/bin/revnm-evaluate --controllers "${controllers[@]}" --path-set all --seeds 0 \
  --faults net5 --jobs 2 --out out/evaluation-net5
.venv/bin/python tools/learn_pass.py bench --controller hybrid_contour --path-set held_out \
  --passes 8 --test-seeds 100 101 102 --jobs 2 --out out/learning
