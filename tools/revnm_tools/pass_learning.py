"""Learning a repeated task's feedforward from its passes (iterative learning control).

The update of :mod:`revnm.control.learning` (its docstring has the law and the references),
run between passes, offline::

    du_{k+1}(s) = Q[ du_k(s) + gain kp d P e_k(s + lead) ]

- ``e_k`` (rad): the pass's joint error q_ref - q at task time s, from the daemon's telemetry
  (its first RUNNING stint: :func:`revnm_tools.evaluation.task_time`), averaged where the
  clock stood still;
- ``P``: the part of it that counts, through the tip: the error across the path whole and
  ``along_weight`` of the error along it (``J^-1 (n n^T + w t t^T) J``; w = 1: the whole
  joint error);
- ``gain`` (a fraction of the controller's own kp, u/rad) and ``d`` (the valve direction per
  joint) make it a command; ``lead`` (s) is how long the loop takes to answer one;
- ``Q``: a second-order Butterworth low pass at ``cutoff`` Hz run forwards and backwards
  (zero phase), which keeps what the passes repeat and drops the noise and the ringing that
  differs from pass to pass; the result is clipped to the table's ``limit``.

Two uses (``tools/learn_pass.py``):

- ``update``: one pass on a real machine. The daemon ran the task with ``learned: FILE``
  (or without, for pass 0) and wrote its telemetry; this reads both and writes the next
  table. It refuses telemetry the table did not drive (the ``learned`` columns must be the
  table's values), since learning from a pass with another correction than the one it
  believes it applied makes the update wrong.
- ``bench``: passes on the bench (revnm-hil, lockstep, a new HIL seed each pass), then the
  learned tables and no table on seeds no pass saw; JSON + Markdown report. A path whose runs
  did not all reach ``done`` reports no figure.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.signal import butter, filtfilt

from revnm.config import ConfigError, Section
from revnm.control import joint_directions
from revnm.control.controllers import gains_from_config
from revnm.control.learning import LearnedFeedforward, load_learned, save_learned
from revnm.control.trajectory import ApproachLimits, Trajectory
from revnm_daemon.config import OPTIONS as DAEMON_OPTIONS
from revnm_daemon.config import build_config
from revnm_tools.evaluation import (
    FAULTS,
    PATHS,
    TUNED_DIR,
    ControllerSpec,
    MachineContext,
    build_task,
    default_context,
    joint_columns,
    load_controller,
    read_telemetry,
    run_one,
    select_paths,
    task_time,
)

__all__ = [
    "LearningSettings",
    "check_applied",
    "learn",
    "main",
    "pass_error",
]

SPEED_FLOOR = 1e-3
"""m/s: below this reference tip speed the path has no direction; the whole error counts."""


@dataclass(frozen=True)
class LearningSettings:
    """gain: fraction of the controller's kp (the learning gain, u/rad, is gain x kp); lead:
    s; cutoff: Hz (Q); along_weight: 0-1, the share of the error along the path that is
    learned (the error across it always is); limit: the table's bound on |du| (command)."""

    gain: float = 0.3
    lead: float = 0.1
    cutoff: float = 1.0
    along_weight: float = 1.0
    limit: float = 0.3

    def __post_init__(self) -> None:
        if not 0.0 < self.gain <= 2.0:
            raise ValueError(f"gain must be in (0, 2], got {self.gain}")
        if not 0.0 <= self.lead <= 1.0:
            raise ValueError(f"lead must be in [0, 1] s, got {self.lead}")
        if not 0.0 < self.cutoff < 5.0:
            raise ValueError(f"cutoff must be in (0, 5) Hz, got {self.cutoff}")
        if not 0.0 <= self.along_weight <= 1.0:
            raise ValueError(f"along_weight must be in [0, 1], got {self.along_weight}")
        if not 0.0 < self.limit <= 0.5:
            raise ValueError(f"limit must be in (0, 0.5], got {self.limit}")


