"""Closed-loop data collection through the daemon's telemetry (issue 5, "Data").

The paper's excavator data: "motion data are collected by making the robotic arm track
randomly given cubic spline curves in the workspace with a manufacturer-provided PD
controller ... about 0.3 million time steps, 4.2 hours". Here each *session* is one
``revnm-hil`` (lockstep pacing) and one ``revnm-daemon`` running the ``pd`` controller on one
long random ``joint_spline`` task (:func:`random_spline_task`); the daemon's telemetry CSV is
what is kept, because that is all a real machine gives (:mod:`revnm_tools.dataset`).

Task distribution (:class:`SplineDistribution`, one draw per session from its own seed)
---------------------------------------------------------------------------------------
Waypoints of a clamped cubic spline per joint, ``gap`` ~ U(min_gap, max_gap) s apart:

* the first waypoint (where the HIL starts the machine) is uniform in the *box*: the soft
  joint limits shrunk by ``margin`` rad at each end;
* each later waypoint is a *hold* (the same angles as the previous one) with probability
  ``hold_probability``, otherwise a *move*: every joint heads for its own goal, uniform in
  the box and redrawn once reached, at its own speed fraction f ~ U(min_speed_fraction, 1)
  (redrawn with the goal): a joint steps by at most f * max_rate * gap towards its goal.
  Goals uniform in the box make the joints sweep the whole range; the speed fractions and
  holds cover rest, slow and fast motion independently per joint. (A spline piece that
  starts or stops peaks at about 1.5 times its mean speed; the repair below takes that out.)

Then the spline is repaired until it honours the bounds (sampled at the knots and 9 points
inside each piece): a piece whose peak rate exceeds ``max_rate`` or whose peak acceleration
exceeds ``max_accel`` is stretched in time; a piece that leaves the box shrunk by
``margin / 2`` (spline overshoot near the limits) has its two knots pulled inwards. The
result is checked by :func:`revnm.control.trajectory.task_from_config`, the daemon's own check.
The defaults fit the emulated 39 t machine (full speed about 0.19 rad/s boom, 0.5 rad/s arm,
see :class:`revnm.control.trajectory.ApproachLimits`); a new machine needs its own.

Collection folder
-----------------
``telemetry-<session>.csv`` (moved there only once the session ended), ``daemon-<session>.yaml``
(the configuration it ran, task included) and ``manifest.json`` (settings, per-session
seeds, simulated seconds, rows, segments and rows kept by
:meth:`revnm_tools.dataset.Recording.from_telemetry`, faults, wall time). A rerun with the
same settings skips the sessions whose CSV exists (resumable); other settings are refused.

Faults: a latched supervisor fault (a tick overrun on a loaded computer, a sensor check) is
acknowledged the way an operator does it, by releasing and re-pressing the operator enable
(HIL control socket); the daemon re-arms and resumes the task where it stopped. At most
``MAX_FAULTS`` per session, then the session ends with the data so far.

A real machine has no HIL: :func:`write_configs` (``--write-configs DIR``) writes the same
sessions as daemon configurations to run one after another with ``revnm-daemon --config``;
their telemetry lands in DIR, where :func:`load_collection` reads it.

Usage: ``tools/collect_closed_loop.py --out data/closed-loop --hours 4.2 --seed 0
--session-minutes 10 --jobs 1`` (``--help`` for the rest).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from revnm.control.trajectory import ClampedCubicSpline, Trajectory, task_from_config
from revnm.kinematics import Kinematics
from revnm.machine import DEFAULT_MACHINE, is_machine_path, load_machine
from revnm_tools.closed_loop import SHIPPED, ClosedLoopSession
from revnm_tools.dataset import Recording

__all__ = [
    "MANIFEST",
    "SplineDistribution",
    "collect",
    "load_collection",
    "main",
    "random_spline_task",
    "session_seeds",
    "shipped_pd_gains",
    "task_trajectory",
    "write_configs",
]

MANIFEST = "manifest.json"
MAX_FAULTS = 5
"""Latched faults acknowledged per session before it is given up."""
_INTERIOR = np.linspace(0.0, 1.0, 11)[1:-1]  # sample points inside each piece, as fractions
FORMAT_VERSION = 1


@dataclass(frozen=True)
class SplineDistribution:
    """The random spline tasks (module docstring). Per-joint tuples in the machine's joint order.

    max_rate: rad/s; max_accel: rad/s^2; margin: rad inside the soft joint limits; min_gap,
    max_gap: s between waypoints; hold_probability: share of waypoints that hold;
    min_speed_fraction: slowest move as a share of max_rate.
    """

    max_rate: tuple[float, ...] = (0.15, 0.40)
    max_accel: tuple[float, ...] = (0.25, 0.80)
    margin: float = 0.05
    min_gap: float = 1.5
    max_gap: float = 5.0
    hold_probability: float = 0.15
    min_speed_fraction: float = 0.05

    def __post_init__(self) -> None:
        if len(self.max_rate) != len(self.max_accel):
            raise ValueError("max_rate and max_accel need one value per joint")
        if min(self.max_rate) <= 0.0 or min(self.max_accel) <= 0.0:
            raise ValueError("max_rate and max_accel must be > 0")
        if not 0.0 < self.min_gap <= self.max_gap:
            raise ValueError("need 0 < min_gap <= max_gap")
        if not 0.0 <= self.hold_probability < 1.0 or not 0.0 < self.min_speed_fraction <= 1.0:
            raise ValueError("hold_probability in [0, 1), min_speed_fraction in (0, 1]")


def _default_kinematics() -> tuple[Kinematics, tuple[str, ...]]:
    machine = load_machine()
    return Kinematics.from_machine(machine), tuple(machine.joint_names)


def box(kin: Kinematics, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """(low, high), rad: the soft joint limits shrunk by ``margin`` rad at each end."""
    lo, hi = kin.soft_joint_limits()
    if np.any(hi - lo <= 2.0 * margin):
        raise ValueError(f"margin {margin} rad leaves no room inside the soft limits")
    return lo + margin, hi - margin


def _draw_waypoints(
    rng: np.random.Generator, duration: float, lo: np.ndarray, hi: np.ndarray,
    dist: SplineDistribution,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """(times (K,) s, angles (K, J) rad) before repair (module docstring)."""
    n = lo.size
    rate = np.asarray(dist.max_rate, float)
    q = rng.uniform(lo, hi)
    goal, fraction = q.copy(), np.ones(n)
    times, points, t = [0.0], [q.copy()], 0.0
    while t < duration - 1e-9:
        gap = rng.uniform(dist.min_gap, dist.max_gap)
        if t + gap > duration - dist.min_gap:  # the last piece takes what is left
            gap = duration - t
        hold = rng.random() < dist.hold_probability
        reached = np.abs(goal - q) < 1e-9
        # draw for every joint each time (used or not), so one joint's goals never shift
        # the other's random stream
        new_goal = rng.uniform(lo, hi)
        new_fraction = rng.uniform(dist.min_speed_fraction, 1.0, n)
        goal = np.where(reached, new_goal, goal)
        fraction = np.where(reached, new_fraction, fraction)
        if not hold:
            step = fraction * rate * gap
            q = q + np.clip(goal - q, -step, step)
            q = np.where(np.abs(goal - q) < 1e-9, goal, q)
        t += gap
        times.append(t)
        points.append(q.copy())
    return np.array(times), np.array(points)


def _piece_extremes(spline: ClampedCubicSpline) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per piece and joint (K-1, J): peak |rate| (rad/s), peak |acceleration| (rad/s^2) and
    the lowest and highest angle (rad, stacked as (2, K-1, J)), sampled at the knots and 9
    interior points (rate is quadratic and acceleration linear on a piece: near exact)."""
    t = spline.times
    frac = np.concatenate([[0.0], _INTERIOR, [1.0]])
    sample = t[:-1, None] + np.diff(t)[:, None] * frac[None, :]  # (K-1, S)
    k, s = sample.shape
    q = np.empty((k, s, spline.values.shape[1]))
    qd, qdd = np.empty_like(q), np.empty_like(q)
    for i in range(k):
        for m in range(s):
            # the end knot of a piece evaluates with the next piece's polynomial (the spline
            # is C2, so only rounding differs); at the very end the spline is at rest
            tm = float(sample[i, m]) if m < s - 1 else float(t[i + 1]) - 1e-9
            q[i, m], qd[i, m], qdd[i, m], _ = spline.evaluate(tm)
    return (
        np.abs(qd).max(axis=1),
        np.abs(qdd).max(axis=1),
        np.stack([q.min(axis=1), q.max(axis=1)]),
    )


