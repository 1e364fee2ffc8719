"""Fair gain tuning: the same search, with the same budget, for every controller.

Search (identical for every controller; only the parameter box differs, see :data:`BOXES`):

1. evaluation 1: the controller's starting point, so tuning never ends worse than what was
   there: ``--start shipped`` (:data:`BASES`: the shipped gains for the two PD baselines, the
   hybrid's defaults) or ``--start tuned`` (each controller's current tuned configuration, a
   parameter it lacks from :data:`BASES`: a warm start, for all controllers alike);
2. evaluations 2-33: 32 scrambled Sobol points (``scipy.stats.qmc.Sobol``, seeded) over the
   box, mapped per parameter linearly or log-uniformly (gains: log scale);
3. the rest of the budget: coordinate refinement around the best point in the unit cube: for
   each parameter in turn try best +- step (clipped to the box; a point already run is not
   run again), keep any improvement; after a round without improvement the step halves
   (0.125, 0.0625, ...).

Objective (m): RMSE_path + RMSE_trajectory of eq 33 (:mod:`revnm_tools.evaluation`), the mean
over both circles of the paper (:data:`OBJECTIVE_PATHS`: the simulation circle, 2 laps, and the
experiment circle, 1 lap), lockstep pacing, nominal network, HIL seed 0. A run that
does not reach ``done`` (trip, fault, timeout, crash) or cannot be evaluated scores +inf; a
daemon or HIL that does not start stops the tuning (:class:`BenchError`): that is the bench's
fault (or a box outside what the configuration accepts), never the controller's; a run ended
by a tick overrun (the shared computer's scheduler) is rerun, at most twice
(:func:`revnm_tools.evaluation.run_one`), and still counts as one evaluation.

Writes ``daemon/revnm_daemon/configs/tuned/<controller>.yaml`` (the best controller section,
with a header naming the search, budget, seed, objective and date) and
``<controller>.json`` (every evaluation). ``revnm_tools.evaluation`` reads these files.

Usage: tools/tune_gains.py pd [--budget 60] [--seed 0] [--start shipped|tuned] [--jobs 1]
[--out-dir DIR]
"""

from __future__ import annotations

import argparse
import asyncio
import datetime as dt
import gc
import hashlib
import json
import math
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.stats import qmc

from revnm_daemon.config import DEFAULT_MODEL, model_file
from revnm_tools.closed_loop import SHIPPED
from revnm_tools.evaluation import MACHINE, PATHS, TUNED_DIR, ControllerSpec, RunResult, run_one

OBJECTIVE_PATHS: tuple[str, ...] = ("simulation_circle", "experiment_circle")
"""Both circles of the paper: tuned on the simulation circle alone, the PD gains went up until
the boom oscillated on the experiment circle (higher in the workspace, slower), 4-5 times the
path error of the shipped gains there. The line and the dig pass stay held out."""
SOBOL_POINTS = 32
"""A power of two (Sobol balance properties); the rest of the budget refines."""
FIRST_STEP = 0.125
"""Initial coordinate step, in unit-cube coordinates (1/8 of each parameter's range)."""


@dataclass(frozen=True)
class Param:
    """One tuned number: ``key`` is ``section.joint`` (``kp.boom``) or ``section.*`` (one value
    for every joint, e.g. shared backstepping gains); ``low``..``high`` in its unit."""

    key: str
    low: float
    high: float
    log: bool = True

    def value(self, x: float) -> float:
        """Map x in [0, 1] to the parameter (log-uniform for gains)."""
        if self.log:
            return float(math.exp(math.log(self.low) + x * math.log(self.high / self.low)))
        return float(self.low + x * (self.high - self.low))

    def unit(self, value: float) -> float:
        """Inverse of :meth:`value`, clipped to [0, 1]."""
        if self.log:
            x = math.log(value / self.low) / math.log(self.high / self.low)
        else:
            x = (value - self.low) / (self.high - self.low)
        return min(max(x, 0.0), 1.0)


