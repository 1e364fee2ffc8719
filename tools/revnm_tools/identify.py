"""revnm-identify: probe a machine through revnm-daemon, then write its commissioning file.

Two steps, each a command (docs/NEW_MACHINE.md), each usable against the bench HIL as
against a real cab at ``HOST:PORT``:

``revnm-identify run --cab HOST:PORT --listen HOST:PORT --machine FILE --base-config FILE
--out DIR``
    Runs one revnm-daemon per probe (the user's base config patched for it: the task holds
    the machine at the probe's pose, the controller is the open-loop ``probe`` kind,
    :mod:`revnm.control.probe`), so every probe is guarded by what guards any run: operator
    enable, the supervisor, the sensor checks, the limiter's soft limits and the motion
    monitor (armed: a joint at >= 90 % command that does not move is a fault, as is a start
    that never comes). Per joint and command direction, two probes:

    - *ramp*: a rest (sensor noise and quantum), then the command rises slowly from 0
      (``--ramp-rate``, 1/s) to ``--ramp-to``: where the joint starts to move is its dead
      zone in that direction;
    - *step*: from near one end of the stroke, a step to full command (``command.max_abs``)
      held until the soft limit comes near (the probe ends the segment there): the rate at
      full command and the start delay.

    The other joint is held at mid-stroke by its PD. Each probe writes ``DIR/<probe>.csv`` (the
    daemon's telemetry) and its log; ``DIR/plan.json`` the plan, ``DIR/manifest.json`` what ran.
    Operator release stops the run cleanly with what is saved. Without ``--cab`` the tool
    starts its own bench ``revnm-hil`` (lockstep) on free loopback ports, as the other tools.

``revnm-identify analyse DIR --machine FILE --out commissioning.yaml``
    Reads only the probes' telemetry (never the HIL's record or a ``plant`` section) and
    writes the commissioning file (:mod:`revnm.commissioning`) and ``DIR/analysis.json``
    (the details: onsets, the samples the rates came from).

``revnm-identify compare DIR --hil-machine FILE``
    The benchmark's check, on the bench only: the analysis against what the emulator's
    ``plant`` section predicts (:func:`emulator_expected`), as JSON.

What is measured (the analysis; centred windows: offline, so no estimation lag):

- *motion* of a joint: its rate in the commanded direction (sign(dq/du) from the cylinder
  geometry) above ``RATE_THRESHOLD`` = 0.01 rad/s, the start logic's own "moving"
  (:class:`revnm.control.start_logic.StartConfig`), for ``HOLD_SAMPLES`` samples in a row;
  the rate is a least-squares slope over a centred window;
- *dead zone* (ramp): the cab's applied command (``u_applied``) at the first motion;
- *start delay* (step): s from the step command to the first sample where the angle has
  left its rest by more than the noise explains (5 std, 2 quanta);
- *rate at full* (step): the median rate over the samples at full applied command, from
  ``SETTLE`` s after the motion started until the soft limit ended the segment;
- *noise, quantum* (rests): the standard deviation of the angle about its linear trend; the
  smallest step between distinct readings (0 when the reading is not quantised);
- *pressure ranges*: min and max of the chamber (and pump) pressures the cab reported.

The emulator's truth (for the benchmark: :func:`emulator_expected`) is defined the same way,
on the noise-free plant: the dead zone is the command at which the true joint rate first
exceeds 0.01 rad/s in the commanded direction on a quasi-static ramp (``TRUTH_RAMP_RATE``)
from rest at the probe's pose, the other joint's valve closed. It is more than eq 10's
D_r + D_w / 2 (the dead zone and, from rest, half the hysteresis play before the spool
moves; the spool lag T_v only delays it): the emulator's valves are open-centre, so a joint
that must lift a load moves only once its spool has closed the centre bypass far enough
(``bypass_closed_at``) for the supply pressure to exceed the load's holding pressure, and
the pump has stroked up (negative flow control) -- a dead band that grows with the load, so
it depends on the pose and the direction (none when gravity helps). The rate at full is the
median true rate over the same joint-angle interval the analysis used, with the same step.
"""

from __future__ import annotations