def _repair(
    times: np.ndarray, points: np.ndarray, lo: np.ndarray, hi: np.ndarray,
    dist: SplineDistribution, max_iterations: int = 200,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Stretch pieces and pull knots inwards until the spline honours the bounds."""
    rate = np.asarray(dist.max_rate, float)
    accel = np.asarray(dist.max_accel, float)
    inner_lo, inner_hi = lo - 0.5 * dist.margin, hi + 0.5 * dist.margin  # overshoot allowance
    gaps, points = np.diff(times), points.copy()
    for _ in range(max_iterations):
        spline = ClampedCubicSpline(np.concatenate([[0.0], np.cumsum(gaps)]), points)
        peak_rate, peak_accel, (q_min, q_max) = _piece_extremes(spline)
        below, above = inner_lo - q_min, q_max - inner_hi  # (K-1, J), > 0: outside
        # stretching by r scales rates by 1/r and accelerations by 1/r^2
        ratio = np.maximum(peak_rate / rate, np.sqrt(peak_accel / accel)).max(axis=1)
        outside = (below > 0.0) | (above > 0.0)
        if np.all(ratio <= 1.0) and not outside.any():
            return spline.times, points
        stretch = ratio > 1.0
        gaps[stretch] *= np.minimum(ratio[stretch], 1.5) * 1.02
        for i, j in zip(*np.nonzero(outside), strict=True):
            # pull both knots of the piece inwards by the excess (+ 10 %), inside the box
            shift = 1.1 * max(below[i, j], 0.0) - 1.1 * max(above[i, j], 0.0)
            for knot in (i, i + 1):
                points[knot, j] = np.clip(points[knot, j] + shift, lo[j], hi[j])
    raise ValueError(f"could not repair the spline in {max_iterations} iterations")


def random_spline_task(
    duration: float,
    seed: int | np.random.SeedSequence,
    distribution: SplineDistribution = SplineDistribution(),
    *,
    kin: Kinematics | None = None,
    joint_names: tuple[str, ...] | None = None,
) -> dict[str, Any]:
    """A random ``joint_spline`` task config of about ``duration`` s (repairs may lengthen it):
    ``{"kind": "joint_spline", "waypoints": [{"t": s, "q": {joint: rad}}, ...]}``.

    Deterministic in ``seed``; checked with :func:`task_from_config` (raises ConfigError if
    it were rejected). Distribution: module docstring. Not real-time (about a second for
    10 minutes, most of it in the final check).
    """
    if kin is None or joint_names is None:
        kin, joint_names = _default_kinematics()
    if len(distribution.max_rate) != len(joint_names):
        raise ValueError(f"the distribution has limits for {len(distribution.max_rate)} joints")
    if duration < distribution.min_gap:
        raise ValueError(f"duration {duration} s is shorter than min_gap {distribution.min_gap}")
    lo, hi = box(kin, distribution.margin)
    rng = np.random.default_rng(seed)
    times, points = _draw_waypoints(rng, duration, lo, hi, distribution)
    times, points = _repair(times, points, lo, hi, distribution)
    config = {
        "kind": "joint_spline",
        "waypoints": [
            {"t": round(float(t), 4), "q": dict(zip(joint_names, q.tolist(), strict=True))}
            for t, q in zip(times, np.round(points, 5), strict=True)
        ],
    }  # fmt: skip
    task_from_config(config, kin, joint_names, source=f"<random spline, seed {seed}>")
    return config


def task_trajectory(config: Mapping[str, Any]) -> Trajectory:
    """The trajectory of a task config (default machine), e.g. to plot or sample it."""
    kin, names = _default_kinematics()
    return task_from_config(config, kin, names)


# --------------------------------------------------------------------------- sessions


def shipped_pd_gains() -> dict[str, Any]:
    """The manufacturer baseline: controller kind ``pd`` with the shipped kp, kd (daemon.yaml)."""
    shipped = yaml.safe_load(SHIPPED.read_text())["control"]["controller"]
    return {"kind": "pd", "kp": dict(shipped["kp"]), "kd": dict(shipped["kd"])}


def session_seeds(seed: int, index: int) -> dict[str, int]:
    """The task seed and the HIL seed (sensor noise, faults) of session ``index``: independent
    streams of ``SeedSequence([seed, index])``, so sessions differ and reruns agree."""
    task, hil = np.random.SeedSequence([seed, index]).generate_state(2, np.uint32)
    return {"task": int(task), "hil": int(hil)}


def _plan(hours: float, session_seconds: float) -> list[float]:
    """Simulated task seconds of each session: full sessions, the last one takes the rest (a
    rest shorter than 20 s joins the previous session)."""
    total = hours * 3600.0
    if total <= 0.0 or session_seconds <= 0.0:
        raise ValueError("hours and session length must be > 0")
    n = max(1, math.ceil(total / session_seconds - 1e-6))  # hours * 3600 rounds
    plan = [session_seconds] * (n - 1) + [total - (n - 1) * session_seconds]
    if n > 1 and plan[-1] < 20.0:
        rest = plan.pop()
        plan[-1] += rest
    return plan


def _telemetry_stats(path: Path) -> dict[str, Any]:
    """Rows, states, simulated span and what :meth:`Recording.from_telemetry` keeps."""
    with open(path, encoding="utf-8") as f:
        header = f.readline().rstrip("\r\n").split(",")
    col = {name: i for i, name in enumerate(header)}
    t = np.genfromtxt(path, delimiter=",", skip_header=1, usecols=[col["t"]], ndmin=1)
    states = np.genfromtxt(
        path, delimiter=",", skip_header=1, usecols=[col["state"]], dtype=str,
        encoding="utf-8", ndmin=1,
    )  # fmt: skip
    recs = Recording.from_telemetry(path)
    kept = sum(len(r) for r in recs)
    finite = t[np.isfinite(t)]
    names, counts = np.unique(states, return_counts=True)
    return {
        "rows": int(t.size),
        "rows_by_state": {str(k): int(v) for k, v in zip(names, counts, strict=True)},
        "simulated_seconds": float(finite[-1] - finite[0]) if finite.size > 1 else 0.0,
        "segments": len(recs),
        "rows_kept": int(kept),
        "segment_seconds": [round(r.duration, 2) for r in recs],
    }


async def _run_session(
    out: Path,
    index: int,
    seeds: dict[str, int],
    duration: float,
    controller: Mapping[str, Any],
    dist: SplineDistribution,
    advance: Callable[[float], None],
    timeout: float | None,
) -> dict[str, Any]:
    """One daemon + HIL pair on one random spline task; its CSV moved into ``out`` at the end.

    ``advance(s)`` is told the progress in planned simulated s (``duration`` in all)."""
    wall0 = time.monotonic()
    task = random_spline_task(duration, seeds["task"], dist)
    start = task["waypoints"][0]["q"]
    initial = ",".join(f"{name}={value}" for name, value in start.items())
    task_seconds = task["waypoints"][-1]["t"]
    scale = duration / task_seconds  # progress in planned s (repairs lengthen the task)
    faults: list[str] = []
    ended = "done"
    with tempfile.TemporaryDirectory(dir=out, prefix=f".session-{index:03d}-") as tmp:
        session = ClosedLoopSession(
            Path(tmp),
            hil_args=("--seed", str(seeds["hil"]), "--initial-q", initial),
            task=task,
            controller=dict(controller),
        )
        limit = timeout if timeout is not None else 120.0 + 3.0 * task_seconds
        async with session:
            daemon = session.daemons[0]
            shown, acknowledged, polls = 0.0, 0, 0
            status: dict[str, Any] = {}
            deadline = time.monotonic() + limit
            # poll often: in lockstep 0.05 s of wall time is about 1 s of simulated time, and
            # every simulated second after "done" is a telemetry row nobody keeps
            while not any(e.get("state") == "done" for e in daemon.events("supervisor")):
                if daemon.proc.returncode is not None:
                    raise RuntimeError(f"session {index}: daemon exited: {daemon.stderr_text()}")
                latched = [e for e in daemon.events("supervisor") if e.get("state") == "fault"]
                if len(latched) > acknowledged:
                    last = latched[-1]
                    faults.append(f"{last.get('reason')}: {last.get('detail')}")
                    acknowledged = len(latched)
                    if len(faults) > MAX_FAULTS:
                        ended = f"gave up after {MAX_FAULTS} faults"
                        break
                    # the operator's acknowledgement: release, then press the enable again
                    await session.hil.control({"cmd": "set", "operator_enable": False})
                    await asyncio.sleep(0.2)
                    await session.hil.control({"cmd": "set", "operator_enable": True})
                if time.monotonic() > deadline:
                    ended = f"timeout after {limit:.0f} s wall"
                    break
                if polls % 10 == 0:
                    status = await session.hil.control({"cmd": "status"})
                    sim = min(float(status.get("sim_time", shown)), task_seconds)
                    advance((sim - shown) * scale)
                    shown = sim
                polls += 1
                await asyncio.sleep(0.05)
            status = await session.hil.control({"cmd": "status"})
        advance((task_seconds - shown) * scale)
        if any(code != 0 for code in session.exit_codes):
            raise RuntimeError(f"session {index}: exit codes {session.exit_codes}")
        csv = out / f"telemetry-{index:03d}.csv"
        shutil.copyfile(session.config, out / f"daemon-{index:03d}.yaml")
        # the CSV appears only complete: its existence is what a resumed run skips on
        os.replace(session.telemetry(), csv)
    counters = {k: status.get(k) for k in ("lockstep_timeouts", "dropped", "overruns")}
    return {
        "index": index,
        "csv": csv.name,
        "seeds": seeds,
        "task_seconds": task_seconds,
        "waypoints": len(task["waypoints"]),
        "ended": ended,
        "faults": faults,
        "hil_counters": counters,
        "wall_seconds": round(time.monotonic() - wall0, 2),
        **_telemetry_stats(csv),
    }


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, path)


def collect(
    out_dir: str | Path,
    hours: float,
    seed: int = 0,
    *,
    session_seconds: float = 600.0,
    jobs: int = 1,
    controller: Mapping[str, Any] | None = None,
    distribution: SplineDistribution = SplineDistribution(),
    progress: bool = True,
    session_timeout: float | None = None,
) -> dict[str, Any]:
    """Collect ``hours`` of simulated closed-loop telemetry into ``out_dir``; return the manifest.

    Sessions of ``session_seconds`` simulated s each (module docstring), ``jobs`` at a time
    (each is two processes; the default 1 suits a 2-core computer). ``controller``: the
    daemon's controller section (default :func:`shipped_pd_gains`). Resumable: sessions whose
    CSV is in ``out_dir`` are skipped; a manifest with other settings is refused.
    ``session_timeout``: wall s per session (default 120 + 3 x its simulated s).
    """
    from tqdm import tqdm  # noqa: PLC0415 (only the collection shows progress)

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    controller = dict(controller) if controller is not None else shipped_pd_gains()
    plan = _plan(hours, session_seconds)
    settings = {
        "format_version": FORMAT_VERSION,
        "hours": hours,
        "seed": seed,
        "session_seconds": session_seconds,
        "controller": controller,
        "distribution": asdict(distribution),
    }
    manifest_path = out / MANIFEST
    previous: dict[str, Any] = {}
    if manifest_path.exists():
        previous = json.loads(manifest_path.read_text())
        if previous.get("settings") != json.loads(json.dumps(settings)):
            raise ValueError(
                f"{manifest_path} was collected with other settings "
                f"{previous.get('settings')}; use another folder"
            )
    sessions: dict[int, dict[str, Any]] = {int(s["index"]): s for s in previous.get("sessions", [])}
    todo = []
    for index, seconds in enumerate(plan):
        csv = out / f"telemetry-{index:03d}.csv"
        if csv.exists():
            if index not in sessions:  # the CSV landed, the manifest update did not
                sessions[index] = {"index": index, "csv": csv.name,
                                   "seeds": session_seeds(seed, index), "wall_seconds": None,
                                   **_telemetry_stats(csv)}  # fmt: skip
        else:
            todo.append((index, seconds))
    wall0 = time.monotonic()
    bar = tqdm(
        total=round(sum(plan)),
        initial=round(sum(s for i, s in enumerate(plan) if i in sessions)),
        unit="sim s",
        bar_format="{l_bar}{bar}| {n:.0f}/{total_fmt} sim s [{elapsed}<{remaining}]",
        disable=not progress,
    )

    def manifest() -> dict[str, Any]:
        done = [sessions[i] for i in sorted(sessions)]
        rows = sum(s["rows"] for s in done)
        kept = sum(s["rows_kept"] for s in done)
        return {
            "settings": settings,
            "complete": len(done) == len(plan),
            "sessions_planned": len(plan),
            "sessions": done,
            "totals": {
                "simulated_seconds": round(sum(s["simulated_seconds"] for s in done), 2),
                "rows": rows,
                "rows_kept": kept,
                "kept_share": kept / rows if rows else 0.0,
                "segments": sum(s["segments"] for s in done),
                "faults": sum(len(s.get("faults", [])) for s in done),
                "wall_seconds_this_run": round(time.monotonic() - wall0, 1),
                "wall_seconds_sessions": round(sum(s["wall_seconds"] or 0.0 for s in done), 1),
            },
        }

    async def run_all() -> None:
        gate = asyncio.Semaphore(max(1, jobs))

        async def one(index: int, seconds: float) -> None:
            async with gate:
                result = await _run_session(
                    out, index, session_seeds(seed, index), seconds, controller,
                    distribution, lambda dt: bar.update(max(dt, 0.0)), session_timeout,
                )  # fmt: skip
                sessions[index] = result
                _write_json(manifest_path, manifest())

        await asyncio.gather(*(one(i, s) for i, s in todo))

    try:
        asyncio.run(run_all())
    finally:
        bar.close()
        _write_json(manifest_path, manifest())
    return manifest()


def load_collection(folder: str | Path, **from_telemetry: Any) -> list[Recording]:
    """Every :class:`Recording` of a collection folder: :meth:`Recording.from_telemetry` on
    each ``telemetry-*.csv`` in session order (keyword arguments are passed on)."""
    folder = Path(folder)
    csvs = sorted(folder.glob("telemetry-*.csv"))
    if not csvs:
        raise FileNotFoundError(f"{folder}: no telemetry-*.csv")
    return [rec for csv in csvs for rec in Recording.from_telemetry(csv, **from_telemetry)]


def write_configs(
    out_dir: str | Path,
    hours: float,
    seed: int = 0,
    *,
    base_config: str | Path = SHIPPED,
    session_seconds: float = 600.0,
    controller: Mapping[str, Any] | None = None,
    distribution: SplineDistribution = SplineDistribution(),
) -> list[Path]:
    """Write the sessions of :func:`collect` as daemon configurations for a real machine.

    ``out_dir/daemon-<session>.yaml``: ``base_config`` (its machine, addresses, key file:
    relative paths made absolute) with the random spline task of the session, the
    ``controller`` section (default :func:`shipped_pd_gains`) and
    ``telemetry: out_dir/telemetry-<session>.csv``. The machine named in ``base_config`` is
    the one the tasks are drawn for. Seeds as in :func:`collect`, so the tasks are the same.
    """
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    base_path = Path(base_config).resolve()
    base = yaml.safe_load(base_path.read_text())
    machine_ref = str(base.get("machine", DEFAULT_MACHINE))
    if is_machine_path(machine_ref):
        machine_ref = str((base_path.parent / machine_ref).resolve())
        base["machine"] = machine_ref
    if base.get("key_file"):
        base["key_file"] = str((base_path.parent / base["key_file"]).resolve())
    machine = load_machine(machine_ref)
    kin, names = Kinematics.from_machine(machine), tuple(machine.joint_names)
    controller = dict(controller) if controller is not None else shipped_pd_gains()
    paths = []
    for index, seconds in enumerate(_plan(hours, session_seconds)):
        seeds = session_seeds(seed, index)
        data = json.loads(json.dumps(base))  # a deep copy
        data["telemetry"] = str(out / f"telemetry-{index:03d}.csv")
        data["control"]["task"] = random_spline_task(
            seconds, seeds["task"], distribution, kin=kin, joint_names=names
        )
        data["control"]["controller"] = dict(controller)
        path = out / f"daemon-{index:03d}.yaml"
        path.write_text(
            f"# revnm-collect session {index}: seed {seed}, task seed {seeds['task']}\n"
            + yaml.safe_dump(data, sort_keys=False)
        )
        paths.append(path)
    return paths


def _per_joint(text: str) -> dict[str, float]:
    """``boom=20,arm=15`` -> {"boom": 20.0, "arm": 15.0}."""
    out = {}
    for item in text.split(","):
        name, _, value = item.partition("=")
        out[name.strip()] = float(value)
    return out


def main(argv: list[str] | None = None) -> int:
    """The ``revnm-collect`` command line (``tools/collect_closed_loop.py``)."""
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0]
        + " Runs revnm-hil + revnm-daemon sessions (PD, random cubic splines) on loopback.",
        epilog="Distribution, folder layout and faults: revnm_tools.collect (module docstring).",
    )
    parser.add_argument("--out", type=Path, default=Path("data/closed-loop"), help="folder")
    parser.add_argument("--hours", type=float, default=4.2, help="simulated hours in all")
    parser.add_argument("--seed", type=int, default=0, help="collection seed")
    parser.add_argument(
        "--session-minutes",
        type=float,
        default=10.0,
        help="simulated minutes per session (one spline task each)",
    )
    parser.add_argument("--jobs", type=int, default=1, help="sessions at a time (2 processes each)")
    parser.add_argument(
        "--kp",
        type=_per_joint,
        default=None,
        help="PD gains, u per rad, e.g. boom=20,arm=15 (default: shipped)",
    )
    parser.add_argument(
        "--kd",
        type=_per_joint,
        default=None,
        help="PD gains, u per rad/s, e.g. boom=0.2,arm=0.1 (default: shipped)",
    )
    parser.add_argument(
        "--max-rate",
        type=_per_joint,
        default=None,
        help="task rate bound, rad/s per joint (default boom=0.15,arm=0.4)",
    )
    parser.add_argument(
        "--max-accel",
        type=_per_joint,
        default=None,
        help="task acceleration bound, rad/s^2 (default boom=0.25,arm=0.8)",
    )
    parser.add_argument(
        "--write-configs",
        action="store_true",
        help="real machine: only write --out/daemon-<session>.yaml (no HIL)",
    )
    parser.add_argument(
        "--base-config",
        type=Path,
        default=SHIPPED,
        help="with --write-configs: the daemon configuration to start from",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    controller = shipped_pd_gains()
    controller["kp"].update(args.kp or {})
    controller["kd"].update(args.kd or {})
    dist = SplineDistribution()
    names = tuple(controller["kp"])
    if args.max_rate or args.max_accel:
        rate = dict(zip(names, dist.max_rate, strict=True)) | (args.max_rate or {})
        accel = dict(zip(names, dist.max_accel, strict=True)) | (args.max_accel or {})
        dist = SplineDistribution(
            max_rate=tuple(rate[n] for n in names), max_accel=tuple(accel[n] for n in names)
        )
    seconds = args.session_minutes * 60.0
    if args.write_configs:
        paths = write_configs(
            args.out,
            args.hours,
            args.seed,
            base_config=args.base_config,
            session_seconds=seconds,
            controller=controller,
            distribution=dist,
        )
        print("\n".join(str(p) for p in paths))
        return 0
    manifest = collect(
        args.out,
        args.hours,
        args.seed,
        session_seconds=seconds,
        jobs=args.jobs,
        controller=controller,
        distribution=dist,
        progress=not args.quiet,
    )
    print(json.dumps(manifest["totals"], indent=2))
    bad = [s for s in manifest["sessions"] if s.get("ended", "done") != "done" or s.get("faults")]
    for s in bad:
        print(f"session {s['index']}: ended {s.get('ended')}, faults {s.get('faults')}")
    return 0 if manifest["complete"] else 1
