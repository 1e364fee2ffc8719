#!/usr/bin/env bash
# Set up the environment and run the main job: the paper's Table 2 on the bench rig with the
# shipped model. revnm-hil (the emulated cab computer and excavator) and revnm-daemon (the
# controller) run as real processes over loopback UDP, in lockstep; every controller (the
# manufacturer's PD, PD with dead-zone compensation, the hybrid RevNM controller, each with
# its tuned gains) runs on every path (both circles of the paper, a line, a digging pass), on a
# clean network and with 5 % loss and 10 +- 5 ms jitter. The table is printed; report.json,
# table.md, figures and the runs' telemetry go to out/evaluation/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/revnm-evaluate --controllers pd pd_compensated hybrid --faults none net5 \
  --out out/evaluation