import argparse
import asyncio
import csv
import datetime
import json
import math
import signal
import socket
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from revnm.commissioning import Commissioning, JointCommissioning, save_commissioning
from revnm.config import ConfigError
from revnm.control.controllers import joint_directions
from revnm.control.start_logic import StartConfig
from revnm.kinematics import Kinematics
from revnm.machine import MachineDescription, load_machine
from revnm_tools.daemon_run import (
    OperatorReleasedError,
    machine_value,
    read_base_config,
    wait_outcome,
)

ROOT = Path(__file__).parents[2]
SHIPPED = ROOT / "daemon/revnm_daemon/configs/daemon.yaml"
RATE_THRESHOLD = StartConfig().rate_threshold  #: rad/s: "moving", as the start logic says
HOLD_SAMPLES = 5  #: motion must last this many samples in a row
RAMP_WINDOW = 5  #: samples each side of the centred slope for ramps and rates
SETTLE = 0.5  #: s after motion starts before a step's rate counts as "at full"
TRUTH_RAMP_RATE = 0.005  #: 1/s: the quasi-static ramp of the emulator's expected dead zone
MAX_OVERRUN_RETRIES = 4  #: a probe that ends in a tick-overrun fault is run again this often


# --- the plan --------------------------------------------------------------------------------


@dataclass(frozen=True)
class ProbeSettings:
    """ramp_rate: 1/s; ramp_to: command at a ramp's end; rest: s at rest before a ramp (noise);
    step_rest: s before a step; step_time: s a step lasts at most (the soft limit ends it
    earlier); ramp_start / step_start: piston position (share of the stroke) a ramp / step
    starts from, driving towards the far end; joints: the joints to probe (None: all)."""

    ramp_rate: float = 0.02
    ramp_to: float = 0.7
    rest: float = 3.0
    step_rest: float = 1.5
    step_time: float = 10.0
    ramp_start: float = 0.35
    step_start: float = 0.12
    joints: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        if not (0.0 < self.ramp_rate <= 1.0 and 0.0 < self.ramp_to <= 1.0):
            raise ValueError("ramp_rate must be in (0, 1] 1/s and ramp_to in (0, 1]")
        if not (self.rest >= 1.0 and self.step_rest >= 0.5 and self.step_time > 1.0):
            raise ValueError("rest >= 1 s, step_rest >= 0.5 s, step_time > 1 s")
        if not (0.0 < self.step_start < 0.5 and 0.0 < self.ramp_start < 0.5):
            raise ValueError("ramp_start and step_start are shares of the stroke in (0, 0.5)")


@dataclass(frozen=True)
class Probe:
    """One daemon run: ``kind`` ramp or step of ``joint`` with command sign ``sign``."""

    name: str
    joint: str
    kind: str
    sign: int  #: +1: the cylinder extends; -1: it retracts
    pose: dict[str, float]  #: rad
    schedule: list[list[float]]  #: [t s, u] from the probe's start
    motion_from: float  #: s (probe time) the ramp or step begins
    start: dict[str, float]  #: the control.start patch
    monitor: dict[str, float]  #: the control.monitor patch

    @property
    def duration(self) -> float:
        return float(self.schedule[-1][0])