# Boxes, chosen alike: each gain a decade or more around the shipped value (log scale), so the
# shipped point is inside, never on an edge; kp in u per rad, kd in u per rad/s (the valve
# command u spans [-1, 1]); scale: share of the dead zone compensated, 0 (none) to 1 (all, the
# controller's own bound); k1..k3 (hybrid backstepping, 1/s, > 0.5 by the controller's check):
# one value for both joints (the same per-joint freedom would triple the hybrid's dimension);
# the hybrid's smoothing_time (s, low-pass on the inversion), inversion_share (0..1) and
# preview (s, how far ahead the feedforward reads the reference) are one number each. The
# hybrid has 12 parameters against 6 and 4 with the same budget: the search is, if anything,
# harder on it.
_PD = [
    Param("kp.boom", 4.0, 100.0),
    Param("kp.arm", 3.0, 75.0),
    Param("kd.boom", 0.02, 2.0),
    Param("kd.arm", 0.01, 1.0),
]
_SCALE = [Param("scale.boom", 0.0, 1.0, log=False), Param("scale.arm", 0.0, 1.0, log=False)]
BOXES: dict[str, list[Param]] = {
    "pd": _PD,
    "pd_compensated": _PD + _SCALE,
    "hybrid": _PD
    + _SCALE
    + [Param(f"k{i}.*", 0.6, 5.0) for i in (1, 2, 3)]
    + [Param("smoothing_time", 0.0, 0.4, log=False), Param("inversion_share", 0.0, 1.0, log=False)]
    + [Param("preview", 0.0, 0.2, log=False)],
}
"""Search box per controller kind (see the comment above)."""


def _shipped_controller() -> dict[str, Any]:
    return yaml.safe_load(SHIPPED.read_text())["control"]["controller"]


def _bases() -> dict[str, dict[str, Any]]:
    shipped = _shipped_controller()
    pd = {"kind": "pd", "kp": shipped["kp"], "kd": shipped["kd"]}
    comp = dict(pd, kind="pd_compensated", scale=shipped.get("scale", {"boom": 1.0, "arm": 1.0}))
    hybrid = dict(
        comp,
        kind="hybrid",
        smoothing_time=0.1,
        inversion_share=1.0,
        preview=0.0,
        **{f"k{i}": {"boom": 0.7, "arm": 0.7} for i in (1, 2, 3)},
    )
    return {"pd": pd, "pd_compensated": comp, "hybrid": hybrid}


BASES: dict[str, dict[str, Any]] = _bases()
"""Starting points (evaluation 1): the shipped gains; hybrid: them plus k1 = k2 = k3 = 0.7 /s
(the controller's default), smoothing 0.1 s, the whole inversion, no preview."""


def starting_point(kind: str, start: str, out_dir: Path = TUNED_DIR) -> dict[str, Any]:
    """Evaluation 1's controller section: :data:`BASES` (``shipped``) or the tuned file in
    ``out_dir`` over it (``tuned``; a key the file lacks keeps its BASES value)."""
    if start == "shipped":
        return BASES[kind]
    path = out_dir / f"{kind}.yaml"
    try:
        tuned = yaml.safe_load(path.read_text())["controller"]
    except (OSError, KeyError, TypeError) as exc:
        raise BenchError(f"--start tuned: no tuned {kind} configuration in {path}: {exc}") from None
    return {**BASES[kind], **tuned}


JOINTS = ("boom", "arm")


def controller_section(kind: str, params: Sequence[Param], x: Sequence[float]) -> dict[str, Any]:
    """The daemon's ``control.controller`` section for unit-cube point ``x``."""
    section: dict[str, Any] = {"kind": kind}
    for p, xi in zip(params, x, strict=True):
        value = round(p.value(float(xi)), 6)
        if "." not in p.key:  # one number for the controller
            section[p.key] = value
            continue
        name, joint = p.key.split(".")
        joints = JOINTS if joint == "*" else (joint,)
        section.setdefault(name, {}).update(dict.fromkeys(joints, value))
    return section


