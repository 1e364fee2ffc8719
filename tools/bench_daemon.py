#!/usr/bin/env python3
"""Benchmark of revnm-daemon's reaction latency, per stage of its tick; prints one JSON object.

A synthetic cab in this process (the core's CabLink and the emulated plant, sensor values as
the HIL reads them) sends each state datagram to a real ``revnm-daemon`` subprocess over
loopback UDP and measures, on its own clock, the time until *the command that acks that
state* is back: the reaction latency as the peer sees it. Answers are matched by ``ack``, never
by arrival: a hold the daemon sent on its timer (acking an older state) is counted as
``stale_answers`` and skipped. The next state goes out as soon as its predecessor's answer is
in (lockstep), with the state's ``t`` on simulated time, so the daemon runs its full control
path (the shipped configuration with the tuned controller, the simulation circle repeated) as
at 20 Hz, only back to back. ``--pace 0.05`` sends them at the machine's period instead: the
daemon then idles between ticks as it does on a machine (its telemetry thread has written the
row before the next state comes; its caches have gone cold), at 20 ticks per second.

What is measured is checked (issue 13): everything is warmed up before the first state (the
plant's numba compile here; the daemon warms its ONNX model before READY) and the first
``--warmup`` ticks are not measured; every measured tick counts whether its answer was a
``drive`` the cab applied. A configuration that drove on fewer than 99 % of its measured
ticks (or whose daemon did not exit 0) reports no goal: it says why, and the bench exits 1.

Per-stage times come from the daemon itself (:mod:`revnm_daemon.stages`): SIGUSR1 after the
warm-up starts its stage record over, SIGUSR1 after the measured ticks logs it ('stage
times'); the daemon's watchdog is set to 5 s so the pause for that line does not lose the link.

``daemon_cpu_us_per_tick``: the daemon's CPU time (every thread, from /proc) over the
measured ticks, per tick: what a tick costs, far less sensitive to the other load of a shared
machine than the latency, which counts every preemption.

Configurations: both shipped controllers (``pd_compensated``, ``hybrid``: their tuned files
in ``daemon/revnm_daemon/configs/tuned/``), each with telemetry on and off.
``--baseline DIR`` also runs every configuration on the daemon of another source tree (e.g.
``git archive COMMIT | tar -x -C DIR``; it must have the stage timer, commit 'stage timer'
of issue 13 or later), alternating with the current tree, so a before/after comparison
shares one run on a noisy machine.

Scheduling: by default (``--scheduling unit``) this process takes the CPU scheduling of the
shipped unit, ``systemd/revnm-daemon.service`` (``CPUSchedulingPolicy=fifo``,
``CPUSchedulingPriority=``), before it starts any daemon, which inherits it, as the unit
deploys it. The synthetic cab shares it: it stands in for the cab computer, which is another
computer, so its own wake-ups must not be what is measured. Without the privilege for that
(CAP_SYS_NICE) the bench runs under the default policy and its JSON says so
(``scheduling.refused``). ``--scheduling default`` measures without real-time scheduling.

Goal (issue 13): the hybrid with telemetry on, p99 <= 500 us and max <= 2000 us.

Usage: .venv/bin/python tools/bench_daemon.py [--ticks 10000] [--warmup 500]
       [--controllers pd_compensated hybrid] [--telemetry on off] [--baseline DIR]
       [--scheduling unit|default] [--pace 0.05]
Exit: 0 every configuration drove (goal met or not, see "goal"); 1 a configuration did not
measure what it names.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import signal
import socket
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from revnm.machine import load_machine
from revnm.protocol import CabLink, StatusBits
from revnm.protocol.codec import decode
from revnm.protocol.events import CommandApplied
from revnm.protocol.messages import CommandMessage
from revnm_hil.harness import DaemonProcess
from revnm_hil.plant import PlantParams, advance, initial_state, measure

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "daemon/revnm_daemon/configs/daemon.yaml"
UNIT = ROOT / "systemd/revnm-daemon.service"
TUNED = ROOT / "daemon/revnm_daemon/configs/tuned"
CONTROLLERS = ("pd_compensated", "hybrid")
GOAL_P99_US, GOAL_MAX_US = 500.0, 2000.0
MIN_DRIVE_SHARE = 0.99
PACKAGES = ("core", "daemon", "hil", "tools")


def _rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return -1


def _cpu_s(pid: int) -> float:
    """CPU time (user + system, s) the process used so far: the cost of its ticks, robust to
    the other load of a shared machine as wall-clock latency is not."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _config(folder: Path, controller: str, duration: float, tree: Path | None) -> Path:
    """The shipped daemon configuration with the tuned ``controller`` (both of ``tree``,
    default this one), its circle repeated for longer than ``duration`` s (every tick runs
    the controller; the circle's period is 10 s), a watchdog long enough for the SIGUSR1
    pauses."""
    root = ROOT if tree is None else tree
    config = yaml.safe_load((root / SHIPPED.relative_to(ROOT)).read_text())
    config["control"]["task"]["laps"] = int(duration / 10.0) + 3
    tuned = yaml.safe_load((root / TUNED.relative_to(ROOT) / f"{controller}.yaml").read_text())
    config["control"]["controller"] = tuned["controller"]
    config.update(tuned.get("daemon") or {})
    config["watchdog"] = 5.0
    path = folder / f"bench-{controller}-{'base' if tree else 'current'}.yaml"
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    return path


