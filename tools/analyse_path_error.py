#!/usr/bin/env python3
"""Where a controller's path error sits: the start, a slow drift across the path, the rest.

Reads a ``revnm-evaluate`` report (``OUT/report.json`` and the runs' telemetry beside it) and,
per path and controller (mean over the clean-network seeds), splits the signed cross-track
error (eq 33's path error with its side, the rows eq 33 counts) into:

- ``first 1 s``: its share of the path RMSE from the first second of counted rows (the start:
  valve start delays, dead zones, the PD's first error), as sqrt(sum over those rows / all
  rows), cm;
- ``after 1 s``: the path RMSE of the rows after it, cm;
- ``slow``: the RMS of its part below 0.2 Hz after the first second (2nd-order Butterworth,
  zero phase), cm: a drift across the path that an integral on the cross-track error would
  remove, as opposed to the 0.2-3 Hz hydraulic response that needs damping or bandwidth;
- ``bias``: its mean after the first second, cm (+: left of travel).

Issue 14's study (docs/PRECISION.md) reads the three parts' sizes from this to choose what
to build next. Offline; reads the machine description, never the plant.

Usage: .venv/bin/python tools/analyse_path_error.py out/evaluation/report.json
       [--controllers hybrid hybrid_damped ...]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.signal import butter, filtfilt

from revnm.control.trajectory import ApproachLimits
from revnm_tools import evaluation
from revnm_tools.closed_loop import read_telemetry
from revnm_tools.metrics import polyline_projection

START_S = 1.0  #: s, the start's window
SLOW_HZ = 0.2  #: Hz, the upper edge of the slow part


def parts(
    report: dict, run: dict, ctx: evaluation.MachineContext
) -> tuple[float, float, float, float, float]:
    """(path RMSE, first-second share, after-1-s RMSE, slow part, bias) of one run, cm."""
    task = evaluation.build_task(report["paths"][run["path"]], ctx)
    tel = read_telemetry(Path(run["folder"]) / "telemetry-0.csv")
    path = evaluation.reference_path(task)
    approach = ApproachLimits.default(len(ctx.joints))
    _, on_task, _ = evaluation.task_time(tel, task, approach, path, ctx)
    rows = np.flatnonzero(on_task)

    def joints(prefix: str) -> np.ndarray:
        return np.stack([np.asarray(tel[f"{prefix}{j}"], float)[rows] for j in ctx.joints], -1)

    q = joints("q")
    start, _ = evaluation.counting_start(q, joints("q_ref"), ctx)
    if start is None:
        raise ValueError(f"{run['folder']}: no joint moved")
    cross, _ = polyline_projection(ctx.kin.tip_position(q[start:]), path)
    cross = 100.0 * cross  # m -> cm
    rate = 1.0 / ctx.machine.sampling_period
    n = round(START_S * rate)
    rest = cross[n:]
    b, a = butter(2, SLOW_HZ / (rate / 2.0))
    slow = filtfilt(b, a, rest) if len(rest) > 3 * max(len(a), len(b)) else rest
    return (
        float(np.sqrt(np.mean(cross**2))),
        float(np.sqrt(np.sum(cross[:n] ** 2) / len(cross))),
        float(np.sqrt(np.mean(rest**2))),
        float(np.sqrt(np.mean(slow**2))),
        float(np.mean(rest)),
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("report", type=Path, help="a revnm-evaluate report.json")
    ap.add_argument("--controllers", nargs="+", default=None, help="default: every one")
    a = ap.parse_args(argv)
    try:
        report = json.loads(a.report.read_text())
    except (OSError, ValueError) as error:
        ap.error(f"{a.report}: {error}")
    ctx = evaluation.default_context()
    table: dict[tuple[str, str], list[tuple[float, ...]]] = {}
    for run in report["runs"]:
        if run["faults"] != "none" or not run["ok"]:
            continue
        if a.controllers and run["controller"] not in a.controllers:
            continue
        table.setdefault((run["path"], run["controller"]), []).append(parts(report, run, ctx))
    print(
        "| path | controller | runs | path RMSE, cm | first 1 s (share), cm | after 1 s, cm "
        "| slow < 0.2 Hz after 1 s, cm | bias after 1 s, cm |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for (path, controller), values in sorted(table.items()):
        m = np.mean(values, axis=0)
        print(
            f"| {path} | {controller} | {len(values)} | {m[0]:.2f} | {m[1]:.2f} | {m[2]:.2f} "
            f"| {m[3]:.2f} | {m[4]:+.2f} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