def unit_point(params: Sequence[Param], section: Mapping[str, Any]) -> np.ndarray:
    """Unit-cube coordinates of a controller section (a joint of a shared key: the boom's)."""
    out = []
    for p in params:
        if "." not in p.key:
            out.append(p.unit(float(section[p.key])))
            continue
        name, joint = p.key.split(".")
        out.append(p.unit(float(section[name]["boom" if joint == "*" else joint])))
    return np.array(out)


class BenchError(RuntimeError):
    """A process of the bench did not start (broken install, or a parameter the daemon's
    configuration rejects): the tuning stops instead of scoring it as the controller's."""


Objective = Callable[[list[np.ndarray]], list[dict[str, Any]]]


def search(
    objective: Objective, dim: int, budget: int, seed: int, base: np.ndarray | None
) -> list[dict[str, Any]]:
    """The documented search (module doc) over [0, 1]^dim; returns every evaluation in order.

    ``objective`` takes a batch of points (so a batch may run in parallel) and returns one
    dict per point with at least ``score`` (inf for a failed run).
    """
    log: list[dict[str, Any]] = []

    def run(points: list[np.ndarray], phase: str) -> None:
        points = points[: budget - len(log)]
        for x, r in zip(points, objective(points), strict=True):
            log.append({"phase": phase, "x": [float(v) for v in x], **r})

    if base is not None:
        run([np.asarray(base, float)], "base")
    sobol = qmc.Sobol(d=dim, scramble=True, seed=seed).random(SOBOL_POINTS)
    run(list(sobol), "sobol")
    step = FIRST_STEP
    while len(log) < budget:
        before = min(e["score"] for e in log)
        if not math.isfinite(before):
            break  # nothing finished: nothing to refine around
        for k in range(dim):
            if len(log) >= budget:
                break
            best = np.array(min(log, key=lambda e: e["score"])["x"])
            candidates = []
            for sign in (1.0, -1.0):
                x = best.copy()
                x[k] = min(max(x[k] + sign * step, 0.0), 1.0)
                seen = any(np.allclose(x, e["x"], rtol=0.0, atol=1e-9) for e in log)
                if x[k] != best[k] and not seen:  # a point already run costs no budget
                    candidates.append(x)
            run(candidates, f"refine step {step:g}")
        if min(e["score"] for e in log) >= before:
            step /= 2  # a round without improvement: look closer
    return log


def _run_entry(r: RunResult) -> dict[str, Any]:
    return {"ok": r.ok, "error": r.error, "attempts": r.attempts,
            "path": r.metrics.get("path"), "trajectory": r.metrics.get("trajectory")}  # fmt: skip