def plan_probes(machine: MachineDescription, settings: ProbeSettings) -> list[Probe]:
    """The probes for `machine`: per joint and direction a ramp and a step (module docstring).

    Safety limits of a probe run (under the base config's other keys): ``start.command_margin``
    0.3, so a held joint's small PD commands inside its (unknown) dead zone are not "commanded"
    and only the probe's own commands are judged; a ramp's ``start.timeout`` covers the ramp
    (it may not move before its end), a step keeps the base config's (a valve or sensor stuck
    at full command from rest faults within it); ``monitor.max_error`` is the joint's whole
    range (an open-loop joint tracks no reference; the sensor checks bound the range) and
    ``monitor.hard_command`` 90 % of ``command.max_abs`` (a joint at full command that stops
    while moving is a fault), the stall time long enough for a held joint in its dead zone.
    """
    kin = Kinematics.from_machine(machine)
    joints = machine.joint_names
    chosen = settings.joints or joints
    unknown = [j for j in chosen if j not in joints]
    if unknown:
        raise ValueError(f"not joints of {machine.name}: {', '.join(unknown)}")
    lo, hi = kin.joint_limits()
    full = machine.command.max_abs
    probes: list[Probe] = []
    for name in chosen:
        i = joints.index(name)
        span = float(hi[i] - lo[i])
        for sign in (1, -1):
            tag = "extend" if sign > 0 else "retract"
            for kind in ("ramp", "step"):
                share = settings.ramp_start if kind == "ramp" else settings.step_start
                y = 0.5 * kin.stroke.copy()
                y[i] = kin.stroke[i] * (share if sign > 0 else 1.0 - share)
                q = kin.joint_from_piston(y)
                pose = {j: round(float(q[k]), 6) for k, j in enumerate(joints)}
                if kind == "ramp":
                    t0 = settings.rest
                    t1 = t0 + settings.ramp_to / settings.ramp_rate
                    u = sign * settings.ramp_to
                    schedule = [[0.0, 0.0], [t0, 0.0], [t1, u], [t1, 0.0], [t1 + 1.5, 0.0]]
                    start = {"command_margin": 0.3, "timeout": t1 - t0 + 3.0}
                else:
                    t0 = settings.step_rest
                    t1 = t0 + settings.step_time
                    u = sign * full
                    schedule = [[0.0, 0.0], [t0, 0.0], [t0, u], [t1, u], [t1, 0.0],
                                [t1 + 1.5, 0.0]]  # fmt: skip
                    start = {"command_margin": 0.3}
                monitor = {
                    "max_error": round(span + 0.5, 3),
                    "hard_command": round(0.9 * full, 3),
                    "stall_time": round(schedule[-1][0] + 5.0, 3),
                }
                probes.append(
                    Probe(f"{name}-{tag}-{kind}", name, kind, sign, pose, schedule, t0, start,
                          monitor)
                )  # fmt: skip
    return probes


def probe_daemon_config(
    base_config: Path,
    machine: str,
    probe: Probe,
    folder: Path,
    gains: Mapping[str, Any],
    tick_budget: float | None = None,
) -> Path:
    """``folder/<probe>.yaml``: the base config with the probe's task, controller and limits;
    the base's paths made absolute (as the daemon reads them: relative to its folder); no
    model (the probe needs none) and no commissioning file (this is what makes one)."""
    data = read_base_config(base_config)
    data["machine"] = machine_value(machine)
    data["model"] = None
    data["commissioning"] = None
    data.pop("telemetry", None)  # given on the command line
    if tick_budget is not None:
        data["tick_budget"] = tick_budget
    control = dict(data.get("control") or {})
    control["task"] = {
        "kind": "joint_spline",
        "waypoints": [{"t": 0.0, "q": probe.pose}, {"t": probe.duration + 0.5, "q": probe.pose}],
    }
    control["controller"] = {"kind": "probe", **gains, "schedule": {probe.joint: probe.schedule}}
    for section, patch in (("start", probe.start), ("monitor", probe.monitor)):
        control[section] = {**dict(control.get(section) or {}), **patch}
    data["control"] = control
    path = folder / f"{probe.name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _base_gains(base_config: Path) -> dict[str, Any]:
    """kp and kd of the base config's controller (the held joint's PD), if it gives them."""
    data = yaml.safe_load(base_config.read_text()) or {}
    controller = ((data.get("control") or {}).get("controller")) or {}
    return {k: controller[k] for k in ("kp", "kd") if k in controller}


# --- running the probes ---------------------------------------------------------------------


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class RunOptions:
    machine: str
    out: Path
    base_config: Path = SHIPPED
    cab: str | None = None
    listen: str = "127.0.0.1:47800"
    hil_machine: str | None = None  #: bench only: the HIL's description (default: machine)
    seed: int = 0
    arm_timeout: float = 60.0
    settings: ProbeSettings = field(default_factory=ProbeSettings)
    quiet: bool = False
    #: s, the daemons' tick budget (None: the base config's; on the tool's own lockstep bench
    #: the sampling period: the HIL waits that long for an answer, so a tick within it is in
    #: time in simulated time, whatever else loads the computer)
    tick_budget: float | None = None


