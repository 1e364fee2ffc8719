"""Reliability campaign, item ``faults``: sensor, valve, pump, e-stop and operator faults
during motion, each ending in its documented safe state (issue 7).

One `ClosedLoopSession` per case (lockstep, the tuned hybrid controller of
``daemon/revnm_daemon/configs/tuned/hybrid.yaml`` on the simulation circle, enough laps to be
driving throughout). The fault begins at ``FAULT_AT`` s of simulated time, while the machine
follows the circle: a HIL scenario window (``faults-<case>.yaml`` in the output folder) or,
for the operator's own inputs, the HIL's control socket. Measured from the HIL record
(neutral: ``u_boom == u_arm == 0``, the valve commands the cab applied) and the daemon's
JSON log:

=====================  ===================  ===========================================  ========
case                   fault                documented safe state                        recovers
=====================  ===================  ===========================================  ========
sensor_nan             boom angle NaN, 1 s  the cab raises status bit 4 (sensor fault);  yes
                                            the daemon answers hold at once:
                                            ``cab_fault``
sensor_out_of_range    arm angle beyond     as sensor_nan                                yes
                       range, 1 s
sensor_dropout         no states at all,    the cab's watchdog (250 ms) neutralises the  yes
                       1 s                  valves; the daemon's link is lost, it holds
sensor_stuck_boom      boom angle frozen    the motion monitor (revnm.control.           no
                                            motion_monitor) sees the reference run
                                            away: ``fault`` (latched), hold
sensor_stuck_arm       arm angle frozen     as sensor_stuck_boom                         no
valve_stuck            boom spool frozen    as sensor_stuck_boom; the hold cannot move   no
                       where it stands      the stuck spool: what the joint still does
                                            is reported
pump_failure           no pump flow         as sensor_stuck_boom                         no
estop                  e-stop pressed       ``estop``: neutral in the same period        no
operator_release       enable released,     ``armed_holding``: neutral in the same       yes
                       1 s later held again period; drive again only after 20 states
=====================  ===================  ===========================================  ========

Goals per case: the machine was driving just before the fault; the daemon's first state
after RUNNING is the safe state, for the documented reason (its supervisor ``input``); the
valves are neutral within the case's latency goal (one period where the cab or the operator
flags the fault, the cab watchdog's 300 ms for a dropout, the monitor's detection time plus
a period otherwise; ``DETECTION_S``) and stay neutral while the fault lasts (to the end of
the run where it is latched); a recovering case drives again, not earlier than 20 periods
after the fault ended; every process exits 0. Reported beside: the latency, the detection
time, the largest deviation of each joint's true angle from the daemon's reference between
the fault and neutral (rad), and how far each joint still moved while the valves were
commanded neutral (rad: a stuck spool keeps flowing; gravity sag otherwise).

Usage: ``tools/reliability.py --only faults`` (quick: ``QUICK_CASES``).
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from revnm_tools import evaluation
from revnm_tools.campaign import (
    ARMING_STATES,
    GOAL_NEUTRAL_S,
    PERIOD,
    Check,
    check,
    clean_exit,
    first_period_after,
    long_task,
    neutral_periods,
    wait_sim_time,
)
from revnm_tools.closed_loop import ClosedLoopSession, read_telemetry

FAULT_AT = 14.0
"""s of simulated time: after arming, the approach and the swashplate start, mid-circle."""
RECOVER_AFTER = 1.0
"""s: a recovering fault's window (and the operator's release) lasts this long."""
RUN_AFTER = 6.0
"""s of simulated time the run goes on after the fault began (recovering ones: re-armed)."""
DETECTION_S = 5.0
"""s: the motion monitor's goal for a fault it must find (its stall time is 3 s; the
tracking error usually finds it well before)."""
JOINTS = ("boom", "arm")


@dataclass(frozen=True)
class FaultCase:
    """One case: the HIL scenario's faults (``start`` is added), or a control-socket action;
    the daemon's safe state and the supervisor inputs that may lead there; the latency goal
    (s, None: DETECTION_S + a period); whether the run recovers when the fault ends."""

    faults: list[dict[str, Any]] = field(default_factory=list)
    action: str | None = None  # "estop" | "operator_release"
    safe_state: str = "fault"
    inputs: tuple[str, ...] = ("motion_fault", "start_timeout")
    latency_goal: float | None = None
    recovers: bool = False


CAB_SENSOR_FAULT = ("disarmed:sensor_fault", "state:cab_sensor_fault")
"""The link disarms on status bit 4 before the state reaches the supervisor: either input."""
LINK_SILENT = ("link_lost", "disarmed:link_lost", "disarmed:cab_watchdog")
"""A dropout trips the daemon's watchdog (wall clock) or, first in lockstep, where simulated
time runs faster, the cab's (simulated time): the cab's states then carry bit 8."""
_WINDOW = {"start": FAULT_AT, "end": FAULT_AT + RECOVER_AFTER}
_LATCHED = {"start": FAULT_AT}
CASES: dict[str, FaultCase] = {
    "sensor_nan": FaultCase(
        [{"target": "sensor.q.boom", "type": "nan", **_WINDOW}],
        safe_state="cab_fault", inputs=CAB_SENSOR_FAULT, latency_goal=PERIOD, recovers=True,
    ),
    "sensor_out_of_range": FaultCase(
        [{"target": "sensor.q.arm", "type": "out_of_range", **_WINDOW}],
        safe_state="cab_fault", inputs=CAB_SENSOR_FAULT, latency_goal=PERIOD, recovers=True,
    ),
    "sensor_dropout": FaultCase(
        [{"target": "sensors", "type": "off", **_WINDOW}],
        safe_state="armed_holding", inputs=LINK_SILENT, latency_goal=GOAL_NEUTRAL_S,
        recovers=True,
    ),
    "sensor_stuck_boom": FaultCase([{"target": "sensor.q.boom", "type": "stuck", **_LATCHED}]),
    "sensor_stuck_arm": FaultCase([{"target": "sensor.q.arm", "type": "stuck", **_LATCHED}]),
    "valve_stuck": FaultCase([{"target": "valve.boom", "type": "stuck", **_LATCHED}]),
    "pump_failure": FaultCase([{"target": "pump", "type": "off", **_LATCHED}]),
    "estop": FaultCase(
        action="estop", safe_state="estop", inputs=("state:estop", "disarmed:emergency_stop"),
        latency_goal=0.0,
    ),
    "operator_release": FaultCase(
        action="operator_release", safe_state="armed_holding",
        inputs=("state:enable_off", "disarmed:enable_released"), latency_goal=0.0,
        recovers=True,
    ),
}  # fmt: skip
QUICK_CASES = ("sensor_nan", "sensor_stuck_arm", "pump_failure", "operator_release")


async def _run_case(
    name: str, case: FaultCase, out: Path, seed: int, controller: str = "hybrid"
) -> dict[str, Any]:
    """One session with the case's fault and the tuned `controller`; the record, the
    daemon's transitions, exit codes."""
    folder = out / name
    folder.mkdir(parents=True, exist_ok=True)
    hil_args = ["--seed", str(seed)]
    if case.faults:
        scenario = folder / f"faults-{name}.yaml"
        scenario.write_text(yaml.safe_dump({"faults": case.faults}, sort_keys=False))
        hil_args += ["--scenario", str(scenario)]
    spec = evaluation.load_controller(controller)
    session = ClosedLoopSession(
        folder, hil_args=tuple(hil_args), task=long_task(20), controller=dict(spec.controller)
    )
    evaluation.patch_daemon_config(session.config, spec.daemon)
    async with session:
        daemon = session.daemons[0]
        await session.wait_for_state(daemon, "running")
        await wait_sim_time(session, FAULT_AT, timeout=120.0)
        if case.action == "estop":
            await session.hil.control({"cmd": "set", "estop": True})
        elif case.action == "operator_release":
            await session.hil.control({"cmd": "set", "operator_enable": False})
            t_release = float(session.rows()["sim_time"][-1])
            await wait_sim_time(session, t_release + RECOVER_AFTER, timeout=60.0)
            await session.hil.control({"cmd": "set", "operator_enable": True})
        await wait_sim_time(session, FAULT_AT + RUN_AFTER, timeout=120.0)
        await asyncio.sleep(0.5)  # the last periods flushed to the record
    (folder / "daemon-0.log").write_text(daemon.stderr_text())
    (folder / "hil.log").write_text(session.hil.stderr_text())
    return {
        "rows": session.rows(),
        "transitions": daemon.events("supervisor"),
        "telemetry": read_telemetry(session.telemetry()),
        "exit_codes": list(session.exit_codes),
    }


