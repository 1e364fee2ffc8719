#!/usr/bin/env python3
"""Where a controller's path error sits: the start, a slow drift across the path, the rest.

Reads a ``revnm-evaluate`` report (``OUT/report.json`` and the runs' telemetry beside it,
``OUT/runs``) and, per path and controller (mean over the clean-network seeds, or a cab's
runs), splits the signed cross-track error (eq 33's path error with its side, the rows eq 33
counts) into:

- ``first 1 s``: its share of the path RMSE from the first second of counted rows (the start:
  valve start delays, dead zones, the PD's first error), as sqrt(sum over those rows / all
  rows), cm;
- ``after 1 s``: the path RMSE of the rows after it, cm;
- ``slow``: the RMS of its part below 0.2 Hz after the first second (2nd-order Butterworth,
  zero phase), cm: a drift across the path that an integral on the cross-track error would
  remove, as opposed to the 0.2-3 Hz hydraulic response that needs damping or bandwidth;
- ``bias``: its mean after the first second, cm (+: left of travel);

and, from the same rows, eq 33's trajectory error and its first second's share (a start from
rest: the pump strokes up from standby while the reference accelerates), cm, and the RMS of
the measured supply pressure's 1-3 Hz band, bar (the open-centre bypass and the pump's
negative flow control swinging with the spools: what the joints' flow rides on).

Issue 14's study (docs/PRECISION.md) reads the three parts' sizes from this to choose what
to build next. Offline; reads the description of the machine the report names (a cab's too),
never its plant.

Usage: .venv/bin/python tools/analyse_path_error.py out/evaluation/report.json
       [--controllers hybrid hybrid_damped ...]
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np
from scipy.signal import butter, filtfilt

from revnm.control.trajectory import ApproachLimits
from revnm.machine import DEFAULT_MACHINE
from revnm_tools import evaluation
from revnm_tools.closed_loop import read_telemetry
from revnm_tools.metrics import RINGING_BAND, band_powers, polyline_projection

START_S = 1.0  #: s, the start's window
SLOW_HZ = 0.2  #: Hz, the upper edge of the slow part
CLEAN = ("none", "cab")  #: the runs read: the bench's clean network, a cab's (``--cab``) runs


class Parts(NamedTuple):
    """One run's error split (module docstring); lengths cm, pressure bar."""

    path: float
    path_first_s: float
    path_after: float
    slow: float
    bias: float
    trajectory: float
    trajectory_first_s: float
    supply_1_3_hz: float


def context_of(report: dict) -> evaluation.MachineContext:
    """The machine the report's runs were made on (a cab's runs: its description and
    commissioning file as the report names them; a file no longer there: the shipped
    description of that name, without commissioning), never its ``plant``."""
    machine = report.get("machine") or {}
    source, name = machine.get("source"), machine.get("name")
    if not source or not Path(source).is_file():
        source = name or DEFAULT_MACHINE
    commissioning = report.get("commissioning")
    if commissioning and not Path(commissioning).is_file():
        commissioning = None
    return evaluation.MachineContext.load(source, commissioning)


def run_folder(report_file: Path, run: dict) -> Path:
    """Where `run`'s telemetry is: its ``folder`` as the report names it (relative to where
    the evaluation ran), else the folder of that name in ``runs`` beside the report."""
    folder = Path(run["folder"])
    return folder if folder.is_dir() else report_file.parent / "runs" / folder.name


def parts(report: dict, run: dict, ctx: evaluation.MachineContext, folder: Path) -> Parts:
    """The :class:`Parts` of one run of `report`, its telemetry in `folder`."""
    task = evaluation.build_task(report["paths"][run["path"]], ctx)
    tel = read_telemetry(folder / "telemetry-0.csv")
    path = evaluation.reference_path(task)
    approach = ApproachLimits.default(len(ctx.joints))
    try:
        _, counted, _, _ = evaluation.counted_rows(tel, task, approach, ctx, path)
    except ValueError as error:
        raise ValueError(f"{folder}: {error}") from None
    q = evaluation.joint_columns(tel, "q", ctx.joints)[counted]
    p = ctx.kin.tip_position(q)
    cross, _ = polyline_projection(p, path)
    cross = 100.0 * cross  # m -> cm
    p_ref = np.stack([tel["p_refx"][counted], tel["p_refy"][counted]], -1).astype(float)
    miss2 = 1e4 * np.sum((p - p_ref) ** 2, axis=1)  # cm^2
    rate = 1.0 / ctx.machine.sampling_period
    n = round(START_S * rate)
    rest = cross[n:]
    b, a = butter(2, SLOW_HZ / (rate / 2.0))
    slow = filtfilt(b, a, rest) if len(rest) > 3 * max(len(a), len(b)) else rest
    supply = np.asarray(tel["pump_p"], float)[counted] / 1e5  # Pa -> bar
    return Parts(
        path=float(np.sqrt(np.mean(cross**2))),
        path_first_s=float(np.sqrt(np.sum(cross[:n] ** 2) / len(cross))),
        path_after=float(np.sqrt(np.mean(rest**2))),
        slow=float(np.sqrt(np.mean(slow**2))),
        bias=float(np.mean(rest)),
        trajectory=float(np.sqrt(np.mean(miss2))),
        trajectory_first_s=float(np.sqrt(np.sum(miss2[:n]) / len(miss2))),
        supply_1_3_hz=float(np.sqrt(band_powers(supply, rate)[RINGING_BAND])),
    )


def table(report_file: Path, controllers: Sequence[str] | None = None) -> str:
    """The Markdown table of the clean-network or cab runs (of `controllers`, default every
    one) of the report in `report_file`: per path and controller the mean of :func:`parts`
    over the seeds."""
    report = json.loads(report_file.read_text())
    ctx = context_of(report)
    values: dict[tuple[str, str], list[Parts]] = {}
    for run in report["runs"]:
        if run["faults"] not in CLEAN or not run["ok"]:
            continue
        if controllers and run["controller"] not in controllers:
            continue
        values.setdefault((run["path"], run["controller"]), []).append(
            parts(report, run, ctx, run_folder(report_file, run))
        )
    lines = [
        "| path | controller | runs | path RMSE, cm | first 1 s (share), cm | after 1 s, cm "
        "| slow < 0.2 Hz after 1 s, cm | bias after 1 s, cm | trajectory RMSE, cm "
        "| trajectory first 1 s (share), cm | supply 1-3 Hz, bar |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for (path, controller), runs in sorted(values.items()):
        m = Parts(*np.mean(runs, axis=0))
        lines.append(
            f"| {path} | {controller} | {len(runs)} | {m.path:.2f} | {m.path_first_s:.2f} "
            f"| {m.path_after:.2f} | {m.slow:.2f} | {m.bias:+.2f} | {m.trajectory:.2f} "
            f"| {m.trajectory_first_s:.2f} | {m.supply_1_3_hz:.1f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("report", type=Path, help="a revnm-evaluate report.json")
    ap.add_argument("--controllers", nargs="+", default=None, help="default: every one")
    a = ap.parse_args(argv)
    try:
        print(table(a.report, a.controllers))
    except (OSError, ValueError, KeyError) as error:
        ap.error(f"{a.report}: {error!r}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