async def run_probes(opts: RunOptions) -> dict[str, Any]:
    """Run every probe (module docstring); returns the manifest (also ``OUT/manifest.json``)."""
    from revnm_hil.harness import DaemonProcess, HilProcess  # noqa: PLC0415 (tools only)

    machine = load_machine(opts.machine)
    probes = plan_probes(machine, opts.settings)
    out = opts.out
    out.mkdir(parents=True, exist_ok=True)
    gains = _base_gains(opts.base_config)
    plan = {
        "machine": machine.name,
        "machine_digest": machine.digest,
        "settings": asdict(opts.settings),
        "probes": [asdict(p) for p in probes],
    }
    (out / "plan.json").write_text(json.dumps(plan, indent=2))
    manifest: dict[str, Any] = {"machine": machine.name, "complete": False, "probes": []}
    hil = None
    cab, listen, tick_budget = opts.cab, opts.listen, opts.tick_budget
    try:
        if cab is None:
            port = _free_udp_port()
            listen = f"127.0.0.1:{port}"
            hil = HilProcess(
                "--machine", opts.hil_machine or opts.machine, "--bind", "127.0.0.1:0",
                "--controller", listen, "--control", "off", "--pacing", "lockstep",
                "--lockstep-wait", str(machine.sampling_period), "--operator-enable",
                "--stats-interval", "0", "--seed", str(opts.seed),
            )  # fmt: skip
            await hil.start()
            cab = f"127.0.0.1:{hil.port}"
            if tick_budget is None:
                tick_budget = machine.sampling_period
        n, attempt = 0, 0
        while n < len(probes):
            probe = probes[n]
            config = probe_daemon_config(
                opts.base_config, opts.machine, probe, out, gains, tick_budget
            )
            telemetry = out / f"{probe.name}.csv"
            telemetry.unlink(missing_ok=True)  # the daemon appends to an existing file
            daemon = DaemonProcess(
                "--config", str(config), "--listen", listen, "--cab", cab,
                "--telemetry", str(telemetry), "--log-level", "info",
            )  # fmt: skip
            t0 = time.monotonic()
            entry: dict[str, Any] = {"name": probe.name, "state": None, "error": None}
            released = None
            try:
                await daemon.start()
                timeout = opts.arm_timeout + 3.0 * (probe.duration + 30.0)
                event = await wait_outcome(daemon, timeout, opts.arm_timeout)
                entry["state"] = event.get("state")
                if entry["state"] != "done":
                    entry["error"] = str(event.get("reason"))
            except OperatorReleasedError as exc:
                released = exc
                entry["error"] = str(exc)
            except Exception as exc:  # this probe's result, recorded
                entry["error"] = f"{type(exc).__name__}: {exc}"[:2000]
            finally:
                if daemon.proc is not None:
                    entry["exit_code"] = await daemon.stop(signal.SIGTERM)
                (out / f"{probe.name}.log").write_text(daemon.stderr_text())
            entry["wall_s"] = round(time.monotonic() - t0, 2)
            entry["machine_s"] = _machine_time(telemetry)
            entry["attempt"] = attempt
            if entry["error"] == "tick overrun" and attempt < MAX_OVERRUN_RETRIES:
                # the controller's computer was late, not the machine: the probe again
                attempt += 1
                manifest.setdefault("retried", []).append(entry)
                if not opts.quiet:
                    print(f"  {probe.name}: tick overrun, again ({attempt})", flush=True)
                continue
            n, attempt = n + 1, 0
            manifest["probes"].append(entry)
            (out / "manifest.json").write_text(json.dumps(manifest, indent=2))
            if not opts.quiet:
                state = entry["state"] or "stopped"
                print(f"[{n}/{len(probes)}] {probe.name}: {state}"
                      f"{'' if entry['error'] is None else ' (' + entry['error'] + ')'}",
                      flush=True)  # fmt: skip
            if released is not None:
                manifest["stopped"] = str(released)
                break
    finally:
        if hil is not None:
            await hil.stop(signal.SIGTERM)
    manifest["complete"] = len(manifest["probes"]) == len(probes) and all(
        p["state"] == "done" for p in manifest["probes"]
    )
    manifest["machine_s"] = round(sum(p["machine_s"] for p in manifest["probes"]), 2)
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return manifest


def _machine_time(telemetry: Path) -> float:
    try:
        t = read_csv(telemetry)["t"]
    except (OSError, KeyError, ValueError):
        return 0.0
    return round(float(t[-1] - t[0]), 2) if len(t) > 1 else 0.0


# --- the analysis ----------------------------------------------------------------------------


