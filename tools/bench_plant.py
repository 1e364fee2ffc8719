#!/usr/bin/env python3
"""Benchmark of the emulated machine; prints JSON.

- batch: excitation data as the paper's simulation study (10,000 runs of 18 s = 50 simulated
  hours; ``--runs`` scales it), wall time and real-time factor (goal: <= 120 s, >= 1500x);
- single: one machine stepped period by period through the public ``advance`` (the HIL's
  path), real-time factor (goal >= 50x).

Usage: .venv/bin/python tools/bench_plant.py [--runs 10000] [--duration 18]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

from revnm.machine import load_machine
from revnm_hil.plant import PlantParams, advance, initial_state
from revnm_tools.excitation import generate


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--machine", default="excavator-39t")
    parser.add_argument("--runs", type=int, default=10_000)
    parser.add_argument("--duration", type=float, default=18.0, help="s per run")
    parser.add_argument("--single-seconds", type=float, default=600.0, help="simulated s")
    args = parser.parse_args()
    params = PlantParams.from_machine(load_machine(args.machine))

    # compile (or load the cached compilation) outside the timings
    generate(params, 2, 1.0, seed=0)
    advance(params, initial_state(params, [0.2, -1.8]), [0.0, 0.0])

    t0 = time.perf_counter()
    data = generate(params, args.runs, args.duration, seed=1)
    batch_wall = time.perf_counter() - t0

    state = initial_state(params, [0.2, -1.8])
    n = round(args.single_seconds / params.period)
    u = np.stack([np.sin(np.arange(n) * 0.05), np.cos(np.arange(n) * 0.03)], -1) * 0.8
    t0 = time.perf_counter()
    for k in range(n):
        state = advance(params, state, u[k])
    single_wall = time.perf_counter() - t0

    print(
        json.dumps(
            {
                "machine": args.machine,
                "integrator_step_s": params.step,
                "batch": {
                    "runs": args.runs,
                    "simulated_hours": round(data.simulated_hours, 3),
                    "wall_s": round(batch_wall, 2),
                    "real_time_factor": round(data.simulated_hours * 3600 / batch_wall, 1),
                    "goal": "50 simulated hours in <= 120 s (>= 1500x)",
                },
                "single": {
                    "simulated_s": args.single_seconds,
                    "wall_s": round(single_wall, 3),
                    "real_time_factor": round(args.single_seconds / single_wall, 1),
                    "us_per_period": round(single_wall / n * 1e6, 1),
                    "goal": ">= 50x",
                },
                "host": {"cpus": os.cpu_count(), "python": platform.python_version()},
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