def make_objective(
    kind: str,
    params: Sequence[Param],
    folder: Path,
    jobs: int,
    daemon: Mapping[str, Any],
    loop: asyncio.AbstractEventLoop,
    repeats: int = 1,
) -> Objective:
    """Closed-loop objective (m): the mean over :data:`OBJECTIVE_PATHS` of RMSE_path +
    RMSE_trajectory; inf when any of the runs fails. ``repeats`` > 1 runs every path with HIL
    seeds 0 .. repeats-1 and averages (robust against a limit cycle that starts in one run
    and not in another).

    Batches run on ``loop`` (one loop for the whole search: subprocess transports must not
    outlive the loop that made them)."""
    counter = [0]

    async def batch(points: list[np.ndarray]) -> list[dict[str, Any]]:
        limit = asyncio.Semaphore(max(1, jobs))

        async def one(x: np.ndarray) -> dict[str, Any]:
            async with limit:
                counter[0] += 1
                n = counter[0]
                section = controller_section(kind, params, x)
                spec = ControllerSpec(f"{kind}-{n}", section, daemon)
                runs = {}
                wanted = [(name, seed) for seed in range(repeats) for name in OBJECTIVE_PATHS]
                for name, seed in wanted:
                    key = name if repeats == 1 else f"{name}@seed{seed}"
                    r = await run_one(spec, name, PATHS[name], folder / f"{n:03d}-{key}", seed=seed)
                    if r.startup_failed:  # a broken bench or an invalid box: never score it
                        raise BenchError(f"evaluation {n}: {r.error}")
                    runs[key] = r
                    if not r.ok:
                        break  # already inf: save the rest of the runs
            ok = all(r.ok for r in runs.values()) and len(runs) == len(wanted)
            mean = {
                k: float(np.mean([r.metrics[k] for r in runs.values()])) if ok else None
                for k in ("path", "trajectory")
            }
            score = mean["path"] + mean["trajectory"] if ok else math.inf
            error = next((f"{r.path}: {r.error}" for r in runs.values() if not r.ok), None)
            text = (f"path {mean['path'] * 100:5.2f} traj {mean['trajectory'] * 100:5.2f} cm"
                    if ok else (error or "")[:110])  # fmt: skip
            wall = sum(r.wall_s for r in runs.values())
            print(f"  {n:3d} {wall:5.1f} s  score {score * 100:7.2f} cm  {text}", flush=True)
            return {
                "n": n,
                "controller": section,
                "score": score,
                "path": mean["path"],
                "trajectory": mean["trajectory"],
                "per_path": {k: _run_entry(r) for k, r in runs.items()},
                "error": error,
                "wall_s": round(wall, 2),
            }

        return list(await asyncio.gather(*(one(x) for x in points)))

    return lambda points: loop.run_until_complete(batch(points))


def _header(
    kind: str,
    budget: int,
    seed: int,
    best: dict[str, Any],
    wall: float,
    repeats: int = 1,
    start: str = "shipped",
) -> str:
    box = ", ".join(
        f"{p.key} [{p.low:g}, {p.high:g}]{' log' if p.log else ''}" for p in BOXES[kind]
    )
    return (
        f"# Tuned {kind} controller (revnm_tools.tuning; rerun: tools/tune_gains.py {kind} "
        f"--budget {budget} --seed {seed}"
        f"{f' --repeats {repeats}' if repeats > 1 else ''}"
        f"{' --start tuned' if start == 'tuned' else ''}).\n"
        f"# Search: the starting point ({start}), {SOBOL_POINTS} scrambled Sobol points "
        f"(seed {seed}), "
        f"then coordinate refinement (step {FIRST_STEP:g}, halving); the same for every "
        "controller.\n"
        f"# Budget: {budget} closed-loop evaluations. Box: {box}.\n"
        "# Objective: RMSE_path + RMSE_trajectory (eq 33, m), mean over the paths "
        f"{', '.join(OBJECTIVE_PATHS)}; lockstep, nominal network, HIL seed 0; a run not "
        "reaching done counts +inf (tick overruns rerun, at most twice).\n"
        f"# Best: evaluation {best['n']}, mean path {best['path'] * 100:.2f} cm, mean trajectory "
        f"{best['trajectory'] * 100:.2f} cm. Date: {dt.date.today().isoformat()}; wall time "
        f"{wall / 60:.1f} min. Log: {kind}.json\n"
    )


def _model_sha256(daemon: Mapping[str, Any]) -> str | None:
    """sha256 of the model file the hybrid runs were made with: gains belong to a model."""
    path = model_file(daemon.get("model", DEFAULT_MODEL), MACHINE)
    return hashlib.sha256(path.read_bytes()).hexdigest() if path is not None else None


