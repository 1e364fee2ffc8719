"""Reliability campaign (issue 7), item ``model_faults``: models that output NaN, and corrupt
or mismatched ONNX files at start and at deploy, through real ``revnm-daemon`` (and
``revnm-hil``) processes on loopback and real ONNX files derived from the shipped model
(``daemon/revnm_daemon/models/excavator-39t.onnx``). Every closed loop runs the tuned hybrid
controller (``daemon/revnm_daemon/configs/tuned/hybrid.yaml``; 1.'s PD reference aside) in
lockstep with the item's HIL seed, on the simulation circle (1.: `revnm_tools.evaluation.run_one`
and its eq 33 RMSE; 3.: :data:`DEPLOY_LAPS` laps of it), and every process it started and
stopped must exit 0 (the refused daemons of 2. exit 2, checked there).

The NaN files are built with ``onnx`` (valid for ``onnx.checker`` with ``full_check`` and
onnxruntime, the shipped metadata unchanged): ``nan-always`` adds NaN to ``boom.T`` for every
input; ``nan-boom-low`` replaces ``boom.T`` by NaN where the boom angle of h (``boom.x1[k]``)
is below :data:`NAN_BOOM_BELOW` rad. The daemon's loader refuses a model whose outputs are
not finite at the middle of its trained range (0.14 rad for ``boom.x1[k]``): ``nan-always``
is refused, ``nan-boom-low`` passes (finite there) and fails only on part of the circle, where
the hybrid controller rejects the model's output and PD alone answers.

1. Partial NaN model in the loop: ``nan-boom-low``; references, same seed: the hybrid on the
   shipped model, and PD alone (``pd_compensated`` with the hybrid's kp, kd and scale: the
   hybrid's PD part). Goals: the daemon started ("model loaded" names the file) and the run
   reached ``done``; the ``stopped`` counter ``model_fault_ticks`` > 0 and equal to the
   telemetry rows flagged ``model_fault``; faulted RUNNING rows within :data:`FAULT_SHARE`;
   inversion term 0 on every faulted row and non-zero on every other RUNNING row but
   :data:`HISTORY_TICKS` (the feature history filling); per run of faulted rows one
   controller warning "model fault, PD alone: model output not finite" and one ``supervisor``
   warning "model output rejected: PD takes over" (RUNNING -> RUNNING); every valve command
   of the HIL record finite and no ``command_refused``; path and trajectory RMSE within
   :data:`PD_QUALITY` times PD alone's.
2. Files refused at start (:data:`START_FILES`): corrupt ``truncated`` (the first half of the
   shipped file), ``random`` (as many seeded random bytes), ``empty``; mismatched (valid ONNX,
   one metadata value changed) ``digest`` (another machine-description digest), ``joints``
   (swapped), ``form`` (a training form the hybrid controller cannot use: the loader passes
   it, the controller refuses it); ``nan-always`` (the loader's finite check). Each starts
   ``revnm-daemon`` (hybrid, ``model: <file>``) listening where a running HIL sends its
   states. Goals: exit 2 without "ready"; stderr names the file and the reason; the HIL
   received no command while it sent states.
3. Deploys, one session of :data:`DEPLOY_LAPS` laps with ``model:`` a copy of the shipped file
   and ``model_refresh:`` :data:`REFRESH_S` s. Once the task runs, in this order
   (:data:`DEPLOY_FILES`), each file is deployed with `revnm_tools.export.deploy_bytes` (the
   exporter's own temp + fsync + ``os.replace``) and the daemon's log line about it awaited:
   ``truncated`` (corrupt), ``digest`` (mismatched), ``form`` (the controller refuses it),
   ``nan-always`` (refused), ``nan-boom-low`` (accepted: kept for :data:`PARTIAL_SIM_S` s of
   simulated time, a lap, so both faulted and model ticks occur), ``good`` (the shipped model
   with a new ``created``). Measured: wall time from the replace to the log line, and on the
   telemetry (rows by ``t_recv``, this host's monotonic clock) the RUNNING rows on the old
   model (first bad deploy to the ``nan-boom-low`` swap), on the partial NaN model, on the
   good one. Goals: each deploy answered within :data:`GOAL_REACT_S` s by "model rejected,
   previous kept" (loader; ``path`` the deployed file, ``reason`` that of
   :data:`START_FILES`), "model does not fit the controller, previous kept" (``form``;
   ``path`` the deployed file, ``error`` the training form) or "model deployed" (the last
   naming the good file's ``created``); each deploy mid-motion (the row at the replace
   drives, u != 0); old model: no faulted row and inversion term non-zero on all rows but
   :data:`HISTORY_TICKS`; partial NaN model: some rows faulted and some not, inversion 0 on
   every faulted row and non-zero on every other but :data:`HISTORY_TICKS` (the history
   rebuilt at the swap), one ``supervisor`` "PD takes over" warning and one controller "PD
   alone" warning per run of faulted rows; good model: no faulted row, inversion non-zero on
   all but :data:`HISTORY_TICKS`; the run went RUNNING -> ``done`` with no other state change
   in between; counters ``model_rejected`` 4, ``model_deployed`` 2, ``model_fault_ticks`` =
   the faulted rows, all of them from the partial NaN swap to the good swap.

``findings`` lists what the item noticed but does not hold (empty when nothing is new).
"""