def read_csv(path: Path) -> dict[str, np.ndarray]:
    """A telemetry CSV as columns: numbers as float arrays (empty: NaN), text as str arrays."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if len(rows) < 2:
        raise ValueError(f"{path}: no telemetry rows")
    header, body = rows[0], rows[1:]
    out: dict[str, np.ndarray] = {}
    for k, name in enumerate(header):
        col = [r[k] if k < len(r) else "" for r in body]
        try:
            out[name] = np.array([float(v) if v != "" else math.nan for v in col])
        except ValueError:
            out[name] = np.array(col)
    return out


def centred_rate(t: np.ndarray, q: np.ndarray, half: int) -> np.ndarray:
    """rad/s: the least-squares slope of q over the 2 * half + 1 samples centred on each
    sample (NaN where the window does not fit)."""
    n = len(q)
    out = np.full(n, np.nan)
    for k in range(half, n - half):
        tt = t[k - half : k + half + 1]
        qq = q[k - half : k + half + 1]
        tc = tt - tt.mean()
        out[k] = float(np.dot(tc, qq - qq.mean()) / np.dot(tc, tc))
    return out


def first_motion(rate: np.ndarray, direction: float, from_index: int) -> int | None:
    """Index of the first sample from `from_index` on where the rate in `direction` exceeds
    RATE_THRESHOLD for HOLD_SAMPLES samples in a row."""
    moving = np.nan_to_num(direction * rate, nan=0.0) > RATE_THRESHOLD
    run = 0
    for k in range(from_index, len(rate)):
        run = run + 1 if moving[k] else 0
        if run >= HOLD_SAMPLES:
            return k - HOLD_SAMPLES + 1
    return None


class AnalysisError(ValueError):
    """The probes do not say what was asked (names the probe and the reason)."""


def _running(tel: dict[str, np.ndarray], joint: str) -> dict[str, np.ndarray]:
    keep = (tel["state"] == "running") & (tel[f"probe_time.{joint}"] >= 0.0)
    return {k: v[keep] for k, v in tel.items()}


def analyse_probe(probe: Mapping[str, Any], tel: dict[str, np.ndarray], joints, direction):
    """Details of one probe's telemetry (see the module docstring)."""
    j = probe["joint"]
    i = list(joints).index(j)
    sign = probe["sign"]
    d = sign * direction[i]  # sign of dq for this command direction
    r = _running(tel, j)
    name = probe["name"]
    if len(r["t"]) < 20:
        raise AnalysisError(f"{name}: no probe samples in its telemetry")
    t, q, u, pt = r["t"], r[f"q.{j}"], r[f"u_applied.{j}"], r[f"probe_time.{j}"]
    start = int(np.searchsorted(pt, probe["motion_from"]))
    out: dict[str, Any] = {"name": name, "joint": j, "kind": probe["kind"], "sign": sign}
    # rest before the motion (noise, quantum): the second half of it, after any settling
    rest = (pt >= 0.5 * probe["motion_from"]) & (pt < probe["motion_from"] - 0.1)
    if rest.sum() >= 10:
        qr, tr = q[rest], t[rest]
        trend = np.polyval(np.polyfit(tr - tr[0], qr, 1), tr - tr[0])
        out["noise"] = float(np.std(qr - trend, ddof=2))
        steps = np.diff(np.unique(qr))
        steps = steps[steps > 1e-9]  # float rounding of a difference of readings is no step
        out["quantum"] = float(steps.min()) if len(steps) else 0.0
    out["pressures"] = {
        key: [float(np.nanmin(r[f"{key}.{j}"])), float(np.nanmax(r[f"{key}.{j}"]))]
        for key in ("p_cap", "p_rod", "p_supply")
        if f"{key}.{j}" in r and np.any(np.isfinite(r[f"{key}.{j}"]))
    }
    if probe["kind"] == "ramp":
        rate = centred_rate(t, q, RAMP_WINDOW)
        k = first_motion(rate, d, start)
        if k is None:
            raise AnalysisError(
                f"{name}: {j} did not move up to u = {u[start:].max() if sign > 0 else u.min():.2f}"
                ": raise --ramp-to"
            )
        out.update(
            onset_t=float(pt[k]), dead_zone=float(u[k]),
            onset_q=[float(r[f"q.{jj}"][k]) for jj in joints],
            ramp_rate=float(abs(u[k] - u[max(k - 10, 0)]) / max(t[k] - t[max(k - 10, 0)], 1e-9)),
        )  # fmt: skip
        return out
    # the start: the first sample the angle has left its rest before the step by more than
    # the noise can explain (5 std, 2 quanta), for HOLD_SAMPLES samples in a row
    before = q[max(start - 10, 0) : start]
    level = float(np.mean(before)) if len(before) else float(q[start])
    bound = max(5.0 * out.get("noise", 0.0), 2.0 * out.get("quantum", 0.0), 1e-4)
    k = first_motion(np.where(d * (q - level) > bound, d, 0.0) * 2 * RATE_THRESHOLD, d, start)
    if k is None:
        raise AnalysisError(f"{name}: {j} did not move at full command")
    full = float(np.max(np.abs(u)))
    stopped = r[f"probe_stopped.{j}"] > 0.0
    smooth = centred_rate(t, q, RAMP_WINDOW)
    use = (
        (np.arange(len(t)) >= k)
        & (t >= t[k] + SETTLE)
        & (np.abs(u) >= 0.98 * full)
        & (sign * u > 0)
        & ~stopped
        & np.isfinite(smooth)
    )
    # only the first stretch at full command (the step), before the soft limit ended it
    idx = np.flatnonzero(use)
    if len(idx) < 10:
        raise AnalysisError(
            f"{name}: only {len(idx)} samples at full command after the start: "
            "the stroke is too short for the rate (lower --step-start)"
        )
    gaps = np.flatnonzero(np.diff(idx) > 1)
    idx = idx[: gaps[0] + 1] if len(gaps) else idx
    out.update(
        start_delay=float(pt[k] - probe["motion_from"]),
        rate_at_full=float(np.median(smooth[idx])),
        rate_samples=len(idx),
        rate_q=[float(q[idx[0]]), float(q[idx[-1]])],
        step_q=[float(r[f"q.{jj}"][start]) for jj in joints],
        full_command=full,
    )
    return out