def tune(
    kind: str,
    *,
    budget: int = 60,
    seed: int = 0,
    jobs: int = 1,
    repeats: int = 1,
    out_dir: Path = TUNED_DIR,
    work: Path | None = None,
    daemon: Mapping[str, Any] | None = None,
    start: str = "shipped",
) -> dict[str, Any]:
    """Tune ``kind`` from ``start`` (:func:`starting_point`); writes ``<out_dir>/<kind>.yaml``
    and ``.json``; returns the best entry."""
    params = BOXES[kind]
    work = work or Path(tempfile.mkdtemp(prefix=f"revnm-tune-{kind}-"))
    daemon = dict(daemon or {})
    started = time.monotonic()
    start_point = starting_point(kind, start, out_dir)
    base = unit_point(params, start_point)
    loop = asyncio.new_event_loop()
    try:
        objective = make_objective(kind, params, work, jobs, daemon, loop, repeats)
        log = search(objective, len(params), budget, seed, base)
    finally:
        gc.collect()  # finalise the sessions' transports while their loop is open
        loop.close()
    wall = time.monotonic() - started
    best = min(log, key=lambda e: e["score"])
    if not math.isfinite(best["score"]):
        raise RuntimeError(f"no {kind} run reached done: nothing written (see {work})")
    out_dir.mkdir(parents=True, exist_ok=True)
    model = _model_sha256(daemon) if kind == "hybrid" else None
    body = {
        "name": kind,
        "controller": best["controller"],
        "daemon": daemon,
        "tuning": {
            "objective_m": round(best["score"], 5),
            "path_m": round(best["path"], 5),
            "trajectory_m": round(best["trajectory"], 5),
            "evaluation": best["n"],
            "budget": budget,
            "seed": seed,
            "repeats": repeats,
            "start": start,
            **({"model_sha256": model} if model else {}),
        },
    }
    text = _header(kind, budget, seed, best, wall, repeats, start) + yaml.safe_dump(
        body, sort_keys=False
    )
    (out_dir / f"{kind}.yaml").write_text(text)
    record = {
        "kind": kind,
        "created": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "command": " ".join(sys.argv),
        "budget": budget,
        "seed": seed,
        "repeats": repeats,
        "objective": "mean over objective_paths of RMSE_path + RMSE_trajectory, m; lockstep, "
        "nominal network, HIL seed 0",
        "objective_paths": list(OBJECTIVE_PATHS),
        "box": [vars(p) for p in params],
        "start": start,
        "model_sha256": model,
        "base": start_point,
        "wall_s": round(wall, 1),
        "best": best,
        "evaluations": log,
    }
    (out_dir / f"{kind}.json").write_text(json.dumps(record, indent=2, default=str))
    return best


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("controllers", nargs="+", choices=list(BOXES))
    parser.add_argument("--budget", type=int, default=60, help="closed-loop evaluations each")
    parser.add_argument("--seed", type=int, default=0, help="Sobol scrambling seed")
    parser.add_argument("--jobs", type=int, default=1, help="sessions at once (2 cores: 1-2)")
    parser.add_argument(
        "--repeats", type=int, default=1, help="runs per path (HIL seeds 0..N-1), averaged"
    )
    parser.add_argument(
        "--start", choices=("shipped", "tuned"), default="shipped",
        help="evaluation 1: the shipped gains, or each controller's tuned file (warm start)",
    )  # fmt: skip
    parser.add_argument("--out-dir", type=Path, default=TUNED_DIR)
    parser.add_argument("--work", type=Path, default=None, help="folder for the runs")
    parser.add_argument(
        "--daemon", default="{}", help="top-level daemon overrides as YAML: '{model: x.onnx}'"
    )
    args = parser.parse_args(argv)
    daemon = yaml.safe_load(args.daemon) or {}
    for kind in args.controllers:
        print(f"tuning {kind}: budget {args.budget}, seed {args.seed}", flush=True)
        work = args.work / kind if args.work else None
        best = tune(kind, budget=args.budget, seed=args.seed, jobs=args.jobs, repeats=args.repeats,
                    out_dir=args.out_dir, work=work, daemon=daemon, start=args.start)  # fmt: skip
        print(f"{kind}: best {best['score'] * 100:.2f} cm -> {args.out_dir / (kind + '.yaml')}")
        print(f"  {best['controller']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
