#!/usr/bin/env python3
"""Training benchmark (issue 5, Performance): the default model's whole pipeline on this
machine, timed; prints one JSON object.

Runs ``tools/train.py`` with the shipped model's settings (scripts/train_default_model.sh:
2000 excitation runs of 18 s = 10 simulated hours, seed 1) and a wall-clock budget for the
training itself (``--time-budget``, default 480 s so generation, training set, training and
evaluation stay within 10 minutes), then reports the wall time of each phase, the epochs run,
and eta on the held-out runs against the measured (filtered) angle change and against the
emulator's noise-free angle. ``goal_met`` compares with the issue's goals: at most 600 s in
all and eta >= 0.97 for both joints. Other processes on the machine slow torch down a lot
(2 threads on 2 cores): the load average is reported.

Usage: .venv/bin/python tools/bench_train.py [--time-budget 480] [--runs 2000] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from revnm_tools import train

GOAL_SECONDS = 600.0
GOAL_ETA = 0.97


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--time-budget", type=float, default=480.0)
    parser.add_argument("--runs", type=int, default=2000)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="revnm-bench-train-"))
    prefix = out / "model"
    load_before = os.getloadavg()
    t0 = time.perf_counter()
    train.main(
        ["--runs", str(args.runs), "--duration", "18", "--seed", "1", "--time-budget",
         str(args.time_budget), "--out", str(prefix), "--quiet"]
    )  # fmt: skip
    wall = time.perf_counter() - t0
    report = json.loads(prefix.with_suffix(".json").read_text())
    eta = {j: r["eta"] for j, r in report["eta_test"].items()}
    eta_clean = {j: r["eta"] for j, r in report["eta_test_noise_free"].items()}
    print(
        json.dumps(
            {
                "wall_seconds": round(wall, 1),
                "phases_seconds": {k: round(v, 1) for k, v in report["wall_seconds"].items()},
                "epochs_run": report["epochs_run"],
                "stopped": report["stopped"],
                "eta_measured": eta,
                "eta_noise_free": eta_clean,
                "min_change_rad": report["eta_test"][next(iter(eta))]["min_change"],
                "goal_met": {
                    "time": wall <= GOAL_SECONDS,
                    "eta_measured": all(v >= GOAL_ETA for v in eta.values()),
                    "eta_noise_free": all(v >= GOAL_ETA for v in eta_clean.values()),
                },
                "threads": report["threads"],
                "load_average_before": load_before,
                "load_average_after": os.getloadavg(),
                "out": str(out),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