def _env(tree: Path | None) -> dict[str, str] | None:
    """The daemon's environment: the caller's (without REVNM_DAEMON_*), and for another
    source tree its packages first on the path."""
    if tree is None:
        return None
    env = {k: v for k, v in os.environ.items() if not k.startswith("REVNM_DAEMON_")}
    env["PYTHONPATH"] = os.pathsep.join(str(tree / p) for p in PACKAGES)
    return env


async def _stage_times(daemon: DaemonProcess, timeout: float = 10.0) -> dict[str, Any]:
    """Ask the daemon for its stage record (SIGUSR1) and wait for the 'stage times' line."""
    before = len(daemon.events("stage times"))
    daemon.signal(signal.SIGUSR1)
    deadline = time.monotonic() + timeout
    while len(daemon.events("stage times")) == before:
        if time.monotonic() > deadline or daemon.proc.returncode is not None:
            raise RuntimeError(f"no 'stage times' line from the daemon: {daemon.stderr_text()}")
        await asyncio.sleep(0.002)
    line = dict(daemon.events("stage times")[-1])
    for key in ("event", "level", "timestamp", "logger", "app"):
        line.pop(key, None)
    return line


async def _run(
    controller: str,
    telemetry: bool,
    ticks: int,
    warmup: int,
    tree: Path | None,
    folder: Path,
    pace: float = 0.0,
) -> dict[str, Any]:
    machine = load_machine()
    params = PlantParams.from_machine(machine)
    joints = machine.joint_names
    period = params.period
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(5.0)  # blocking: the cab's own wake-up adds no event loop to the figure
    config = _config(folder, controller, (warmup + ticks) * period, tree)
    args = ["--config", str(config), "--listen", "127.0.0.1:0"]
    args += ["--cab", f"127.0.0.1:{sock.getsockname()[1]}", "--log-level", "info"]
    csv = folder / f"telemetry-{controller}-{'base' if tree else 'current'}.csv"
    csv.unlink(missing_ok=True)
    if telemetry:
        args += ["--telemetry", str(csv)]
    daemon = DaemonProcess(*args, env=_env(tree))
    await daemon.start()
    target = ("127.0.0.1", daemon.port)
    link = CabLink(joints, int.from_bytes(os.urandom(7), "big"), watchdog=1e9)
    state = initial_state(params, np.array([0.1, -1.7]))
    status = int(StatusBits.OPERATOR_ENABLE)
    latencies = np.full(ticks, np.nan)
    drove = np.zeros(ticks, dtype=bool)
    stale = 0
    rss_before = 0
    cpu_before = 0.0
    t_paced = time.perf_counter()
    try:
        for k in range(warmup + ticks):
            i = k - warmup
            if i == 0:
                await _stage_times(daemon)  # the warm-up's record is dropped
                rss_before = _rss_kib(daemon.proc.pid)
                cpu_before = _cpu_s(daemon.proc.pid)
            elif k % 200 == 0:
                await asyncio.sleep(0)  # let the log readers drain the daemon's stderr
            reading = measure(params, state, 7, k)
            datagram = link.state_datagram(
                t=k * period,
                q={j: float(reading.q[0, n]) for n, j in enumerate(joints)},
                p={j: tuple(map(float, reading.pressure[0, n])) for n, j in enumerate(joints)},
                pump=(float(reading.supply_pressure[0]), float(reading.displacement[0])),
                u=dict(link.valve_command),
                status=status,
                now=k * period,
            )
            seq = k  # the cab's states count from 0
            if pace:  # the cab's own period: the daemon idles between ticks as on a machine
                due = t_paced + k * pace
                while (left := due - time.perf_counter()) > 0:
                    time.sleep(left)
            t0 = time.perf_counter()
            sock.sendto(datagram, target)
            while True:  # the answer to this state, by ack; older answers are skipped
                answer = sock.recv(2048)
                t1 = time.perf_counter()
                message = decode(answer)
                if isinstance(message, CommandMessage) and message.ack[1] == seq:
                    break
                stale += i >= 0
                link.receive_datagram(answer, k * period + 0.001)
            applied = any(
                isinstance(e, CommandApplied) and str(e.command.mode) == "drive"
                for e in link.receive_datagram(answer, k * period + 0.001)
            )
            if i >= 0:
                latencies[i] = t1 - t0
                drove[i] = applied
            state = advance(params, state, np.array([link.valve_command[j] for j in joints]))
        cpu_after = _cpu_s(daemon.proc.pid)
        stage_times = await _stage_times(daemon)
        rss_after = _rss_kib(daemon.proc.pid)
    finally:
        code = await daemon.stop()
        sock.close()
    stopped = (daemon.events("stopped") or [{}])[-1]
    us = latencies * 1e6
    drives = int(drove.sum())
    share = drives / ticks
    problems = []
    if share < MIN_DRIVE_SHARE:
        problems.append(f"drove on {drives} of {ticks} measured ticks (< {MIN_DRIVE_SHARE:.0%})")
    if code != 0:
        problems.append(f"the daemon exited {code}")
    out: dict[str, Any] = {
        "controller": controller,
        "telemetry": telemetry,
        "tree": str(tree) if tree else "current",
        "ticks": ticks,
        "warmup": warmup,
        "latency_us": {
            "p50": round(float(np.percentile(us, 50)), 1),
            "p99": round(float(np.percentile(us, 99)), 1),
            "max": round(float(us.max()), 1),
            "mean": round(float(us.mean()), 1),
            "over_1ms": int((us > 1000).sum()),
            "over_2ms": int((us > 2000).sum()),
            "slowest_ticks": [int(n) for n in np.argsort(us)[-5:][::-1]],
        },
        "daemon_cpu_us_per_tick": round((cpu_after - cpu_before) / ticks * 1e6, 1),
        "drives": drives,
        "drive_share": round(share, 4),
        "stale_answers": stale,
        "measured": not problems,
        "problems": problems,
        "stage_times": stage_times,
        "daemon": {
            "exit_code": code,
            "rss_kib": {"before": rss_before, "after": rss_after},
            "supervisor": stopped.get("supervisor"),
            "counters": stopped.get("counters"),
            "telemetry_dropped": stopped.get("telemetry_dropped"),
        },
    }
    if telemetry:
        rows = sum(1 for _ in csv.open()) - 1 if csv.exists() else 0
        out["telemetry_rows"] = rows  # one per accepted state: warm-up + measured ticks
        if rows != warmup + ticks:
            out["problems"].append(f"{rows} telemetry rows for {warmup + ticks} states")
            out["measured"] = False
    return out