def _fault_span(name: str, case: FaultCase, rows: np.ndarray) -> tuple[int, int]:
    """(first, last + 1) period of the fault as the record shows it."""
    end = len(rows)
    if case.action == "estop":
        return int(np.argmax(rows["estop"] == 1)), end
    if case.action == "operator_release":
        released = np.flatnonzero(rows["operator_enable"] == 0)
        released = released[released > int(np.argmax(rows["operator_enable"] == 1))]
        return int(released[0]), int(released[-1]) + 1
    first = first_period_after(rows, FAULT_AT)
    if case.recovers:
        return first, first_period_after(rows, FAULT_AT + RECOVER_AFTER)
    return first, end


def _deviation_from_reference(rows: np.ndarray, tel: np.ndarray, k0: int, k1: int) -> np.ndarray:
    """Per joint, the largest |true angle - the daemon's reference| over periods k0..k1-1
    (rad): how far the fault took the machine from where it was meant to be. The record and
    the telemetry meet on the sample time."""
    t = np.round(rows["sim_time"][k0:k1], 6)
    tel_t = np.round(tel["t"], 6)
    idx = np.searchsorted(tel_t, t).clip(0, len(tel_t) - 1)
    found = tel_t[idx] == t
    out = np.zeros(len(JOINTS))
    for i, j in enumerate(JOINTS):
        gap = np.abs(rows[f"true_q_{j}"][k0:k1][found] - tel[f"q_ref{j}"][idx[found]])
        out[i] = float(np.nanmax(gap, initial=0.0))
    return out


