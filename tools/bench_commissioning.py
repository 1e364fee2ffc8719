#!/usr/bin/env python3
"""Benchmark of the commissioning flow on a machine the controller side never saw modelled.

Runs docs/NEW_MACHINE.md's commands one after another (`revnm_tools.commissioning_flow`:
describe -> identify -> collect -> train -> export -> tune -> evaluate) against a lockstep
``revnm-hil`` emulating the machine (default: the second shipped machine, excavator-22t),
every step given the description without its ``plant`` section. Then it compares what the
flow found with the emulator's truth and prints one JSON object (also ``OUT/report.json``,
with a Markdown report ``OUT/report.md``):

- identification (``revnm-identify compare``): dead zones within 0.02 of command, rates at
  full command within 10 % of the emulator's;
- the model (its ONNX metadata): eta per joint within 0.05 of the ceiling on the same data;
- the machine's Table 2 after tuning on it: hybrid / PD-comp trajectory RMSE <= 0.5 and
  path <= 0.8 on every path;
- costs: collection <= 2 machine hours, tuning <= 30 machine minutes per controller,
  training <= 10 min.

A goal is reported only from a flow in which every step exited 0, every evaluation run
reached ``done`` and no fault latched; otherwise the report names what failed and the
script exits 1 (no goal is computed from a run that did not do its job).

Usage: .venv/bin/python tools/bench_commissioning.py [--machine excavator-22t] [--out DIR]
       [--quick] [--collect-hours 2] [--tune-minutes 30] [--train-seconds 480] [--seed 0]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from revnm.machine import load_machine
from revnm_tools.commissioning_flow import CONTROLLERS as FLOW_CONTROLLERS
from revnm_tools.commissioning_flow import (
    Budgets,
    Flow,
    StepFailedError,
    run_on_bench,
    tool,
)
from revnm_tools.path_sets import set_of

GOALS = {
    "dead_zone_error": 0.02,  # command units
    "rate_error": 0.10,  # relative
    "eta_gap": 0.05,
    "trajectory_ratio": 0.5,  # hybrid / PD-comp
    "path_ratio": 0.8,
    "collect_hours": 2.0,  # machine h
    "tune_minutes": 30.0,  # machine min per controller
    "train_seconds": 600.0,
}
TABLE2_SETS = ("tuning", "shipped")
"""The machine's Table 2 (the goals' paths): the tuning set (the paper's two circles and two
strokes), the line and the dig pass (placed in its workspace); the held-out paths are reported
beside them."""
CONTROLLERS = ("pd", "pd_compensated", "hybrid", "pd_compensated_damped", "hybrid_damped")
"""Tuned and evaluated by the benchmark: the paper's three, and PD-comp and the hybrid with the
damping option (revnm.control.damping), so that the table shows what the model buys apart from
what damping buys."""
PAIRS = {"paper": ("hybrid", "pd_compensated"),
         "damped": ("hybrid_damped", "pd_compensated_damped")}  # fmt: skip
"""hybrid / PD-comp ratio pairs; the goals are the paper pair's (issue 12)."""


