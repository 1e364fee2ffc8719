#!/usr/bin/env python3
"""Benchmark of revnm-daemon's reaction latency and memory; prints one JSON object.

A synthetic cab in this process (the core's CabLink and the emulated plant, sensor values
as the HIL reads them) sends each state datagram to a real ``revnm-daemon`` subprocess over
loopback UDP and measures, on its own clock, the time until the answering command datagram
is back: the reaction latency as the peer sees it (goal: p99 <= 0.5 ms, max <= 2 ms over
10^4 ticks). The next state goes out as soon as the answer is in (lockstep), with the state's
``t`` on simulated time, so the daemon runs its full control path (the shipped configuration:
the simulation circle, repeated, with PD and dead-zone compensation) as it would at 20 Hz. Resident
memory of the daemon (VmRSS) is read from /proc before and after the measured ticks.

Usage: .venv/bin/python tools/bench_daemon.py [--ticks 10000] [--warmup 500]
       [--controller daemon/revnm_daemon/configs/tuned/hybrid.yaml]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import secrets
import socket
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from revnm.machine import load_machine
from revnm.protocol import CabLink, StatusBits
from revnm.protocol.events import CommandApplied
from revnm_hil.harness import DaemonProcess
from revnm_hil.plant import PlantParams, advance, initial_state, measure

SHIPPED = Path(__file__).parents[1] / "daemon/revnm_daemon/configs/daemon.yaml"


def _rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return -1


async def _run(
    ticks: int, warmup: int, telemetry: Path | None, controller: Path | None = None
) -> dict[str, object]:
    machine = load_machine()
    params = PlantParams.from_machine(machine)
    joints = machine.joint_names
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    cab_port = sock.getsockname()[1]
    # the shipped configuration, its circle repeated so that every tick runs the controller
    config = yaml.safe_load(SHIPPED.read_text())
    config["control"]["task"]["laps"] = 1000
    if controller is not None:  # a tuned controller file (configs/tuned/<name>.yaml)
        tuned = yaml.safe_load(Path(controller).read_text())
        config["control"]["controller"] = tuned["controller"]
        config.update(tuned.get("daemon") or {})
    config_path = (telemetry.parent if telemetry else Path(tempfile.gettempdir())) / "bench.yaml"
    config_path.write_text(yaml.safe_dump(config, sort_keys=False))
    args = ["--config", str(config_path), "--listen", "127.0.0.1:0"]
    args += ["--cab", f"127.0.0.1:{cab_port}"]
    if telemetry is not None:
        args += ["--telemetry", str(telemetry)]
    daemon = DaemonProcess(*args, "--log-level", "info")  # the "ready" line is info
    await daemon.start()
    target = ("127.0.0.1", daemon.port)
    loop = asyncio.get_running_loop()
    link = CabLink(joints, secrets.randbits(63), watchdog=1e9)
    state = initial_state(params, np.array([0.1, -1.7]))
    latencies = np.empty(ticks)
    rss_before = 0
    status = int(StatusBits.OPERATOR_ENABLE)
    drives = 0
    for k in range(warmup + ticks):
        if k == warmup:
            rss_before = _rss_kib(daemon.proc.pid)
        reading = measure(params, state, 7, k)
        u_now = link.valve_command
        datagram = link.state_datagram(
            t=k * params.period,
            q={j: float(reading.q[0, i]) for i, j in enumerate(joints)},
            p={j: tuple(map(float, reading.pressure[0, i])) for i, j in enumerate(joints)},
            pump=(float(reading.supply_pressure[0]), float(reading.displacement[0])),
            u=dict(u_now),
            status=status,
            now=k * params.period,
        )
        t0 = time.perf_counter()
        sock.sendto(datagram, target)
        answer = await asyncio.wait_for(loop.sock_recv(sock, 2048), 5.0)
        t1 = time.perf_counter()
        if k >= warmup:
            latencies[k - warmup] = t1 - t0
        for event in link.receive_datagram(answer, k * params.period + 0.001):
            if isinstance(event, CommandApplied) and str(event.command.mode) == "drive":
                drives += 1
        state = advance(params, state, np.array([link.valve_command[j] for j in joints]))
    rss_after = _rss_kib(daemon.proc.pid)
    code = await daemon.stop()
    sock.close()
    us = latencies * 1e6
    return {
        "ticks": ticks,
        "latency_us": {
            "p50": round(float(np.percentile(us, 50)), 1),
            "p99": round(float(np.percentile(us, 99)), 1),
            "max": round(float(us.max()), 1),
            "mean": round(float(us.mean()), 1),
            "over_1ms": int((us > 1000).sum()),
            "over_2ms": int((us > 2000).sum()),
            "slowest_ticks": [int(i) for i in np.argsort(us)[-5:][::-1]],
        },
        "goal": "p99 <= 500 us, max <= 2000 us",
        "goal_met": bool(np.percentile(us, 99) <= 500 and us.max() <= 2000),
        "drive_commands": drives,
        "daemon_rss_kib": {"before": rss_before, "after": rss_after},
        "daemon_exit_code": code,
        "telemetry": telemetry is not None,
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--ticks", type=int, default=10_000)
    parser.add_argument("--warmup", type=int, default=500)
    parser.add_argument(
        "--no-telemetry", action="store_true", help="run the daemon without telemetry"
    )
    parser.add_argument(
        "--controller",
        type=Path,
        default=None,
        help="tuned controller file, e.g. daemon/revnm_daemon/configs/tuned/hybrid.yaml",
    )
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        telemetry = None if args.no_telemetry else Path(tmp) / "telemetry.csv"
        result = asyncio.run(_run(args.ticks, args.warmup, telemetry, args.controller))
    result["controller"] = str(args.controller) if args.controller else "shipped (pd_compensated)"
    result["host"] = {"cpus": os.cpu_count(), "python": platform.python_version()}
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