def analyse(folder: Path, machine: MachineDescription) -> tuple[Commissioning, dict[str, Any]]:
    """The commissioning file's content and the details from the probes in `folder`."""
    plan_path = folder / "plan.json"
    if not plan_path.is_file():
        raise AnalysisError(f"{folder}: no plan.json (not a revnm-identify run folder)")
    plan = json.loads(plan_path.read_text())
    if plan["machine"] != machine.name:
        raise AnalysisError(
            f"{plan_path}: probes of machine {plan['machine']!r}, not {machine.name!r}"
        )
    joints = machine.joint_names
    direction = joint_directions(Kinematics.from_machine(machine))
    details = []
    for probe in plan["probes"]:
        path = folder / f"{probe['name']}.csv"
        if not path.is_file():
            raise AnalysisError(f"{path}: missing (the run stopped before this probe)")
        details.append(analyse_probe(probe, read_csv(path), joints, direction))
    result: dict[str, JointCommissioning] = {}
    seen_supply: list[float] = []
    for j in joints:
        mine = [d for d in details if d["joint"] == j]
        if not mine:
            raise AnalysisError(f"{folder}: no probes of {j}")

        def one(kind: str, sign: int, key: str, j=j, mine=mine) -> float:
            for d in mine:
                if d["kind"] == kind and d["sign"] == sign:
                    return d[key]
            raise AnalysisError(f"{folder}: no {kind} probe of {j} with sign {sign}")

        noise = [d["noise"] for d in mine if "noise" in d]
        quanta = [d["quantum"] for d in mine if "quantum" in d]
        quantum = float(min(quanta)) if quanta else 0.0
        noise_std = float(np.median(noise)) if noise else 0.0
        if noise_std > 0.0 and quantum < 1e-3 * noise_std:
            quantum = 0.0  # distinct readings closer than any noise: not quantised
        p_lo = min(v[0] for d in mine for k, v in d["pressures"].items() if k != "p_supply")
        p_hi = max(v[1] for d in mine for k, v in d["pressures"].items() if k != "p_supply")
        seen_supply += [x for d in mine for x in d["pressures"].get("p_supply", [])]
        result[j] = JointCommissioning(
            dead_zone=(min(one("ramp", -1, "dead_zone"), 0.0),
                       max(one("ramp", 1, "dead_zone"), 0.0)),
            rate_at_full=(one("step", -1, "rate_at_full"), one("step", 1, "rate_at_full")),
            start_delay=(max(one("step", -1, "start_delay"), 0.0),
                         max(one("step", 1, "start_delay"), 0.0)),
            angle_noise=noise_std,
            angle_quantum=quantum,
            pressure_range=(float(p_lo), float(p_hi)),
        )  # fmt: skip
    created = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    supply = (min(seen_supply), max(seen_supply)) if seen_supply else None
    com = Commissioning(machine.name, machine.digest, created, result, supply)
    return com, {"machine": machine.name, "probes": details}