def unit_scheduling(unit: Path = UNIT) -> tuple[str, int]:
    """(policy, priority) of a systemd unit's ``[Service]`` (``CPUSchedulingPolicy=``,
    ``CPUSchedulingPriority=``; "other", 0 where it sets none)."""
    policy, priority = "other", 0
    for line in unit.read_text().splitlines():
        key, _, value = line.strip().partition("=")
        if key == "CPUSchedulingPolicy":
            policy = value.strip()
        elif key == "CPUSchedulingPriority":
            priority = int(value)
    return policy, priority


_POLICIES = {"fifo": "SCHED_FIFO", "rr": "SCHED_RR", "other": "SCHED_OTHER"}


def apply_scheduling(policy: str, priority: int) -> dict[str, Any]:
    """Give this process (and so every daemon it starts) ``policy`` at ``priority``; what was
    applied, or why not (``refused``)."""
    name = _POLICIES.get(policy)
    if name is None:
        raise ValueError(f"{UNIT}: CPUSchedulingPolicy={policy}: the bench knows {_POLICIES}")
    out: dict[str, Any] = {"policy": name, "priority": priority, "source": str(UNIT.name)}
    if name == "SCHED_OTHER":
        return out
    try:
        os.sched_setscheduler(0, getattr(os, name), os.sched_param(priority))
    except OSError as error:
        return {"policy": "SCHED_OTHER", "priority": 0, "refused": f"{name} {priority}: {error}"}
    return out