def _steps(steps: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """name -> exit code and wall s of each step run (flow.json's rows)."""
    return {s["name"]: {"exit_code": s["exit_code"], "wall_s": round(s["wall_s"], 1)}
            for s in steps}  # fmt: skip


def _model_metadata(path: Path) -> dict[str, Any]:
    import onnxruntime as ort  # noqa: PLC0415

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    meta = sess.get_modelmeta().custom_metadata_map
    out: dict[str, Any] = {}
    for key in ("revnm.eta", "revnm.eta_ceiling", "revnm.data_hours", "revnm.training_set_hash"):
        if key in meta:
            try:
                out[key] = json.loads(meta[key])
            except json.JSONDecodeError:
                out[key] = meta[key]
    return out


def _tuning_minutes(flow: Flow, kind: str) -> float:
    """Machine minutes the tuner spent on `kind` (its log's telemetry-time total)."""
    data = json.loads(flow.tuned(kind).with_suffix(".json").read_text())
    return float(data["machine_s"]) / 60.0


def _table(report: dict[str, Any]) -> dict[str, dict[str, dict[str, Any]]]:
    """path -> controller -> path and trajectory RMSE (m, eq 33) and whether the run reached
    done, from the evaluation's report.json."""
    table: dict[str, dict[str, dict[str, Any]]] = {}
    for run in report["runs"]:
        done = bool(run["ok"]) and run["final_state"] == "done"
        metrics = run["metrics"] or {}
        table.setdefault(run["path"], {})[run["controller"]] = {
            "path": metrics.get("path", float("nan")),
            "trajectory": metrics.get("trajectory", float("nan")),
            "done": done,
            "machine_s": run.get("machine_s"),
        }
    return table


async def _compare(flow: Flow, hil_machine: Path) -> dict[str, Any]:
    out = flow.work / "identification-vs-emulator.json"
    proc = await asyncio.create_subprocess_exec(
        *tool("revnm-identify"), "compare", str(flow.work / "identify"),
        "--hil-machine", str(hil_machine),
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
    )  # fmt: skip
    stdout, stderr = await proc.communicate()
    if proc.returncode != 0:
        raise RuntimeError(f"revnm-identify compare exited {proc.returncode}: {stderr.decode()}")
    out.write_bytes(stdout)
    return json.loads(stdout)


def summarise(flow: Flow, hil_machine: Path, compare: dict[str, Any]) -> dict[str, Any]:
    """Every figure and goal of the module docstring from the flow's files."""
    steps = {s.name: s for s in flow.steps}
    manifest = json.loads((flow.work / "data" / "manifest.json").read_text())
    collect_hours = float(manifest["totals"]["machine_seconds"]) / 3600.0
    meta = _model_metadata(flow.model)
    eta, ceiling = meta.get("revnm.eta", {}), meta.get("revnm.eta_ceiling", {})
    gaps = {j: ceiling[j] - eta[j] for j in eta if j in ceiling}
    evaluation = json.loads((flow.work / "evaluation" / "report.json").read_text())
    table = _table(evaluation)
    ratios: dict[str, dict[str, dict[str, float]]] = {pair: {} for pair in PAIRS}
    for pair, (hybrid, comp) in PAIRS.items():
        for path, row in table.items():
            hy, pc = row.get(hybrid), row.get(comp)
            if hy and pc:
                ratios[pair][path] = {
                    "path": hy["path"] / pc["path"],
                    "trajectory": hy["trajectory"] / pc["trajectory"],
                }
    goal_ratios = {p: r for p, r in ratios["paper"].items() if set_of(p) in TABLE2_SETS}
    tune_minutes = {k: _tuning_minutes(flow, k) for k in flow.controllers}
    # the model's training (the goal's), apart from loading, the report and the ceiling
    training_report = json.loads((flow.work / "model" / f"{flow.machine_name}.json").read_text())
    train_s = float(training_report["wall_seconds"]["train"])
    all_done = all(c.get("done", False) for row in table.values() for c in row.values())
    goals = {
        "dead_zone": compare["worst_dead_zone_error"] <= GOALS["dead_zone_error"],
        "rate": compare["worst_rate_error"] <= GOALS["rate_error"],
        "eta_within_ceiling": bool(gaps) and all(g <= GOALS["eta_gap"] for g in gaps.values()),
        "trajectory_ratio": bool(goal_ratios)
        and all(r["trajectory"] <= GOALS["trajectory_ratio"] for r in goal_ratios.values()),
        "path_ratio": bool(goal_ratios)
        and all(r["path"] <= GOALS["path_ratio"] for r in goal_ratios.values()),
        "collect_hours": collect_hours <= GOALS["collect_hours"],
        "tune_minutes": all(m <= GOALS["tune_minutes"] for m in tune_minutes.values()),
        "train_seconds": train_s <= GOALS["train_seconds"],
    }
    return {
        "machine": load_machine(hil_machine).name,
        "budgets": asdict(flow.budgets),
        "steps": _steps([asdict(s) for s in flow.steps]),
        "every_step_exit_0": all(s.exit_code == 0 for s in flow.steps),
        "every_evaluation_run_done": all_done,
        "identification": compare,
        "model": meta,
        "eta_gap": gaps,
        "collect_machine_hours": collect_hours,
        "collect_task_hours": float(manifest["totals"]["task_seconds"]) / 3600.0,
        "tune_machine_minutes": tune_minutes,
        "train_s": train_s,
        "train_step_wall_s": steps["train"].wall_s,
        "table": table,
        "ratios_hybrid_over_pd_compensated": ratios["paper"],
        "ratios_damped_hybrid_over_damped_pd_compensated": ratios["damped"],
        "goal_paths": sorted(goal_ratios),
        "goals": goals if all_done else None,
        "goal_limits": GOALS,
    }


def markdown(report: dict[str, Any]) -> str:
    lines = [f"# Commissioning flow on {report['machine']}", ""]
    names = list(dict.fromkeys(k for row in report.get("table", {}).values() for k in row))
    lines += ["| step | exit | wall s |", "| --- | --- | --- |"]
    lines += [f"| {n} | {s['exit_code']} | {s['wall_s']} |" for n, s in report["steps"].items()]
    if "failed" in report:
        lines += ["", f"**Failed**: {report['failed']}"]
        return "\n".join(lines) + "\n"
    ident = report["identification"]
    lines += ["", "## Identification against the emulator", "",
              "| probe | identified | emulator | error |", "| --- | --- | --- | --- |"]  # fmt: skip
    for name, p in ident["probes"].items():
        lines.append(
            f"| {name} | {p['identified']:.4f} | {p['expected']:.4f} | {p['error']:+.4f} |"
        )
    lines += ["", "## Model", "", f"eta {report['model'].get('revnm.eta')}, ceiling "
              f"{report['model'].get('revnm.eta_ceiling')}, data "
              f"{report['collect_machine_hours']:.2f} machine h", "",
              "## Table 2 on the machine (RMSE cm, eq 33)", "",
              "path / trajectory per controller; the ratios hybrid / PD-comp (the goals': the "
              "paper pair on the Table 2 paths) and the same with damping", "",
              "| path | set | " + " | ".join(names) + " | hybrid / PD-comp | damped pair |",
              "| --- | --- |" + " --- |" * (len(names) + 2)]  # fmt: skip
    for path, row in report["table"].items():
        cells = []
        for k in names:
            c = row.get(k)
            cells.append(f"{c['path'] * 100:.2f} / {c['trajectory'] * 100:.2f}" if c else "-")
        for key in ("ratios_hybrid_over_pd_compensated",
                    "ratios_damped_hybrid_over_damped_pd_compensated"):  # fmt: skip
            r = report.get(key, {}).get(path)
            cells.append(f"{r['path']:.2f} / {r['trajectory']:.2f}" if r else "-")
        lines.append(f"| {path} | {set_of(path)} | " + " | ".join(cells) + " |")
    lines += ["", "## Goals", ""]
    goals = report["goals"]
    if goals is None:
        lines.append("not reported: an evaluation run did not reach done")
    else:
        lines += [f"- {k}: {'met' if v else '**missed**'}" for k, v in goals.items()]
    return "\n".join(lines) + "\n"


async def _main(args: argparse.Namespace) -> int:
    budgets = Budgets.quick() if args.quick else Budgets()
    overrides = {
        "collect_hours": args.collect_hours, "tune_minutes": args.tune_minutes,
        "train_seconds": args.train_seconds, "sampler": args.sampler,
    }  # fmt: skip
    budgets = replace(budgets, seed=args.seed, **{k: v for k, v in overrides.items() if v})
    hil_machine = load_machine(args.machine).source
    out: Path = args.out
    start = time.monotonic()
    flow: Flow | None = None
    report: dict[str, Any]
    try:
        if args.report_only:
            flow = Flow.load(out)
        else:
            flow = await run_on_bench(
                out, Path(hil_machine), budgets, seed=args.seed,
                controllers=args.controllers or (FLOW_CONTROLLERS if args.quick else CONTROLLERS),
            )  # fmt: skip
        compare = await _compare(flow, Path(hil_machine))
        report = summarise(flow, Path(hil_machine), compare)
        code = 0 if report["goals"] is not None else 1
    except StepFailedError as exc:
        steps = json.loads((out / "flow.json").read_text())["steps"]
        report = {
            "machine": args.machine,
            "steps": _steps(steps),
            "failed": f"step {exc.step.name} exited {exc.step.exit_code} (log {exc.step.log})",
            "goals": None,
        }
        code = 1
    report["wall_s"] = round(time.monotonic() - start, 1)
    (out / "report.json").write_text(json.dumps(report, indent=2, default=str))
    (out / "report.md").write_text(markdown(report))
    print(json.dumps(report, indent=2, default=str))
    return code


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--machine", default="excavator-22t", help="shipped name or YAML with plant")
    p.add_argument("--out", type=Path, default=Path("out/commissioning"))
    p.add_argument("--quick", action="store_true", help="CI budgets (minutes in all)")
    p.add_argument("--collect-hours", type=float, default=None)
    p.add_argument("--tune-minutes", type=float, default=None)
    p.add_argument("--train-seconds", type=float, default=None)
    p.add_argument("--sampler", choices=("sobol", "tpe"), default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--controllers", nargs="+", default=None,
                   help="tuned and evaluated (tools/tune_gains.py names; default: the paper's "
                   f"three with --quick, else {' '.join(CONTROLLERS)})")  # fmt: skip
    p.add_argument(
        "--report-only",
        action="store_true",
        help="report again on the flow run before in --out (no step is run)",
    )
    return asyncio.run(_main(p.parse_args(argv)))


if __name__ == "__main__":
    sys.exit(main())