# --- the emulator's truth (bench benchmark only: reads the plant section) --------------------


def emulator_breakaway(
    machine: MachineDescription,
    joint: str,
    sign: int,
    q0: Sequence[float],
    ramp_rate: float = TRUTH_RAMP_RATE,
    ramp_to: float = 1.0,
) -> float:
    """The emulator's dead zone (module docstring): the command at which `joint` first moves
    faster than RATE_THRESHOLD in the commanded direction on a ramp at `ramp_rate` (1/s) from
    rest at `q0` (rad), noise-free, the other valves closed. Reads ``machine.plant``."""
    from revnm_hil.plant import PlantParams, advance, initial_state  # noqa: PLC0415

    params = PlantParams.from_machine(machine)
    kin = Kinematics.from_machine(machine)
    i = machine.joint_names.index(joint)
    d = sign * joint_directions(kin)[i]
    state = initial_state(params, np.asarray(q0, float))
    period = machine.sampling_period
    u = np.zeros(len(machine.joints))
    run = 0
    for k in range(int(ramp_to / (ramp_rate * period)) + 1):
        u[i] = sign * min(k * ramp_rate * period, ramp_to)
        state = advance(params, state, u)
        run = run + 1 if d * state.qd[0, i] > RATE_THRESHOLD else 0
        if run >= HOLD_SAMPLES:
            return float(sign * max((k - HOLD_SAMPLES + 1) * ramp_rate * period, 0.0))
    return math.nan


def emulator_rate_at_full(
    machine: MachineDescription,
    joint: str,
    sign: int,
    q0: Sequence[float],
    q_interval: Sequence[float],
    duration: float = 20.0,
) -> float:
    """The emulator's rate at full command (rad/s, signed): the median true rate over the
    joint-angle interval `q_interval` of a full-command step (at the limiter's slew rate)
    from rest at `q0`, the other valves closed. Reads ``machine.plant``."""
    from revnm_hil.plant import PlantParams, advance, initial_state  # noqa: PLC0415

    params = PlantParams.from_machine(machine)
    i = machine.joint_names.index(joint)
    state = initial_state(params, np.asarray(q0, float))
    period = machine.sampling_period
    full, slew = machine.command.max_abs, machine.command.max_rate
    lo, hi = sorted(q_interval)
    u = np.zeros(len(machine.joints))
    rates = []
    for k in range(int(duration / period)):
        u[i] = sign * min(full, (k + 1) * slew * period)
        state = advance(params, state, u)
        qi = state.q[0, i]
        if lo <= qi <= hi:
            rates.append(state.qd[0, i])
        elif rates:
            break
    return float(np.median(rates)) if rates else math.nan


def emulator_expected(machine: MachineDescription, analysis: Mapping[str, Any]) -> dict:
    """Per probe, what the emulator's plant predicts for the value the analysis identified,
    at the same pose (and, for rates, the same joint-angle interval), and the eq 10 part of
    the dead zone (D + D_w / 2 in the commanded direction) for the explanation."""
    plant = machine.require_plant()
    out: dict[str, Any] = {}
    for d in analysis["probes"]:
        j, sign = d["joint"], d["sign"]
        i = machine.joint_names.index(j)
        valve = plant.valves[i]
        if d["kind"] == "ramp":
            edge = valve.dead_zone[1] if sign > 0 else valve.dead_zone[0]
            out[d["name"]] = {
                "identified": d["dead_zone"],
                "expected": emulator_breakaway(machine, j, sign, d["onset_q"]),
                "eq10_part": edge + sign * 0.5 * valve.hysteresis,
            }
        else:
            out[d["name"]] = {
                "identified": d["rate_at_full"],
                "expected": emulator_rate_at_full(machine, j, sign, d["step_q"], d["rate_q"]),
                "start_delay": d["start_delay"],
            }
    return out


