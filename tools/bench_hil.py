"""Benchmark revnm-hil's pacing; prints one JSON object.

- realtime: the HIL at 20 Hz for N periods with a trivial controller answering every state;
  the lateness of each tick (wall clock when the tick was served minus its absolute
  deadline, from the record's ``lateness`` column) as p50 / p99 / max, goal p99 <= 1 ms.
- lockstep: periods per second of the closed loop through real sockets, the HIL in its own
  process and the controller an in-process asyncio `ControllerLink` (revnm_hil.harness)
  answering hold, then drive once armed, as soon as each state arrives.

Usage: ``.venv/bin/python tools/bench_hil.py [--periods 1200] [--lockstep-periods 5000]``
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from revnm_hil.harness import HilProcess, ScriptedController, drive_when_armed

JOINTS = ("boom", "arm")
PERIOD = 0.05
GOAL_P99 = 1.0e-3  # s


async def _run(pacing: str, periods: int, record: Path, extra: list[str]) -> dict[str, Any]:
    controller = ScriptedController(JOINTS, policy=drive_when_armed({"boom": 0.3, "arm": -0.2}))
    host, port = await controller.open()
    hil = HilProcess(
        "--bind", "127.0.0.1:0", "--control", "off", "--controller", f"{host}:{port}",
        "--pacing", pacing, "--duration", str(periods * PERIOD), "--operator-enable",
        "--record", str(record), "--record-chunk", "200", "--stats-interval", "0", *extra,
    )  # fmt: skip
    try:
        await hil.start()
        code = await hil.wait(timeout=periods * PERIOD * 3 + 60)
    finally:
        await hil.kill()
        controller.close()
    if code != 0:
        raise RuntimeError(f"revnm-hil exited with {code}: {hil.stderr_text()}")
    return {"rows": np.load(record), "stopped": hil.events("stopped")[0], "controller": controller}


def _ms(values: np.ndarray, q: float) -> float:
    return round(float(np.percentile(values, q)) * 1e3, 4)


async def realtime(
    periods: int, folder: Path, fine_wait: str | None, rt_priority: int
) -> dict[str, Any]:
    extra = [] if fine_wait is None else ["--fine-wait", fine_wait]
    extra += ["--rt-priority", str(rt_priority)]
    run = await _run("realtime", periods, folder / "realtime.npy", extra)
    rows, stopped = run["rows"], run["stopped"]
    lateness = rows["lateness"][rows["skipped"] == 0]
    arrivals = np.diff(np.array(run["controller"].state_times))
    return {
        "periods": len(rows),
        "rate_hz": 1.0 / PERIOD,
        "rt_priority": rt_priority,
        "lateness_ms": {
            "p50": _ms(lateness, 50),
            "p99": _ms(lateness, 99),
            "max": round(float(lateness.max()) * 1e3, 4),
            "mean": round(float(lateness.mean()) * 1e3, 4),
        },
        "goal_p99_ms": GOAL_P99 * 1e3,
        "goal_met": bool(np.percentile(lateness, 99) <= GOAL_P99),
        "overruns": int(stopped["overruns"]),
        "commands_applied": int(stopped["applied"]),
        "state_interval_at_controller_ms": {
            "p1": _ms(arrivals, 1),
            "p50": _ms(arrivals, 50),
            "p99": _ms(arrivals, 99),
        },
    }


async def lockstep(periods: int, folder: Path) -> dict[str, Any]:
    run = await _run("lockstep", periods, folder / "lockstep.npy", [])
    rows, stopped = run["rows"], run["stopped"]
    wall = rows["wall"]
    elapsed = float(wall[-1] - wall[0])
    rate = (len(rows) - 1) / elapsed
    return {
        "periods": len(rows),
        "elapsed_s": round(elapsed, 3),
        "periods_per_second": round(rate, 1),
        "times_real_time": round(rate * PERIOD, 1),
        "mean_period_us": round(1e6 / rate, 1),
        "lockstep_timeouts": int(stopped["lockstep_timeouts"]),
        "commands_applied": int(stopped["applied"]),
    }


async def main_async(args: argparse.Namespace) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="bench_hil_") as tmp:
        folder = Path(tmp)
        out: dict[str, Any] = {
            "benchmark": "revnm-hil pacing",
            "python": sys.version.split()[0],
            "machine": platform.machine(),
            "cpus": os.cpu_count(),
        }
        if args.periods > 0:
            out["realtime"] = await realtime(args.periods, folder, args.fine_wait, args.rt_priority)
        if args.lockstep_periods > 0:
            out["lockstep"] = await lockstep(args.lockstep_periods, folder)
        return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--periods", type=int, default=1200, help="real-time periods (20 Hz)")
    parser.add_argument("--lockstep-periods", type=int, default=5000, help="lockstep periods")
    parser.add_argument("--fine-wait", help="pass --fine-wait S to the HIL (default: its own)")
    parser.add_argument(
        "--rt-priority", type=int, default=0, help="pass --rt-priority N to the HIL (SCHED_FIFO)"
    )
    args = parser.parse_args(argv)
    print(json.dumps(asyncio.run(main_async(args)), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