def pass_error(
    tel: np.ndarray,
    task: Trajectory,
    ctx: MachineContext,
    approach: ApproachLimits | None = None,
    along_weight: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """(task times s, increasing; joint error q_ref - q rad, (m, n)) of one pass's telemetry:
    its first RUNNING stint on the task, rows at one task time (the clock held) averaged,
    the error along the path weighted by ``along_weight``. ValueError without task rows."""
    approach = approach or ApproachLimits.default(len(ctx.joints))
    s, _, _ = task_time(tel, task, approach, None, ctx)
    rows = np.flatnonzero(np.isfinite(s))
    if len(rows) < 2:
        raise ValueError("the telemetry has no task rows (did the run reach the task?)")
    q = joint_columns(tel, "q", ctx.joints)[rows]
    e = joint_columns(tel, "q_ref", ctx.joints)[rows] - q
    if along_weight < 1.0:
        pd = np.array([task.sample(float(t)).pd for t in s[rows]], float)
        e = _weight_along(e, q, pd, ctx, along_weight)
    times, inverse = np.unique(s[rows], return_inverse=True)
    counts = np.bincount(inverse)
    mean = np.stack([np.bincount(inverse, e[:, j]) / counts for j in range(e.shape[1])], 1)
    return times, mean


def _weight_along(
    e: np.ndarray, q: np.ndarray, pd: np.ndarray, ctx: MachineContext, w: float
) -> np.ndarray:
    """J^-1 (n n^T + w t t^T) J e per row, t the reference tip's direction of motion
    (``pd``: its velocity, m/s, (m, 2); none below :data:`SPEED_FLOOR`)."""
    jac = ctx.kin.tip_jacobian(q)  # (m, 2, n)
    tip = np.einsum("mij,mj->mi", jac, e)
    speed = np.linalg.norm(pd, axis=1, keepdims=True)
    t = np.where(speed > SPEED_FLOOR, pd / np.maximum(speed, SPEED_FLOOR), 0.0)
    along = np.sum(tip * t, axis=1, keepdims=True) * t
    return np.linalg.solve(jac, (tip - (1.0 - w) * along)[..., None])[..., 0]


def check_applied(
    tel: np.ndarray, table: LearnedFeedforward, task: Trajectory, ctx: MachineContext
) -> None:
    """Raise ValueError unless the pass in ``tel`` was driven with ``table``: its ``learned``
    columns are the table's values on the task (no such columns: the table must be empty)."""
    s, _, _ = task_time(tel, task, ApproachLimits.default(len(ctx.joints)), None, ctx)
    rows = np.flatnonzero(np.isfinite(s))  # (the first RUNNING stint's task rows)
    names = tel.dtype.names or ()
    if not all(f"learned{j}" in names for j in ctx.joints):
        if np.any(table.values != 0.0):
            raise ValueError(
                f"the telemetry has no learned columns, but {table.source} has a correction "
                f"(pass {table.passes}): was the daemon run with learned: {table.source}?"
            )
        return
    applied = joint_columns(tel, "learned", ctx.joints)[rows]
    expected = np.array([table.at(float(t)) for t in s[rows]]).reshape(applied.shape)
    worst = float(np.max(np.abs(applied - expected), initial=0.0))
    if worst > 1e-6:  # the CSV's floats are exact; only another table differs
        raise ValueError(
            f"the pass was driven with another correction than {table.source} (pass "
            f"{table.passes}; the largest difference is {worst:.3g}): was the daemon "
            "restarted after the last update?"
        )


def learn(
    table: LearnedFeedforward,
    times: np.ndarray,
    error: np.ndarray,
    kp: np.ndarray,
    direction: np.ndarray,
    settings: LearningSettings,
    record: Mapping[str, Any] | None = None,
) -> LearnedFeedforward:
    """The next pass's table from this pass's error (:func:`pass_error`): the module's law.
    ``kp`` (u/rad) and ``direction`` (+-1) per joint; ``record`` goes into the history."""
    grid = table.times
    at = grid + settings.lead
    shifted = np.stack(
        [np.interp(at, times, error[:, j], left=0.0, right=error[-1, j]) for j in range(len(kp))],
        axis=1,
    )
    raw = table.values + settings.gain * np.asarray(kp) * np.asarray(direction) * shifted
    period = table.period
    b, a = butter(2, settings.cutoff * 2.0 * period)  # (cutoff / Nyquist)
    pad = min(30, len(grid) - 1)  # 1.5 s of odd extension at each end
    values = filtfilt(b, a, raw, axis=0, padlen=pad) if len(grid) > 6 else raw
    rmse = np.sqrt(np.mean(error**2, axis=0))
    entry = {
        "pass": table.passes,
        "joint_rmse": dict(zip(table.joints, rmse.round(7).tolist(), strict=True)),
        "settings": asdict(settings),
        **(dict(record) if record else {}),
    }
    return table.with_values(values, entry)


def _controller_gain(controller: Mapping[str, Any], ctx: MachineContext) -> np.ndarray:
    """kp per joint (u/rad) of a controller section (its gains, else the defaults)."""
    return gains_from_config(Section(dict(controller), "<controller>"), ctx.joints).kp


def update_pass(
    table: LearnedFeedforward,
    tel: np.ndarray,
    task: Trajectory,
    controller: Mapping[str, Any],
    ctx: MachineContext,
    settings: LearningSettings,
    record: Mapping[str, Any] | None = None,
) -> LearnedFeedforward:
    """:func:`check_applied`, :func:`pass_error` and :func:`learn` for one pass."""
    check_applied(tel, table, task, ctx)
    times, error = pass_error(tel, task, ctx, along_weight=settings.along_weight)
    kp = _controller_gain(controller, ctx)
    return learn(table, times, error, kp, joint_directions(ctx.kin), settings, record)


# --- one pass on a machine -------------------------------------------------------------------


def _update_command(args: argparse.Namespace, settings: LearningSettings) -> int:
    # the daemon's own reading of its file and environment (relative paths, file-level
    # task_preset / controller): the table must match what that daemon drives
    config = build_config({o.name: None for o in DAEMON_OPTIONS}, os.environ, args.config)
    ctx = MachineContext.load(args.machine or config.machine)
    control = Section(config.effective_control(), args.config, "control")
    task_config, controller = control.raw("task"), control.raw("controller")
    task = build_task(task_config, ctx)
    table_path = Path(args.table)
    if table_path.exists():
        table = load_learned(table_path, ctx.machine, controller, task_config)
    else:
        table = LearnedFeedforward.empty(
            ctx.machine, controller, task_config, task.duration, limit=settings.limit
        )
        table = replace(table, source=str(table_path))
    tel = read_telemetry(Path(args.telemetry))
    new = update_pass(
        table, tel, task, controller, ctx, settings, {"telemetry": str(args.telemetry)}
    )
    save_learned(new, args.out or table_path)
    rmse = new.history[-1]["joint_rmse"]
    print(
        f"pass {table.passes}: joint RMSE "
        + ", ".join(f"{j} {v * 1e3:.2f} mrad" for j, v in rmse.items())
        + f"; table for pass {new.passes} in {args.out or table_path} (largest |du| "
        f"{float(np.max(np.abs(new.values))):.3f}); restart the daemon to drive it"
    )
    return 0


# --- passes on the bench ---------------------------------------------------------------------


def _spec_with(spec: ControllerSpec, table: Path | None) -> ControllerSpec:
    daemon = {k: v for k, v in spec.daemon.items() if k != "learned"}
    if table is not None:
        daemon["learned"] = str(table.resolve())
    return replace(spec, daemon=daemon)


async def _bench_path(
    spec: ControllerSpec,
    path: str,
    out: Path,
    passes: int,
    seeds: Sequence[int],
    test_seeds: Sequence[int],
    settings: LearningSettings,
    ctx: MachineContext,
    limit: asyncio.Semaphore,
    faults: str = "none",
) -> dict[str, Any]:
    task_config = PATHS[path]
    task = build_task(task_config, ctx)
    folder = out / path
    table = LearnedFeedforward.empty(
        ctx.machine, spec.controller, task_config, task.duration, limit=settings.limit
    )
    report: dict[str, Any] = {"path": path, "passes": [], "test": {"none": [], "learned": []}}

    async def run(table_file: Path | None, seed: int, tag: str) -> dict[str, Any]:
        async with limit:
            result = await run_one(
                _spec_with(spec, table_file), path, task_config, folder / tag, seed=seed,
                faults=faults, ctx=ctx,
            )  # fmt: skip
        entry = {"seed": seed, "ok": result.ok, "final_state": result.final_state}
        if result.ok:
            m = result.metrics
            entry.update(
                path=m["path"], trajectory=m["trajectory"], path_power_cm2=m["path_power_cm2"]
            )
        else:
            entry["error"] = result.error or ""
        entry["folder"] = str(result.folder)
        return entry

    for k in range(passes):
        table_file = None
        if k > 0:
            table_file = save_learned(table, folder / "tables" / f"pass{k}.json")
            table = replace(table, source=str(table_file))
        entry = await run(table_file, seeds[k], f"pass{k}")
        report["passes"].append(entry)
        print(f"  {path:14s} pass {k} (seed {seeds[k]}): {_text(entry)}", flush=True)
        if not entry["ok"]:
            report["error"] = f"pass {k} did not reach done: {entry.get('error')}"
            return report
        tel = read_telemetry(Path(entry["folder"]) / "telemetry-0.csv")
        table = update_pass(table, tel, task, spec.controller, ctx, settings, {"seed": seeds[k]})
    learned = save_learned(table, folder / "tables" / "learned.json")
    for seed in test_seeds:
        for name, table_file in (("none", None), ("learned", learned)):
            entry = await run(table_file, seed, f"{name}-seed{seed}")
            report["test"][name].append(entry)
            print(f"  {path:14s} {name:7s} (seed {seed}): {_text(entry)}", flush=True)
    failed = [e for runs in report["test"].values() for e in runs if not e["ok"]]
    if failed:
        report["error"] = f"{len(failed)} test run(s) did not reach done"
        return report
    for name, runs in report["test"].items():
        report[name] = {
            m: {
                "mean": float(np.mean([r[m] for r in runs])),
                "min": float(np.min([r[m] for r in runs])),
                "max": float(np.max([r[m] for r in runs])),
            }
            for m in ("path", "trajectory")
        }
    report["table"] = str(learned)
    return report


def _text(entry: Mapping[str, Any]) -> str:
    if not entry["ok"]:
        return f"FAILED ({entry.get('final_state')}): {entry.get('error', '')[:120]}"
    return f"path {entry['path'] * 100:.2f} cm, trajectory {entry['trajectory'] * 100:.2f} cm"


def _markdown(reports: Sequence[Mapping[str, Any]], args: Mapping[str, Any]) -> str:
    lines = [
        f"Learned feedforward over {args['passes']} passes (learning seeds "
        f"{args['seeds'][0]}-{args['seeds'][-1]}), scored on HIL seeds "
        f"{', '.join(map(str, args['test_seeds']))} that no pass saw (network: "
        f"{args['faults']}): mean (min-max), cm",
        "",
        "| path | pass 0 path / trajectory | no table: path | learned: path | "
        "no table: trajectory | learned: trajectory |",
        "|---|---|---|---|---|---|",
    ]

    def cell(stat: Mapping[str, float]) -> str:
        return f"{stat['mean'] * 100:.2f} ({stat['min'] * 100:.2f}-{stat['max'] * 100:.2f})"

    for r in reports:
        first = r["passes"][0] if r["passes"] else {"ok": False}
        head = (
            f"{first['path'] * 100:.2f} / {first['trajectory'] * 100:.2f}"
            if first.get("ok")
            else "failed"
        )
        if "error" in r:
            lines.append(f"| {r['path']} | {head} | failed: {r['error'][:80]} | | | |")
            continue
        lines.append(
            f"| {r['path']} | {head} | {cell(r['none']['path'])} | {cell(r['learned']['path'])} "
            f"| {cell(r['none']['trajectory'])} | {cell(r['learned']['trajectory'])} |"
        )
    ok = [r for r in reports if "error" not in r]
    if ok:
        mean = {
            (name, m): float(np.mean([r[name][m]["mean"] for r in ok]))
            for name in ("none", "learned")
            for m in ("path", "trajectory")
        }
        lines += [
            "",
            f"Mean over {len(ok)} of {len(reports)} paths: path {mean['none', 'path'] * 100:.3f}"
            f" -> {mean['learned', 'path'] * 100:.3f} cm, trajectory "
            f"{mean['none', 'trajectory'] * 100:.3f} -> {mean['learned', 'trajectory'] * 100:.3f}"
            " cm (no table -> learned).",
        ]
    return "\n".join(lines)


def _bench_command(args: argparse.Namespace, settings: LearningSettings) -> int:
    spec = load_controller(args.controller, args.tuned_dir)
    paths = select_paths(args.path_set or (None if args.paths else "held_out"), args.paths)
    seeds = [args.seed + k for k in range(args.passes)]
    if set(seeds) & set(args.test_seeds):
        raise SystemExit(
            f"learn_pass.py: error: --test-seeds {args.test_seeds} overlap the learning seeds "
            f"{seeds[0]}-{seeds[-1]}: score on seeds no pass saw"
        )
    ctx = default_context()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    async def all_paths() -> list[dict[str, Any]]:
        limit = asyncio.Semaphore(max(1, args.jobs))
        return list(
            await asyncio.gather(
                *(
                    _bench_path(
                        spec,
                        p,
                        out,
                        args.passes,
                        seeds,
                        args.test_seeds,
                        settings,
                        ctx,
                        limit,
                        args.faults,
                    )
                    for p in paths
                )
            )
        )

    reports = asyncio.run(all_paths())
    meta = {
        "controller": spec.name,
        "controller_source": spec.source,
        "passes": args.passes,
        "seeds": seeds,
        "test_seeds": list(args.test_seeds),
        "faults": args.faults,
        "settings": asdict(settings),
        "command": sys.argv,
    }
    (out / "report.json").write_text(json.dumps({**meta, "paths": reports}, indent=1) + "\n")
    table = _markdown(reports, meta)
    (out / "table.md").write_text(table + "\n")
    print(table)
    failed = [r["path"] for r in reports if "error" in r]
    if failed:
        print(f"learn_pass.py: {len(failed)} path(s) failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="learn_pass.py",
        description="Learn a repeated task's feedforward from its passes "
        "(revnm.control.learning): update one pass's table from a real machine's telemetry, "
        "or run passes on the bench and score the learned tables on unseen HIL seeds.",
    )
    common = argparse.ArgumentParser(
        add_help=False, formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    defaults = LearningSettings()
    common.add_argument(
        "--gain",
        type=float,
        default=defaults.gain,
        help="learning gain as a fraction of the controller's kp",
    )
    common.add_argument(
        "--lead",
        type=float,
        default=defaults.lead,
        help="s: how far ahead of a table row its error is read",
    )
    common.add_argument(
        "--cutoff",
        type=float,
        default=defaults.cutoff,
        help="Hz: the zero-phase low pass on the table (what repeats)",
    )
    common.add_argument(
        "--along-weight",
        type=float,
        default=defaults.along_weight,
        help="0-1: share of the error along the path learned (across: all)",
    )
    common.add_argument("--limit", type=float, default=defaults.limit,
                        help="bound on the table's command (new tables)")  # fmt: skip
    sub = parser.add_subparsers(dest="command", required=True)
    up = sub.add_parser(
        "update", parents=[common], help="one pass on a machine",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )  # fmt: skip
    up.add_argument("--config", required=True, help="the daemon's config file (task, controller)")
    up.add_argument("--telemetry", required=True, help="the pass's telemetry CSV")
    up.add_argument(
        "--table", required=True, help="the table the pass ran with (created for pass 0 if missing)"
    )
    up.add_argument("--out", default=None, help="where the next table goes (none: over --table)")
    up.add_argument("--machine", default=None, help="override the config's machine")
    bench = sub.add_parser(
        "bench", parents=[common], help="passes on the bench (revnm-hil)",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )  # fmt: skip
    bench.add_argument(
        "--controller", default="hybrid_contour", help="tuned controller name or file"
    )
    bench.add_argument("--tuned-dir", type=Path, default=TUNED_DIR)
    bench.add_argument("--paths", nargs="+", default=None)
    bench.add_argument(
        "--path-set",
        default=None,
        help="tuning, held_out or all (neither this nor --paths: held_out)",
    )
    bench.add_argument("--passes", type=int, default=8, help="learning passes (pass 0: none)")
    bench.add_argument("--seed", type=int, default=0, help="HIL seed of pass 0 (then +1 each)")
    bench.add_argument("--test-seeds", type=int, nargs="+", default=[100, 101, 102])
    bench.add_argument(
        "--faults",
        choices=tuple(FAULTS),
        default="none",
        help="network condition of every pass and test run",
    )
    bench.add_argument("--jobs", type=int, default=1)
    bench.add_argument("--out", default="out/learning")  # fmt: skip
    args = parser.parse_args(argv)
    try:
        settings = LearningSettings(
            args.gain, args.lead, args.cutoff, args.along_weight, args.limit
        )
    except ValueError as exc:
        parser.error(str(exc))
    try:
        if args.command == "update":
            return _update_command(args, settings)
        if args.passes < 1:
            parser.error("--passes must be at least 1")
        return _bench_command(args, settings)
    except (ConfigError, ValueError, OSError) as exc:
        print(f"learn_pass.py: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
