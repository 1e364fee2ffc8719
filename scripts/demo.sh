#!/usr/bin/env bash
# Set up the environment and run the main demo: the closed loop on the bench rig. revnm-hil
# (the emulated cab computer and excavator) and revnm-daemon (the controller) run as real
# processes over loopback UDP, in lockstep, and track the paper's simulation circle with the
# manufacturer's PD and with PD plus dead-zone compensation; the RMSE table is printed and
# records, telemetry and a plot go to out/demo/. (The hybrid RevNM controller and its shipped
# model join this demo with issues 5 and 6.)
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/revnm-demo --out out/demo