from __future__ import annotations

import asyncio
import contextlib
import datetime as dt
import hashlib
import json
import random
import time
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import yaml
from onnx import helper, numpy_helper

from revnm.machine import load_machine
from revnm_daemon.config import SHIPPED_MODELS
from revnm_hil.harness import DaemonProcess, log_events
from revnm_tools.campaign import Check, check, clean_exit, wait_sim_time
from revnm_tools.closed_loop import ClosedLoopSession, read_telemetry
from revnm_tools.evaluation import (
    PATHS,
    ControllerSpec,
    _wait_terminal,
    build_task,
    load_controller,
    run_one,
)

MACHINE = load_machine()
SHIPPED_MODEL = SHIPPED_MODELS / f"{MACHINE.name}.onnx"
CIRCLE = PATHS["simulation_circle"]
NAN_BOOM_BELOW = 0.09
"""rad: ``nan-boom-low`` outputs NaN below this boom angle. The circle spans -0.04..0.25 rad
and starts at rest at 0.10 rad (kept clear of, so the start does not flicker in and out of
faults); the loader's finite check looks at 0.14 rad (the middle of the trained range)."""
FAULT_SHARE = (0.25, 0.75)
"""Share of ``nan-boom-low``'s RUNNING rows faulted (measured 0.39, seeds 0-2)."""
HISTORY_TICKS = 20
"""RUNNING rows at most before the hybrid's feature history is full (no model, no fault)."""
PD_QUALITY = 1.3
"""``nan-boom-low``'s path and trajectory RMSE within this factor of PD alone's: it switches
between PD and the model once a lap each way, which costs path accuracy (measured path
1.08-1.12, trajectory 0.77 x PD alone, seeds 0-2)."""
REFRESH_S = 0.1
"""s between the deploy session daemon's checks of its model file."""
GOAL_REACT_S = 2.0
"""s of wall time from a deploy to the daemon's log line about it."""
DEPLOY_LAPS = 10
"""Laps of the deploy session: motion left after its six deploys and the partial NaN model's
lap on a loaded machine."""
PARTIAL_SIM_S = (
    build_task(dict(CIRCLE, laps=2)).duration - build_task(dict(CIRCLE, laps=1)).duration
)
"""s of simulated time on ``nan-boom-low`` in the deploy session: one lap, so the boom passes
below :data:`NAN_BOOM_BELOW` and above it wherever the swap happened."""
NAN_FILES = {"nan-always": None, "nan-boom-low": NAN_BOOM_BELOW}
PARTIAL = "nan-boom-low"
START_FILES = {  # file kind -> what the refusal must say
    "truncated": "not a valid ONNX model",
    "random": "not a valid ONNX model",
    "empty": "not a valid ONNX model",
    "digest": "description digest",
    "joints": "model joints",
    "nan-always": "not finite",
    "form": "training form",
}
REJECTED, UNFIT, DEPLOYED = (
    "model rejected, previous kept",
    "model does not fit the controller, previous kept",
    "model deployed",
)
DEPLOY_FILES = {  # file kind -> the daemon's log event it must cause, in deploy order
    "truncated": REJECTED,
    "digest": REJECTED,
    "form": UNFIT,
    "nan-always": REJECTED,
    PARTIAL: DEPLOYED,
    "good": DEPLOYED,
}
PD_TAKES_OVER = "model output rejected: PD takes over"
PD_ALONE = "model fault, PD alone: model output not finite"


