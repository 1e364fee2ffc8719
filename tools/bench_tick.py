#!/usr/bin/env python3
"""The CPU cost of revnm-daemon's tick, per stage, in-process; prints one JSON object.

``tools/bench_daemon.py`` measures the latency a peer sees, which on a shared machine counts
every preemption. This one measures what a tick *costs*: the daemon's service
(:class:`revnm_daemon.service.DaemonService`, its datagram path from decode to the telemetry
hand-over, a fake transport instead of the socket) is fed a fixed state sequence in this
process, and its stage timer (:mod:`revnm_daemon.stages`) reads the thread's CPU clock
(``time.thread_time``) instead of the wall clock. The states close the loop on the
reference (each state's angles move a third of the way to where the reference stood, seeded
noise), so every tick after arming drives; the run is refused (exit 1) if fewer than 99 % of
the measured ticks drove.

``--gap S [S ...]`` idles S seconds (a sleep) before each tick, one run per value: what a tick
costs after the daemon has waited that long, as it waits 50 ms between the states of a
machine at 20 Hz. On this shared 2-core VM every stage costs about 2.5x more after a gap of
5 ms or more than back to back, which is what ``tools/bench_daemon.py --pace 0.05`` sees on
the round trip. Most likely the tick's code and data leave the caches meanwhile: a busy loop
of this process in place of the sleep costs the tick the same, while a small loop of float
arithmetic timed after such a gap is not slower; the model's run (600 kB of weights) is 4x
slower after it.

``--baseline DIR`` runs the same in a subprocess on the code of another source tree (one
with the stage timer, e.g. ``git archive COMMIT | tar -x -C DIR``), alternating, so the
before and after of a change share one run.

Usage: .venv/bin/python tools/bench_tick.py [--ticks 2000] [--warmup 300]
       [--controllers pd_compensated hybrid (any tuned file: hybrid_damped ...)]
       [--gap 0 0.005 0.05] [--baseline DIR] [--repeats 2]
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import json
import os
import subprocess
import sys
import tempfile
import time
import types
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from revnm.control import Ready
from revnm.logs import configure_logging
from revnm.protocol import CabLink, StatusBits
from revnm.protocol.codec import decode
from revnm_daemon import service as service_module
from revnm_daemon import stages as stages_module
from revnm_daemon.config import EXAMPLE_CONFIG, OPTIONS, build_config, resolve
from revnm_daemon.telemetry import TelemetryWriter

ROOT = Path(__file__).resolve().parents[1]
CONTROLLERS = ("pd_compensated", "hybrid")  # the default; any tuned file's name is accepted
TUNED = EXAMPLE_CONFIG.parent / "tuned"
PACKAGES = ("core", "daemon", "hil", "tools")


class _Transport:
    """Stands in for the UDP transport: keeps the last datagram sent."""

    last: bytes = b""

    def sendto(self, data: bytes, addr: object) -> None:
        self.last = data

    def close(self) -> None:
        pass


def _service(folder: Path, controller: str, duration: float, telemetry: bool) -> Any:
    # the stage timer and the tick's own timing on the thread's CPU clock
    cpu = types.SimpleNamespace(perf_counter=time.thread_time)
    stages_module.time = cpu
    service_module.time = cpu
    config = yaml.safe_load(EXAMPLE_CONFIG.read_text())
    config["control"]["task"]["laps"] = int(duration / 10.0) + 3
    tuned = yaml.safe_load((TUNED / f"{controller}.yaml").read_text())
    config["control"]["controller"] = tuned["controller"]
    config["watchdog"] = 1e6
    config["tick_budget"] = 0.05  # CPU time: the overrun monitor never trips here
    config["overrun_limit"] = config["overrun_window"] = 1000
    path = folder / f"tick-{controller}.yaml"
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    settings = resolve(build_config({o.name: None for o in OPTIONS}, {}, str(path)))
    svc = service_module.DaemonService(settings)
    svc._loop = asyncio.new_event_loop()
    svc.transport = _Transport()
    svc._columns = svc._telemetry_columns()
    svc._column_set = frozenset(svc._columns)
    if telemetry:
        csv = folder / f"tick-{controller}.csv"
        csv.unlink(missing_ok=True)
        if hasattr(svc, "_telemetry_row"):
            svc.telemetry = TelemetryWriter(csv, svc._columns, row=svc._telemetry_row)
        else:  # a tree from before the row hand-over (the tick builds the row)
            svc.telemetry = TelemetryWriter(csv, svc._columns)
    svc.control.handle(Ready())
    return svc


def measure(
    controller: str, ticks: int, warmup: int, telemetry: bool, gap: float = 0.0
) -> dict[str, Any]:
    """One run of this process's code (see the module docstring); ``gap`` s of sleep before
    each tick."""
    configure_logging("warning", app="bench-tick")  # (stderr: stdout is the JSON's)
    with tempfile.TemporaryDirectory() as tmp:
        period = 0.05
        svc = _service(Path(tmp), controller, (warmup + ticks) * period, telemetry)
        joints = svc.joints
        cab = CabLink(joints, 11, watchdog=1e9)
        rng = np.random.default_rng(5)
        q = np.array([0.1, -1.7])
        drives = 0
        process_cpu = 0.0
        for k in range(warmup + ticks):
            if k == warmup:
                svc.stages.reset()
                process_cpu = time.process_time()
            t = k * period
            u_now = cab.valve_command
            u = np.array([u_now[j] for j in joints])
            plan = svc.control.plan
            target = plan.sample(svc.control.clock.tau).q if plan is not None else q
            q = q + 0.35 * (target - q) + rng.normal(0.0, 3e-4, q.size)
            datagram = cab.state_datagram(
                t=t,
                q={j: float(q[i]) for i, j in enumerate(joints)},
                p={
                    j: (8e6 + 4e6 * u[i] + rng.normal(0, 1e5), 6e6 - 3e6 * u[i])
                    for i, j in enumerate(joints)
                },
                pump=(2.5e7, 0.5),
                u=dict(u_now),
                status=int(StatusBits.OPERATOR_ENABLE),
                now=t,
            )
            if gap:
                time.sleep(gap)
            svc.datagram_received(datagram, ("127.0.0.1", 1))
            answer = svc.transport.last
            drives += k >= warmup and str(decode(answer).mode) == "drive"
            cab.receive_datagram(answer, t + 0.001)
        process_cpu = time.process_time() - process_cpu
        summary = svc.stages.summary()
        if svc.telemetry is not None:
            svc.telemetry.close()
        svc._loop.close()
    return {
        "controller": controller,
        "telemetry": telemetry,
        "gap_s": gap,
        "ticks": ticks,
        "drives": int(drives),
        "measured": drives >= 0.99 * ticks,
        # every thread of this process over the measured ticks (the telemetry writer's too)
        "process_cpu_us_per_tick": round(process_cpu / ticks * 1e6, 1),
        "tick_cpu_us": summary.get("total_us"),
        "stages_cpu_us": summary.get("stages_us"),
    }


def _in_tree(
    tree: Path, controller: str, ticks: int, warmup: int, telemetry: bool, gap: float
) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("REVNM_")}
    env["PYTHONPATH"] = os.pathsep.join(str(tree / p) for p in PACKAGES)
    code = (
        "import json, sys; sys.path.insert(0, sys.argv[1]); import bench_tick as b; "
        "print(json.dumps(b.measure(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), "
        "sys.argv[5] == 'on', float(sys.argv[6]))))"
    )
    tel = "on" if telemetry else "off"
    args = [str(ROOT / "tools"), controller, str(ticks), str(warmup), tel, str(gap)]
    out = subprocess.run(
        [sys.executable, "-c", code, *args], env=env, capture_output=True, text=True, check=False
    )
    if out.returncode != 0:
        raise RuntimeError(f"{tree}: {out.stderr[-3000:]}")
    result = json.loads(out.stdout.strip().splitlines()[-1])
    result["tree"] = str(tree)
    return result


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--ticks", type=int, default=2000)
    parser.add_argument("--warmup", type=int, default=300)
    tuned = sorted(p.stem for p in TUNED.glob("*.yaml"))
    parser.add_argument("--controllers", nargs="+", choices=tuned, default=CONTROLLERS)
    parser.add_argument("--telemetry", nargs="+", choices=("on", "off"), default=("on",))
    parser.add_argument("--baseline", type=Path, default=None)
    parser.add_argument("--repeats", type=int, default=1, help="alternations per configuration")
    parser.add_argument(
        "--gap", type=float, nargs="+", default=(0.0,), help="s of idle before each tick"
    )
    args = parser.parse_args()
    trees = [None] if args.baseline is None else [args.baseline.resolve(), ROOT]
    runs = []
    for _ in range(args.repeats):
        for controller in args.controllers:
            for tel, gap, tree in itertools.product(args.telemetry, args.gap, trees):
                on = tel == "on"
                if tree is None:
                    result = measure(controller, args.ticks, args.warmup, on, gap)
                    result["tree"] = "current"
                else:
                    result = _in_tree(tree, controller, args.ticks, args.warmup, on, gap)
                runs.append(result)
                print(
                    f"{controller} telemetry {tel} gap {gap} s {result['tree']}: tick CPU "
                    f"{result['tick_cpu_us']}, process {result['process_cpu_us_per_tick']}",
                    file=sys.stderr,
                )
    print(json.dumps({"runs": runs, "load_average": os.getloadavg()}, indent=2))
    return 0 if all(r["measured"] for r in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
