"""How close normal runs come to the motion monitor's limits (:mod:`revnm.control.motion_monitor`).

For bringing up a machine (``docs/NEW_MACHINE.md``) and for checking the limits after a
change of controller: each run's telemetry is replayed through the start logic and the motion
monitor built from that run's own daemon configuration (``daemon.yaml`` beside it), and the
monitor's peaks are reported per joint against its limits: the largest |q_ref - q| while
RUNNING (rad), the longest stall while following and the longest at |u| >= ``hard_command``
(s). A ratio near 1 means normal motion is about to trip the monitor; a run the monitor
would have faulted is named. The thresholds in the monitor's docstring come from this over the
24 runs of ``tools/evaluate.py`` (3 controllers, 4 paths, clean and 5 % loss).

Usage: ``revnm-monitor-margins RUN_DIR ...`` (folders with ``daemon.yaml`` and
``telemetry-0.csv``, e.g. ``out/evaluation/runs/*``); JSON on stdout.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from revnm.control import ControlLoop
from revnm.machine import DEFAULT_MACHINE, load_machine
from revnm_tools.closed_loop import read_telemetry

__all__ = ["margins", "replay"]


def _loop(config: dict[str, Any], origin: Path) -> ControlLoop:
    """The run's control loop as the daemon built it (the hybrid's model loaded the daemon's
    way: only its start logic and monitor are used here)."""
    from revnm_daemon.config import model_file  # noqa: PLC0415 (daemon side, when needed)
    from revnm_daemon.model import load_model  # noqa: PLC0415

    machine = load_machine(config.get("machine", DEFAULT_MACHINE))
    model = None
    if config["control"]["controller"]["kind"] == "hybrid":
        model = load_model(model_file(config.get("model", "default"), machine), machine)
    return ControlLoop.from_config(config["control"], machine, source=str(origin), model=model)


def replay(telemetry: np.ndarray, loop: ControlLoop) -> tuple[dict[str, Any], str | None]:
    """Feed the RUNNING rows to ``loop``'s start logic and motion monitor, as the loop does
    (both reset on entering RUNNING): the monitor's peaks and the first fault it would raise
    (its message), or None."""
    start, monitor = loop.start_logic, loop.motion_monitor
    monitor.clear_peaks()
    joints = loop.joints
    col = {name: np.stack([telemetry[f"{name}{j}"] for j in joints], -1).astype(float)
           for name in ("q", "qd", "q_ref", "u_applied")}  # fmt: skip
    running = telemetry["state"] == "running"
    fault, was_running = None, False
    for k in np.flatnonzero(running):
        if not was_running or not running[k - 1]:
            start.reset()
            monitor.reset()
        was_running = True
        lead = col["q_ref"][k] - col["q"][k]
        status = start.update(float(telemetry["t"][k]), col["u_applied"][k], col["qd"][k], lead)
        found = monitor.update(float(telemetry["t"][k]), lead, status, col["u_applied"][k])
        if found is not None and fault is None:
            fault = found.detail
    peaks = {name: dict(zip(joints, np.round(v, 4).tolist(), strict=True))
             for name, v in monitor.peaks.items()}  # fmt: skip
    return peaks, fault


def margins(run_dirs: list[Path]) -> dict[str, Any]:
    """Per run: the peaks, their ratio to the limits, the fault the monitor would raise; and
    the worst ratio over all runs."""
    runs: dict[str, Any] = {}
    worst: dict[str, float] = {"error": 0.0, "stall": 0.0, "hard_stall": 0.0}
    limits = None
    for folder in run_dirs:
        config_path = folder / "daemon.yaml"
        config = yaml.safe_load(config_path.read_text())
        loop = _loop(config, config_path)
        lim = loop.motion_monitor.limits
        limits = {
            "max_error": lim.max_error,
            "stall_time": lim.stall_time,
            "hard_stall_time": lim.hard_stall_time,
            "hard_command": lim.hard_command,
        }
        of = {"error": lim.max_error, "stall": lim.stall_time, "hard_stall": lim.hard_stall_time}
        peaks, fault = replay(read_telemetry(folder / "telemetry-0.csv"), loop)
        ratio = {name: round(max(v.values()) / of[name], 3) for name, v in peaks.items()}
        for name, r in ratio.items():
            worst[name] = max(worst[name], r)
        runs[folder.name] = {"peaks": peaks, "ratio_to_limit": ratio, "would_fault": fault}
    return {"limits": limits, "worst_ratio": worst, "runs": runs}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("runs", nargs="+", type=Path, help="run folders")
    args = parser.parse_args(argv)
    runs = [p for p in args.runs if (p / "telemetry-0.csv").exists()]
    if not runs:
        sys.exit("revnm-monitor-margins: no run folder with telemetry-0.csv given")
    report = margins(runs)
    print(json.dumps(report, indent=2))
    sys.exit(1 if any(r["would_fault"] for r in report["runs"].values()) else 0)


if __name__ == "__main__":
    main()