def _export() -> Any:
    # the exporter imports torch (seconds): only this item's deploys and metadata pay for it
    from revnm_tools import export  # noqa: PLC0415

    return export


def _shipped_metadata() -> dict[str, Any]:
    proto = onnx.load(SHIPPED_MODEL)
    return {p.key: json.loads(p.value) for p in proto.metadata_props}


def nan_model_bytes(boom_below: float | None = NAN_BOOM_BELOW) -> bytes:
    """The shipped model with ``boom.T`` NaN for every input (``boom_below`` None) or where
    the boom angle of ``boom.h`` is below ``boom_below`` rad; metadata unchanged."""
    proto = onnx.load(SHIPPED_MODEL)
    graph = proto.graph
    split = next(n for n in graph.node if "boom.T" in n.output)
    split.output[list(split.output).index("boom.T")] = "faults/boom_T"
    graph.initializer.append(numpy_helper.from_array(np.array(np.nan, np.float32), "faults/nan"))
    if boom_below is None:
        graph.node.append(helper.make_node("Add", ["faults/boom_T", "faults/nan"], ["boom.T"]))
    else:
        column = _shipped_metadata()["revnm.inputs"]["boom"].index("boom.x1[k]")
        for name, value, dtype in (
            ("faults/start", [column], np.int64),
            ("faults/end", [column + 1], np.int64),
            ("faults/axis", [1], np.int64),
            ("faults/below", boom_below, np.float32),
        ):
            graph.initializer.append(numpy_helper.from_array(np.array(value, dtype), name))
        graph.node.extend(
            [
                helper.make_node(
                    "Slice",
                    ["boom.h", "faults/start", "faults/end", "faults/axis"],
                    ["faults/boom_q"],
                ),
                helper.make_node("Less", ["faults/boom_q", "faults/below"], ["faults/low"]),
                helper.make_node(
                    "Where", ["faults/low", "faults/nan", "faults/boom_T"], ["boom.T"]
                ),
            ]
        )
    onnx.checker.check_model(proto, full_check=True)
    return proto.SerializeToString()


def mismatched_model_bytes(kind: str) -> bytes:
    """The shipped model with one metadata value that does not fit this machine or the
    hybrid controller: ``digest``, ``joints``, ``form`` (module docstring); ``good``: only a
    new ``created`` (now), so a deploy of it is told apart in the log."""
    proto = onnx.load(SHIPPED_MODEL)
    meta = _shipped_metadata()
    values: dict[str, Any] = {
        "digest": {"machine_digest": hashlib.sha256(b"another machine").hexdigest()},
        "joints": {"joints": list(reversed(meta["revnm.joints"]))},
        "form": {"training": dict(meta["revnm.training"], form="spectral")},
        "good": {"created": dt.datetime.now(dt.UTC).isoformat(timespec="seconds")},
    }[kind]
    _export().set_metadata(proto, values)
    onnx.checker.check_model(proto)
    return proto.SerializeToString()