def compare(folder: Path, hil_machine: MachineDescription) -> dict[str, Any]:
    """The benchmark's comparison: dead zones within 0.02 of command, rates within 10 %."""
    analysis = json.loads((folder / "analysis.json").read_text())
    expected = emulator_expected(hil_machine, analysis)
    worst_dz, worst_rate = 0.0, 0.0
    for name, e in expected.items():
        if name.endswith("ramp"):
            e["error"] = e["identified"] - e["expected"]
            worst_dz = max(worst_dz, abs(e["error"]))
        else:
            e["error"] = e["identified"] / e["expected"] - 1.0
            worst_rate = max(worst_rate, abs(e["error"]))
    return {
        "machine": hil_machine.name,
        "probes": expected,
        "worst_dead_zone_error": worst_dz,
        "worst_rate_error": worst_rate,
        "goal_dead_zone": worst_dz <= 0.02,
        "goal_rate": worst_rate <= 0.10,
    }


# --- command line ----------------------------------------------------------------------------


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="revnm-identify", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="probe the machine through revnm-daemon")
    r.add_argument("--cab", help="HOST:PORT of the cab (default: start a bench revnm-hil)")
    r.add_argument("--listen", default="127.0.0.1:47800", help="HOST:PORT the daemon binds")
    r.add_argument("--machine", required=True, help="machine description (name or YAML)")
    r.add_argument("--hil-machine", help="bench only: the HIL's description (default --machine)")
    r.add_argument("--base-config", type=Path, default=SHIPPED, help="the user's daemon config")
    r.add_argument("--out", type=Path, required=True, help="folder for the probes' telemetry")
    r.add_argument("--seed", type=int, default=0, help="bench HIL seed")
    r.add_argument("--joints", help="comma-separated joints to probe (default: all)")
    d = ProbeSettings()
    r.add_argument("--ramp-rate", type=float, default=d.ramp_rate, help="1/s of a ramp")
    r.add_argument("--ramp-to", type=float, default=d.ramp_to, help="command a ramp ends at")
    r.add_argument("--rest", type=float, default=d.rest, help="s at rest before a ramp")
    r.add_argument("--step-time", type=float, default=d.step_time, help="s a step lasts at most")
    r.add_argument("--step-start", type=float, default=d.step_start,
                   help="share of the stroke a step starts from")  # fmt: skip
    r.add_argument(
        "--tick-budget",
        type=float,
        help="s, the probe daemons' tick budget (default: the base config's; "
        "without --cab the sampling period: the lockstep HIL waits that long)",
    )
    r.add_argument("--arm-timeout", type=float, default=60.0,
                   help="wall s for the operator to give enable")  # fmt: skip
    r.add_argument("--quiet", action="store_true")
    a = sub.add_parser("analyse", help="the commissioning file from the probes' telemetry")
    a.add_argument("folder", type=Path)
    a.add_argument("--machine", required=True)
    a.add_argument("--out", type=Path, required=True, help="commissioning YAML to write")
    c = sub.add_parser("compare", help="bench: the analysis against the emulator's plant")
    c.add_argument("folder", type=Path)
    c.add_argument("--hil-machine", required=True, help="the description with its plant")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "run":
            settings = ProbeSettings(
                ramp_rate=args.ramp_rate, ramp_to=args.ramp_to, rest=args.rest,
                step_time=args.step_time, step_start=args.step_start,
                joints=tuple(args.joints.split(",")) if args.joints else None,
            )  # fmt: skip
            if not args.base_config.is_file():
                raise ConfigError(str(args.base_config), "", "no such file (--base-config)")
            opts = RunOptions(
                machine=args.machine, out=args.out, base_config=args.base_config,
                cab=args.cab, listen=args.listen, hil_machine=args.hil_machine,
                seed=args.seed, arm_timeout=args.arm_timeout, settings=settings,
                quiet=args.quiet, tick_budget=args.tick_budget,
            )  # fmt: skip
            load_machine(args.machine)  # a bad description: exit 2 before anything starts
            manifest = asyncio.run(run_probes(opts))
            print(json.dumps({k: v for k, v in manifest.items() if k != "probes"}))
            if "stopped" in manifest:
                return 0  # operator release: a clean stop with what was saved
            return 0 if manifest["complete"] else 1
        machine = load_machine(args.machine if args.command == "analyse" else args.hil_machine)
        if args.command == "analyse":
            com, details = analyse(args.folder, machine)
            save_commissioning(com, args.out)
            (args.folder / "analysis.json").write_text(json.dumps(details, indent=2))
            print(com.to_yaml())
            return 0
        print(json.dumps(compare(args.folder, machine), indent=2))
        return 0
    except (ConfigError, ValueError) as exc:
        print(f"revnm-identify: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