def _warm_plant() -> None:
    """Compile the plant (numba) before any daemon runs: its first call takes ~1 s."""
    machine = load_machine()
    params = PlantParams.from_machine(machine)
    state = initial_state(params, np.array([0.1, -1.7]))
    measure(params, state, 7, 0)
    advance(params, state, np.zeros(len(machine.joint_names)))


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--ticks", type=int, default=10_000, help="measured ticks per run")
    parser.add_argument("--warmup", type=int, default=500, help="ticks before measuring")
    parser.add_argument("--controllers", nargs="+", choices=CONTROLLERS, default=CONTROLLERS)
    parser.add_argument("--telemetry", nargs="+", choices=("on", "off"), default=("on", "off"))
    parser.add_argument(
        "--baseline", type=Path, default=None, help="also run the daemon of this source tree"
    )
    parser.add_argument(
        "--scheduling",
        choices=("unit", "default"),
        default="unit",
        help="unit: the shipped systemd unit's CPU scheduling (SCHED_FIFO); default: none",
    )
    parser.add_argument(
        "--pace",
        type=float,
        default=0.0,
        help="s between states (0.05: the machine's 20 Hz); default 0: back to back",
    )
    args = parser.parse_args()
    if args.ticks < 100 or args.warmup < 50:
        parser.error("need --ticks >= 100 and --warmup >= 50 (arming takes 20 states)")
    if args.baseline is not None and not (args.baseline / "daemon/revnm_daemon").is_dir():
        parser.error(f"--baseline {args.baseline}: no daemon/revnm_daemon in it")
    scheduling = (
        apply_scheduling(*unit_scheduling())
        if args.scheduling == "unit"
        else {"policy": "SCHED_OTHER", "priority": 0, "source": "--scheduling default"}
    )
    _warm_plant()
    trees = [None] if args.baseline is None else [args.baseline.resolve(), None]
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for controller in args.controllers:
            for telemetry in args.telemetry:
                for tree in trees:
                    on = telemetry == "on"
                    run = _run(controller, on, args.ticks, args.warmup, tree, Path(tmp), args.pace)
                    result = asyncio.run(run)
                    runs.append(result)
                    print(
                        f"{controller} telemetry {telemetry} {result['tree']}: "
                        f"p50 {result['latency_us']['p50']} p99 {result['latency_us']['p99']} "
                        f"max {result['latency_us']['max']} us, drives {result['drives']}",
                        file=sys.stderr,
                    )
    goal: dict[str, Any] = {"target": "hybrid, telemetry on: p99 <= 500 us, max <= 2000 us"}
    judged = [r for r in runs if r["controller"] == "hybrid" and r["telemetry"]]
    judged = [r for r in judged if r["tree"] == "current"]
    if not judged:
        goal["met"] = None
        goal["note"] = "not measured: run with --controllers hybrid --telemetry on"
    elif not judged[0]["measured"]:
        goal["met"] = None
        goal["note"] = "not reported: " + "; ".join(judged[0]["problems"])
    else:
        lat = judged[0]["latency_us"]
        goal["met"] = bool(lat["p99"] <= GOAL_P99_US and lat["max"] <= GOAL_MAX_US)
        goal["p99_us"], goal["max_us"] = lat["p99"], lat["max"]
    goal["scheduling"] = scheduling["policy"]
    goal["pace_s"] = args.pace
    result = {
        "goal": goal,
        "scheduling": scheduling,
        "runs": runs,
        "host": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "load_average": os.getloadavg(),
        },
    }
    print(json.dumps(result, indent=2))
    failed = [r for r in runs if not r["measured"]]
    for r in failed:
        print(
            f"bench_daemon: {r['controller']} telemetry {r['telemetry']} ({r['tree']}) did not "
            f"measure what it names: {'; '.join(r['problems'])}",
            file=sys.stderr,
        )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