def model_file_bytes(kind: str, seed: int = 0) -> bytes:
    """The bytes of a fault file: ``truncated``, ``random``, ``empty`` (corrupt), a kind of
    :func:`mismatched_model_bytes` or of :data:`NAN_FILES`."""
    if kind in NAN_FILES:
        return nan_model_bytes(NAN_FILES[kind])
    shipped = SHIPPED_MODEL.read_bytes()
    if kind == "truncated":
        return shipped[: len(shipped) // 2]
    if kind == "random":
        return random.Random(seed).randbytes(len(shipped))
    if kind == "empty":
        return b""
    return mismatched_model_bytes(kind)


def _counters(log_text: str) -> dict[str, int]:
    stopped = log_events(log_text, "stopped")
    return dict(stopped[-1].get("counters", {})) if stopped else {}


def _runs(flags: np.ndarray) -> int:
    """Runs of consecutive true values."""
    return int(np.sum(np.diff(np.concatenate([[0], flags.astype(int)])) == 1))


def _fault_lines(log_text: str) -> dict[str, Any]:
    """What the daemon logged about model faults: the controller's "PD alone" warnings, the
    supervisor's "PD takes over" lines (and their levels), the controller's other notes."""
    notes = [e.get("note", "") for e in log_events(log_text, "controller")]
    takes_over = [e for e in log_events(log_text, "supervisor") if e.get("reason") == PD_TAKES_OVER]
    return {
        "pd_alone_notes": sum(n == PD_ALONE for n in notes),
        "supervisor_pd_takes_over": len(takes_over),
        "supervisor_levels": sorted({str(e.get("level")) for e in takes_over}),
        "other_notes": [n for n in notes if not n.startswith("model fault, PD alone")][:5],
    }


def _fault_lines_check(name: str, lines: dict[str, Any], runs: int) -> Check:
    """One controller "PD alone" and one supervisor "PD takes over" warning per fault run."""
    return check(
        f"{name}: one 'PD alone' and one 'PD takes over' warning per run of faulted rows",
        "equal, > 0, supervisor at warning level",
        {
            "runs": runs,
            "pd_alone": lines["pd_alone_notes"],
            "pd_takes_over": lines["supervisor_pd_takes_over"],
            "levels": lines["supervisor_levels"],
        },
        lines["pd_alone_notes"] == lines["supervisor_pd_takes_over"] == runs > 0
        and lines["supervisor_levels"] == ["warning"],
    )


# --- 1. a partial NaN model in the loop --------------------------------------------------------


async def _closed_loop_run(name: str, spec: ControllerSpec, out: Path, seed: int) -> dict[str, Any]:
    """One run of `spec` on the simulation circle: the evaluation's result plus what the
    daemon's log and telemetry and the HIL record say about model faults."""
    result = await run_one(spec, "simulation_circle", CIRCLE, out / name, seed=seed)
    log_text = (result.folder / "daemon-0.log").read_text()
    summary: dict[str, Any] = {
        "final_state": result.final_state,
        "error": result.error,
        "exit_codes": result.exit_codes,
        "path_m": result.metrics.get("path"),
        "trajectory_m": result.metrics.get("trajectory"),
        "counters": _counters(log_text),
        "model_loaded": [e.get("path") for e in log_events(log_text, "model loaded")],
    }
    tel_file = result.folder / "telemetry-0.csv"
    if spec.kind != "hybrid" or not tel_file.is_file():
        return summary
    tel = read_telemetry(tel_file)
    running = tel["state"] == "running"
    fault = tel["model_faultboom"] == 1.0  # the tick that finishes the task is not RUNNING
    inversion = (tel["inversionboom"] != 0.0) | (tel["inversionarm"] != 0.0)
    rows = np.load(result.folder / "run.npy")
    summary.update(
        running_rows=int(running.sum()),
        fault_rows=int(fault.sum()),
        fault_running_rows=int((fault & running).sum()),
        fault_runs=_runs(fault),
        inversion_on_fault_rows=int((fault & inversion).sum()),
        no_inversion_model_rows=int((running & ~fault & ~inversion).sum()),
        **_fault_lines(log_text),
        valve_commands_finite=bool(
            rows.size and np.all(np.isfinite(rows["u_boom"])) and np.all(np.isfinite(rows["u_arm"]))
        ),
    )
    return summary


def _partial_checks(name: str, run: dict[str, Any], pd: dict[str, Any]) -> list[Check]:
    if "fault_rows" not in run:  # no telemetry: the run failed before it drove
        return [check(f"{name}: run reached done", "done", run["error"], False)]
    c = run["counters"]
    ticks, rows, running = c.get("model_fault_ticks", 0), run["fault_rows"], run["running_rows"]
    faulted = run["fault_running_rows"]
    share = faulted / running if running else 0.0
    lo, hi = FAULT_SHARE
    rmse_ok = all(
        run[k] is not None and pd[k] is not None and run[k] <= PD_QUALITY * pd[k]
        for k in ("path_m", "trajectory_m")
    )
    return [
        check(
            f"{name}: accepted at start, run reached done",
            "model loaded names the file; done",
            [run["model_loaded"], run["final_state"]],
            bool(run["model_loaded"]) and run["final_state"] == "done",
        ),
        check(
            f"{name}: model_fault_ticks counted, = faulted telemetry rows",
            "> 0 and equal",
            [ticks, rows],
            ticks > 0 and ticks == rows,
        ),
        check(
            f"{name}: faulted RUNNING rows",
            f"{lo:.0%}-{hi:.0%} of RUNNING rows",
            f"{faulted}/{running} ({share:.0%})",
            lo <= share <= hi,
        ),
        check(
            f"{name}: PD alone exactly on faulted rows",
            f"inversion 0 on faulted rows, != 0 on the others but {HISTORY_TICKS}",
            {
                "faulted_with_inversion": run["inversion_on_fault_rows"],
                "model_rows_without_inversion": run["no_inversion_model_rows"],
            },
            run["inversion_on_fault_rows"] == 0 and run["no_inversion_model_rows"] <= HISTORY_TICKS,
        ),
        _fault_lines_check(name, run, run["fault_runs"]),
        check(
            f"{name}: valve commands finite",
            "all, no command_refused",
            [run["valve_commands_finite"], c.get("command_refused", 0)],
            run["valve_commands_finite"] and not c.get("command_refused"),
        ),
        check(
            f"{name}: tracking within PD's quality",
            f"path, trajectory RMSE <= {PD_QUALITY} x PD alone",
            {k: [run[k], pd[k]] for k in ("path_m", "trajectory_m")},
            rmse_ok,
        ),
    ]


async def _partial_nan(
    out: Path, seed: int, hybrid: ControllerSpec
) -> tuple[dict[str, Any], list[Check], list[int]]:
    pd_part = {k: hybrid.controller[k] for k in ("kp", "kd", "scale")}
    file = out / f"{PARTIAL}.onnx"
    out.mkdir(parents=True, exist_ok=True)
    file.write_bytes(model_file_bytes(PARTIAL))
    specs = {
        "hybrid": hybrid,
        "pd-alone": ControllerSpec("pd-alone", {"kind": "pd_compensated", **pd_part}),
        PARTIAL: ControllerSpec(PARTIAL, hybrid.controller, {"model": str(file)}),
    }
    results: dict[str, Any] = {}
    for name, spec in specs.items():
        results[name] = await _closed_loop_run(name, spec, out, seed)
    references = {k: results[k]["final_state"] for k in ("hybrid", "pd-alone")}
    checks = [
        check(
            "references (hybrid, PD alone) reached done",
            "done",
            references,
            all(s == "done" for s in references.values()),
        ),
        check(
            "reference hybrid: no model fault",
            "model_fault_ticks 0",
            results["hybrid"]["counters"].get("model_fault_ticks", 0),
            not results["hybrid"]["counters"].get("model_fault_ticks"),
        ),
        *_partial_checks(PARTIAL, results[PARTIAL], results["pd-alone"]),
    ]
    codes = [code for r in results.values() for code in r["exit_codes"]]
    return results, checks, codes


# --- 2. files refused at start -----------------------------------------------------------------


async def _refused_starts(
    out: Path, seed: int, hybrid: ControllerSpec
) -> tuple[dict[str, Any], list[Check], list[int]]:
    out.mkdir(parents=True, exist_ok=True)
    session = ClosedLoopSession(out, hil_args=("--seed", str(seed)), controller=hybrid.controller)
    config = yaml.safe_load(session.config.read_text())
    results: dict[str, Any] = {}
    await session.hil.start()
    try:
        for kind, reason in START_FILES.items():
            file = out / f"start-{kind}.onnx"
            file.write_bytes(model_file_bytes(kind, seed))
            session.config.write_text(yaml.safe_dump(dict(config, model=str(file))))
            daemon = DaemonProcess(
                "--config", str(session.config), "--listen",
                f"127.0.0.1:{session.controller_port}", "--cab", f"127.0.0.1:{session.hil.port}",
            )  # fmt: skip
            with contextlib.suppress(RuntimeError):  # it exits before "ready": the refusal
                await daemon.start(timeout=30.0)
            # one that got ready would never exit by itself: stop it (exit 0 fails the check)
            code = await (daemon.stop() if daemon.ready else daemon.wait(timeout=30.0))
            error = "\n".join(daemon.other_stderr)
            results[kind] = {
                "exit_code": code,
                "ready": bool(daemon.ready),
                "error": error[:500],
                "names_file": str(file) in error,
                "names_reason": reason in error,
            }
        await asyncio.sleep(0.5)  # a late command would have arrived by now
        status = await session.hil.control({"cmd": "status"})
    finally:
        hil_code = await session.hil.stop()
    results["hil"] = {"states_sent": status["states_sent"], "received": status["received"]}
    checks = [
        check(
            "start: corrupt, mismatched or NaN file refused",
            "exit 2, no ready",
            {k: results[k]["exit_code"] for k in START_FILES},
            all(results[k]["exit_code"] == 2 and not results[k]["ready"] for k in START_FILES),
        ),
        check(
            "start: the error names the file and the reason",
            "100 %",
            {k: [results[k]["names_file"], results[k]["names_reason"]] for k in START_FILES},
            all(results[k]["names_file"] and results[k]["names_reason"] for k in START_FILES),
        ),
        check(
            "start: no command reached the HIL",
            "0 received while it sent states",
            results["hil"],
            status["received"] == 0 and status["states_sent"] > 0,
        ),
    ]
    return results, checks, [hil_code]


# --- 3. deploys while running ------------------------------------------------------------------


def _log_time(event: dict[str, Any]) -> float:
    """The wall-clock instant (s since the epoch) of a structlog JSON line."""
    return dt.datetime.fromisoformat(event["timestamp"].replace("Z", "+00:00")).timestamp()


async def _deploy(daemon: DaemonProcess, data: bytes, target: Path, event: str) -> dict[str, Any]:
    """Deploy `data` as the exporter does and wait for the daemon's `event` log line."""
    before = len(daemon.events(event))
    t_mono, t_wall = time.monotonic(), time.time()
    _export().deploy_bytes(data, target)
    async with asyncio.timeout(30.0):
        while len(daemon.events(event)) == before:
            await asyncio.sleep(0.005)
    line = daemon.events(event)[-1]
    react = _log_time(line) - t_wall
    return {
        "event": event,
        "react_s": round(react, 3),
        "log": {k: v for k, v in line.items() if k not in ("level", "timestamp")},
        # this host's monotonic clock, the daemon's telemetry t_recv: replace and swap instants
        "t_replace": t_mono,
        "t_swap": t_mono + react,
    }


def _refusal_named(kind: str, log: dict[str, Any], target: Path) -> bool:
    """The deploy's refusal line names the deployed file and the reason of START_FILES."""
    return log.get("path") == str(target) and START_FILES[kind] in str(log.get("reason", ""))


def _model_in_use(name: str, window: dict[str, int]) -> Check:
    """A telemetry window on a good model: no faulted row, the inversion term at work on
    every row but the feature history's filling."""
    return check(
        name,
        f"no fault, inversion term != 0 on all rows but {HISTORY_TICKS}",
        window,
        window["rows"] > HISTORY_TICKS
        and window["fault"] == 0
        and window["inversion"] >= window["rows"] - HISTORY_TICKS,
    )


async def _deploys(
    out: Path, seed: int, hybrid: ControllerSpec
) -> tuple[dict[str, Any], list[Check], list[int]]:
    deployed = out / "models" / SHIPPED_MODEL.name
    _export().deploy_bytes(SHIPPED_MODEL.read_bytes(), deployed)
    files = {kind: model_file_bytes(kind, seed) for kind in DEPLOY_FILES}
    (out / "session").mkdir(parents=True, exist_ok=True)
    session = ClosedLoopSession(
        out / "session",
        hil_args=("--seed", str(seed)),
        task=dict(CIRCLE, laps=DEPLOY_LAPS),
        controller=hybrid.controller,
    )
    config = yaml.safe_load(session.config.read_text())
    config.update(hybrid.daemon, model=str(deployed), model_refresh=REFRESH_S)
    session.config.write_text(yaml.safe_dump(config, sort_keys=False))
    deploys: dict[str, dict[str, Any]] = {}
    async with session:
        daemon = session.daemons[0]
        await session.wait_for_state(daemon, "running")
        await asyncio.sleep(0.5)  # into the circle
        for kind, event in DEPLOY_FILES.items():
            deploys[kind] = await _deploy(daemon, files[kind], deployed, event)
            if kind == PARTIAL:  # a lap on it: the boom passes below and above the threshold
                sim_now = (await session.hil.control({"cmd": "status"}))["sim_time"]
                await wait_sim_time(session, sim_now + PARTIAL_SIM_S, 60.0)
        await _wait_terminal(session, 120.0)
    log_text = daemon.stderr_text()
    (out / "daemon.log").write_text(log_text)
    # state changes only: a model fault is logged RUNNING -> RUNNING
    states = [
        e.get("state")
        for e in log_events(log_text, "supervisor")
        if e.get("previous") != e.get("state")
    ]
    counters = _counters(log_text)
    tel = read_telemetry(session.telemetry())
    t_recv = np.asarray(tel["t_recv"], float)
    drive = (tel["mode"] == "drive") & (np.abs(tel["uboom"]) + np.abs(tel["uarm"]) > 0.0)
    for d in deploys.values():
        d["mid_motion"] = bool(drive[min(np.searchsorted(t_recv, d["t_replace"]), len(tel) - 1)])
    fault = tel["model_faultboom"] == 1.0
    inversion = (tel["inversionboom"] != 0.0) | (tel["inversionarm"] != 0.0)
    running = tel["state"] == "running"
    partial, good = deploys[PARTIAL], deploys["good"]
    margin = 0.01  # s: a few ticks in lockstep, either side of a swap
    windows = {  # rows: model kept after bad deploys, partial NaN model, good model
        "kept": (deploys["truncated"]["t_replace"], partial["t_swap"] - margin),
        "partial": (partial["t_swap"] + margin, good["t_replace"]),
        "good": (good["t_swap"] + margin, np.inf),
    }
    rows: dict[str, dict[str, int]] = {}
    for name, (lo, hi) in windows.items():
        w = running & (t_recv > lo) & (t_recv < hi)
        rows[name] = {
            "rows": int(w.sum()),
            "fault": int((w & fault).sum()),
            "inversion": int((w & inversion).sum()),
            "fault_with_inversion": int((w & fault & inversion).sum()),
            "model_without_inversion": int((w & ~fault & ~inversion).sum()),
        }
    stray = fault & ((t_recv < partial["t_swap"] - margin) | (t_recv > good["t_swap"] + margin))
    lines = _fault_lines(log_text)
    after_running = states[states.index("running") :] if "running" in states else states
    good_created = json.loads(
        next(p.value for p in onnx.load_from_string(files["good"]).metadata_props
             if p.key == "revnm.created")
    )  # fmt: skip
    refusals = {k: d["log"] for k, d in deploys.items() if d["event"] != DEPLOYED}
    result = {
        "refresh_s": REFRESH_S,
        "deploys": deploys,
        "states": states,
        "counters": counters,
        "rows": rows,
        "fault_runs": _runs(fault),
        **lines,
        "fault_rows_outside_partial_model": int(stray.sum()),
        "exit_codes": session.exit_codes,
    }
    kept, on_partial, on_good = rows["kept"], rows["partial"], rows["good"]
    checks = [
        check(
            "deploy: each file answered in the log",
            f"its event within {GOAL_REACT_S} s",
            {k: [d["event"], d["react_s"]] for k, d in deploys.items()},
            all(0.0 <= d["react_s"] <= GOAL_REACT_S for d in deploys.values()),
        ),
        check(
            "deploy: each refusal names the file and the reason",
            "path the deployed file; reason (loader) or error (controller) says why",
            {k: [log.get("path"), log.get("reason")] for k, log in refusals.items()},
            all(_refusal_named(k, log, deployed) for k, log in refusals.items()),
        ),
        check(
            "deploy: the good model is the one deployed",
            "'model deployed' names its created",
            [good["log"].get("created"), good_created],
            good["log"].get("created") == good_created,
        ),
        check(
            "deploy: every deploy mid-motion",
            "drive, u != 0",
            {k: d["mid_motion"] for k, d in deploys.items()},
            all(d["mid_motion"] for d in deploys.values()),
        ),
        _model_in_use("deploy: the old model kept working after the refused files", kept),
        check(
            "deploy: partial NaN model accepted, PD alone exactly on its faulted rows",
            f"0 < faulted < rows; inversion 0 on faulted rows, != 0 on others but {HISTORY_TICKS}",
            on_partial,
            0 < on_partial["fault"] < on_partial["rows"]
            and on_partial["fault_with_inversion"] == 0
            and on_partial["model_without_inversion"] <= HISTORY_TICKS,
        ),
        _fault_lines_check("deploy", lines, result["fault_runs"]),
        _model_in_use("deploy: the good redeploy brought the model back", on_good),
        check(
            "deploy: run reached done without leaving RUNNING",
            "running -> done",
            after_running,
            after_running == ["running", "done"],
        ),
        check(
            "deploy: counters",
            "model_rejected 4, model_deployed 2, model_fault_ticks = faulted rows, all of "
            "them on the partial NaN model",
            {
                k: counters.get(k, 0)
                for k in ("model_rejected", "model_deployed", "model_fault_ticks")
            },
            counters.get("model_rejected") == 4
            and counters.get("model_deployed") == 2
            and counters.get("model_fault_ticks") == int(fault.sum())
            and not stray.any(),
        ),
    ]
    return result, checks, list(session.exit_codes)


# --- the item ----------------------------------------------------------------------------------


async def model_faults(
    out: Path, size: int = 0, seed: int = 0, controller: str = "hybrid"
) -> dict[str, Any]:
    """The item (module docstring); `size` is unused (every case runs once), `seed` seeds
    the HIL and the random bytes, `controller` names the tuned model-based controller
    (:func:`revnm_tools.evaluation.load_controller`)."""
    out.mkdir(parents=True, exist_ok=True)
    wall0 = time.monotonic()
    hybrid = load_controller(controller)
    nan, nan_checks, nan_codes = await _partial_nan(out / "nan", seed, hybrid)
    start, start_checks, start_codes = await _refused_starts(out / "start", seed, hybrid)
    deploy, deploy_checks, deploy_codes = await _deploys(out / "deploy", seed, hybrid)
    findings: list[str] = []
    return {
        "seed": seed,
        "wall_s": round(time.monotonic() - wall0, 2),
        "nan": nan,
        "start": start,
        "deploy": deploy,
        "findings": findings,
        "checks": [
            *nan_checks,
            *start_checks,
            *deploy_checks,
            clean_exit(nan_codes + start_codes + deploy_codes),
        ],
    }