def _after_running(transitions: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The first transition that left RUNNING (after it had been entered)."""
    seen = False
    for tr in transitions:
        if tr.get("state") == "running":
            seen = True
        elif seen and tr.get("previous") == "running":
            return tr
    return None


def analyse(name: str, case: FaultCase, run: dict[str, Any]) -> dict[str, Any]:
    """The case's measured values and checks (see the module docstring)."""
    rows, transitions = run["rows"], run["transitions"]
    neutral = neutral_periods(rows)
    k0, k1 = _fault_span(name, case, rows)
    k_neutral = k0 + int(np.argmax(neutral[k0:])) if neutral[k0:].any() else len(rows)
    latency = float(rows["sim_time"][min(k_neutral, len(rows) - 1)] - rows["sim_time"][k0])
    left = _after_running(transitions) or {}
    true_q = np.stack([rows[f"true_q_{j}"] for j in JOINTS], axis=1)
    k_n = min(k_neutral, len(rows) - 1)
    deviation = _deviation_from_reference(rows, run["telemetry"], k0, k_n + 1)
    moved_while_neutral = np.max(np.abs(true_q[k_n:k1] - true_q[k_n]), axis=0, initial=0.0)
    goal = case.latency_goal if case.latency_goal is not None else DETECTION_S + PERIOD
    checks: list[Check] = [
        check("driving just before the fault", "not neutral", bool(~neutral[k0 - 1]),
              not neutral[k0 - 1]),
        check("the daemon's safe state, for the documented reason",
              f"{case.safe_state} by {' / '.join(case.inputs)}",
              f"{left.get('state')} by {left.get('input')}: {left.get('reason')}",
              left.get("state") == case.safe_state and left.get("input") in case.inputs),
        check("valves neutral in time", f"<= {goal:.2f} s", round(latency, 3),
              latency <= goal + 1e-9),
        check("neutral while the fault lasts", "every period",
              f"{int(neutral[k_neutral:k1].sum())}/{max(k1 - k_neutral, 0)}",
              k_neutral < k1 and bool(np.all(neutral[k_neutral:k1]))),
    ]  # fmt: skip
    result: dict[str, Any] = {
        "fault": case.faults or case.action,
        "safe_state": left.get("state"),
        "input": left.get("input"),
        "detail": left.get("detail"),
        "latency_s": round(latency, 3),
        "deviation_before_neutral_rad": dict(zip(JOINTS, deviation.round(4).tolist(), strict=True)),
        "moved_while_neutral_rad": dict(
            zip(JOINTS, moved_while_neutral.round(4).tolist(), strict=True)
        ),
    }
    if case.recovers:
        k_drive = k1 + int(np.argmax(~neutral[k1:])) if (~neutral[k1:]).any() else None
        result["drive_again_after_periods"] = None if k_drive is None else k_drive - k1
        checks.append(
            check("drives again after the fault, re-armed", f">= {ARMING_STATES} periods",
                  result["drive_again_after_periods"],
                  k_drive is not None and k_drive - k1 >= ARMING_STATES)
        )  # fmt: skip
    checks.append(clean_exit(run["exit_codes"]))
    result["checks"] = checks
    return result


async def machine_faults(
    out: Path, size: int = len(CASES), seed: int = 0, controller: str = "hybrid"
) -> dict[str, Any]:
    """Run the first `size` cases, :data:`QUICK_CASES` first, then the rest of :data:`CASES`,
    with the tuned `controller` (:func:`revnm_tools.evaluation.load_controller`)."""
    names = [*QUICK_CASES, *(n for n in CASES if n not in QUICK_CASES)][:size]
    cases: dict[str, Any] = {}
    for name in names:
        run = await _run_case(name, CASES[name], out, seed, controller)
        cases[name] = analyse(name, CASES[name], run)
    checks = [
        {**c, "name": f"{name}: {c['name']}"} for name, r in cases.items() for c in r["checks"]
    ]
    return {"cases": {n: {k: v for k, v in r.items() if k != "checks"} for n, r in cases.items()},
            "checks": checks}  # fmt: skip


def markdown_cases(cases: dict[str, Any]) -> list[str]:
    """The report's per-case table (empty when the item did not run)."""
    if not cases:
        return []
    lines = [
        "",
        "| fault case | safe state | by (detail) | neutral after, s | worst deviation from "
        "the reference before, rad | moved while neutral, rad |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for name, c in cases.items():
        by = f"{c['input']} ({c['detail']})" if c.get("detail") else str(c["input"])
        by = by.replace("|", "\\|")  # "|u|" in a detail would end the cell
        dev = ", ".join(f"{j} {v:.3f}" for j, v in c["deviation_before_neutral_rad"].items())
        moved = ", ".join(f"{j} {v:.3f}" for j, v in c["moved_while_neutral_rad"].items())
        lines.append(
            f"| {name} | {c['safe_state']} | {by} | {c['latency_s']:.2f} | {dev} | {moved} |"
        )
    return lines
