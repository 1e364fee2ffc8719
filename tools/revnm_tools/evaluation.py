"""The paper's Table 2 on the bench rig: every controller on every path, RMSE of eq 33.

For each controller x path (x network condition) a :class:`ClosedLoopSession` (real
``revnm-hil`` and ``revnm-daemon`` processes on loopback) runs the task to ``done``; the
daemon's telemetry then gives the measured joints (arm tip by forward kinematics) and the
reference of every tick.

Metrics (eq 33), arm-tip positions in m:

- ``trajectory`` = sqrt(mean_t ||p_t - p_ref_t||^2): against the reference the daemon published
  at that tick (its trajectory clock, so the swashplate-start pause is shared by every
  controller; the time it held the reference back is reported as ``clock_lag_s``);
- ``path`` = sqrt(mean_t d(p_t, P)^2), d the distance to the nearest point of the reference
  path P: the task's reference tip densely sampled (every :data:`PATH_STEP` s of task time)
  as a polyline, so any path works, not only circles.

Counted rows ("the moment the boom starts moving", paper, Experiments): the task's own rows,
never the approach the daemon plans first from wherever the machine stands. The plan the daemon
followed is rebuilt exactly (:func:`revnm.control.trajectory.with_approach` from the joints
measured on the first RUNNING row, the same approach limits), so a row's task time is
``tau - T_approach``; each reconstructed reference is checked against the telemetry's
``p_ref`` (to 1 mm) so a change of the daemon's planning cannot go unnoticed. From the task
start, counting begins at the first row where any joint the reference moves (by more than
:data:`START_QUANTA` quanta over the task) differs from its value at the task start (median of
the first :data:`BASELINE_ROWS` task rows) by more than ``N = `` :data:`START_QUANTA`
inclinometer quanta (8 x 0.01 deg = 1.4 mrad: 4 noise standard deviations of the 0.02 deg
sensor, so noise never starts it): the earliest such joint (:func:`counting_start`). This
leaves out the swashplate start phase like the paper (which names the boom); on a grading
stroke the boom barely moves and waiting for it lost 1.5 s, on a 2.5 s stroke 0.6-0.85 s.
A run is scored from :func:`min_rows` counted rows on (:data:`MIN_ROWS`, or half the task's
rows when fewer: a 2.35 s stroke from 23). Counting ends
with the last RUNNING row (the task finished: ``done``). After a hold (network trouble) the
daemon re-plans; rows of a later RUNNING stint count only where their reference lies on the
reference path (within 1 mm) -- rare, and reported as ``holds``.

Path error spectrum: the signed cross-track error (distance to the path, positive left of the
direction of travel, :func:`revnm_tools.metrics.polyline_projection`) of the counted rows at
20 Hz, its power in 0.2-1 Hz and 1-3 Hz (cm^2, :func:`revnm_tools.metrics.band_powers`):
``path_power_cm2`` of a run.

Path sets (:mod:`revnm_tools.path_sets`, ``--path-set tuning|held_out|shipped|all``, default
all; ``--paths`` names any path, with a set: added to it): the tuning set is what the tuner's
objective scores (the paper's circles, a fast lift stroke and a slow S curve), the held-out set
ten paths it never sees (grading stroke, wall, large slow circle, small fast circle, figure
eight, two strokes near the joint rate limits, one of them 2.35 s, a slow ramp, a second digging
pass, a levelling stroke at loading height), the shipped set the line and dig of before.
Table 2 reports each set in its own table.

Seeds (``--seeds 0 1 2``; ``--seed N`` alone is one): every run once per HIL seed (noise and
faults); the table gives per controller x path the mean over the seeds and (min-max) over them,
report.json every run and (``aggregate``) mean, min, max and std per controller x path.

Outputs (``--out DIR``): ``report.json`` (every number, the daemon configs and scenario used,
the command line, versions), ``table.md`` (Table 2 per path set: path and trajectory RMSE,
the path error's band powers, the ratios hybrid / PD with compensation), ``joints-<path>.png``
(reference and measured q per joint, error on a second axis), ``cartesian-<path>.png``
(reference path vs each controller), ``input-<path>.png`` (valve command u per joint,
swashplate start phase shaded), for a straight path ``deviation-<path>.png`` (the error across
and along the path against arc length), all of the lowest seed; and per run its folder with
the telemetry, the HIL record and the daemon config.

On a machine (``--cab HOST:PORT``: the cab computer, or a ``revnm-hil`` somebody started):
one revnm-daemon per run against that cab (``--listen`` where the cab sends its states),
with the user's daemon config (``--base-config``, default the shipped one) patched for the
run (task, controller, ``--machine``, ``--commissioning``); the same metrics from that
daemon's telemetry (a real cab keeps no record); the paths of :func:`workspace_paths` (the
paper's circles scaled and placed in the machine's soft-limit workspace, the line, the digging
pass, the tuning strokes and the held-out set relative to them, the fast strokes timed from the
commissioned joint rate limits); an operator release ends the matrix with the runs done. Without
``--cab`` the bench runs the shipped 39 t on :data:`PATHS`, as published.

Usage:
  tools/evaluate.py [--controllers pd pd_compensated hybrid] [--path-set held_out]
                    [--paths simulation_circle ...] [--seeds 0 1 2] [--faults none net5]
                    [--pacing lockstep|realtime] [--out DIR] [--jobs 1]
  revnm-evaluate --cab HOST:PORT --machine FILE [--listen HOST:PORT] [--base-config FILE]
                 [--commissioning FILE] [--controllers FILE ...] [--paths ...] [--out DIR]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import datetime as dt
import json
import math
import platform
import shlex
import signal
import sys
import tempfile
import time
import traceback
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache, cached_property
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from revnm.commissioning import Commissioning, load_commissioning
from revnm.config import ConfigError, Section
from revnm.control.derived import derive_defaults
from revnm.control.trajectory import (
    EXPERIMENT_CIRCLE,
    SIMULATION_CIRCLE,
    ApproachLimits,
    Trajectory,
    task_from_config,
    with_approach,
)
from revnm.control.trajectory import Sequence as PlanSequence
from revnm.kinematics import Kinematics
from revnm.machine import DEFAULT_MACHINE, MachineDescription, load_machine
from revnm_hil.harness import DaemonProcess
from revnm_tools.closed_loop import SHIPPED, ClosedLoopSession, read_telemetry
from revnm_tools.daemon_run import (
    OperatorReleasedError,
    machine_value,
    read_base_config,
    wait_outcome,
)
from revnm_tools.metrics import (
    BANDS,
    band_powers,
    polyline_distance,
    polyline_projection,
    rmse_path,
    rmse_trajectory,
)
from revnm_tools.path_sets import (
    PATH_SETS,
    PLACED,
    SET_NAMES,
    paths_of,
    place,
    rate_limited_duration,
    set_of,
)

TUNED_DIR = Path(__file__).parents[2] / "daemon/revnm_daemon/configs/tuned"
"""Tuned controller files written by :mod:`revnm_tools.tuning` (one ``<name>.yaml`` each)."""
SCENARIOS = Path(__file__).parent / "scenarios"
FAULTS: dict[str, Path | None] = {"none": None, "net5": SCENARIOS / "net5.yaml"}
"""Network conditions: none, or 5 % loss and 10 +- 5 ms jitter both ways (HIL scenario)."""

PATH_STEP = 0.005
"""s of task time between reference-path samples (a chord of at most 3 mm on the circles)."""
START_QUANTA = 8
"""Inclinometer quanta the boom must move before counting starts (see the module doc)."""
BASELINE_ROWS = 5
ON_PATH_TOLERANCE = 1e-3
"""m: a telemetry reference this close to the reconstructed one (or the path) is on the task."""
MIN_ROWS = 40
"""Fewer counted rows (2 s) than this, or than half the task's rows (:func:`min_rows`):
nothing to evaluate."""

PATHS: dict[str, dict[str, Any]] = {
    # the paper's co-simulation circle, as shipped (2 laps of 10 s, 2 s ramps)
    "simulation_circle": {"kind": "circle", "preset": "simulation", "laps": 2},
    # the paper's experiment circle (eq 33 text; 20 s per lap, high in the workspace)
    "experiment_circle": {"kind": "circle", "preset": "experiment", "laps": 1},
    # a straight stroke, far-high to near-low, rest to rest in 6 s (peak 0.85 m/s)
    "line": {"kind": "line", "start": [7.9, -1.3], "end": [5.7, -2.9], "duration": 6.0},
    # a digging pass: penetrate, drag towards the machine, lift out (clamped cubic spline)
    "dig": {
        "kind": "cartesian_spline",
        "waypoints": [
            {"t": 0.0, "p": [8.0, -1.0]},
            {"t": 3.0, "p": [7.6, -2.7]},
            {"t": 7.0, "p": [6.2, -3.0]},
            {"t": 10.0, "p": [5.7, -1.6]},
        ],
    },
}
BENCH_FAST_DURATIONS: dict[str, float] = {
    "fast_stroke": 5.45,
    "short_stroke": 2.35,
    "lift_stroke": 4.3,
}
"""s: the 39 t's rate-derived durations of the fast strokes (:func:`placed_paths` derives
the same from the joint rate limits; a test checks it)."""
PATHS.update(
    {
        name: {**place(shape, tuple(SIMULATION_CIRCLE["center"]), 1.0),
               **({"duration": BENCH_FAST_DURATIONS[name]} if name in BENCH_FAST_DURATIONS else {})}
        for name, shape in PLACED.items()
    }
)  # fmt: skip
PATHS = {k: PATHS[k] for k in paths_of("all")}
"""The bench's evaluation paths on the shipped 39 t (daemon ``control.task`` sections; all pass
``task_from_config``), in set order (:mod:`revnm_tools.path_sets`): the tuning set (the paper's
circles as published), the held-out set (placed around the paper's simulation circle, centre
(6.80, -2.12) m, radius 1 m) and the shipped line and dig. Another machine, or any machine
through ``--cab``, is evaluated on :func:`workspace_paths`."""

LABELS: dict[str, str] = {
    "hybrid": "Hybrid controller",
    "pd_compensated": "PD with compensation",
    "pd": "Manufacturer PD",
}
"""Table 2 column titles by controller kind (the paper's order)."""


# --- the machine evaluated ------------------------------------------------------------------


@dataclass(frozen=True)
class MachineContext:
    """What the evaluation knows of the machine: its description (never its ``plant``
    section: a real machine has none) and, optionally, its commissioning file."""

    machine: MachineDescription
    commissioning: Commissioning | None = None

    @classmethod
    def load(
        cls, machine: str | Path = DEFAULT_MACHINE, commissioning: str | Path | None = None
    ) -> MachineContext:
        """The description (a shipped name or a YAML path) and its commissioning file
        (refused when it was made for another description: ConfigError)."""
        desc = load_machine(machine)
        return cls(desc, load_commissioning(commissioning, desc) if commissioning else None)

    @cached_property
    def kin(self) -> Kinematics:
        return Kinematics.from_machine(self.machine)

    @property
    def joints(self) -> tuple[str, ...]:
        return tuple(self.machine.joint_names)

    @cached_property
    def angle_quantum(self) -> dict[str, float]:
        """rad per joint: the angle readings' resolution (commissioning file, else the
        description-only default of :func:`revnm.control.derived.derive_defaults`)."""
        return dict(derive_defaults(self.machine, self.commissioning).angle_resolution)


@cache
def default_context() -> MachineContext:
    """The shipped machine (the bench's 39 t), no commissioning file."""
    return MachineContext.load()


CIRCLE_RADIUS_SHARE = 1.0 / 10.1
"""The paper's circles: radius 1 m on a boom + arm of 7.2 + 2.9 m. A workspace circle's radius
is this share of the machine's boom + arm length."""
CIRCLE_PLACES: dict[str, tuple[float, float]] = {
    "simulation": (0.518, 0.376),
    "experiment": (0.763, 0.339),
}
"""Where the paper's circle centres lie in the joints' soft-limit box, as a fraction of each
joint's soft range from its lower limit (boom, arm): the simulation circle's centre (6.80,
-2.12) m is boom 0.105 / arm -1.801 rad in the 39 t's box [-0.976, 1.109] x [-2.538, -0.577]
rad, the experiment circle's (6.77, 1.39) m boom 0.614 / arm -1.874 rad. A workspace circle
is centred at the same fractions of the given machine's box (then moved towards the box's
middle until it keeps :data:`WORKSPACE_MARGIN` from every limit)."""
WORKSPACE_MARGIN = 0.03
"""Share of each joint's soft range every workspace path keeps from the soft limits."""
LINE_ENDS = ((1.1, 0.82), (-1.1, -0.78))
"""The line, far-high to near-low, relative to the simulation circle (centre + radius x
these): on the 39 t exactly the shipped line (7.9, -1.3) -> (5.7, -2.9) m."""
DIG_WAYPOINTS = (
    (0.0, (1.2, 1.12)),
    (3.0, (0.8, -0.58)),
    (7.0, (-0.6, -0.88)),
    (10.0, (-1.1, 0.52)),
)
"""The digging pass (t s, point relative to the simulation circle in radii): penetrate, drag
towards the machine, lift out; on the 39 t exactly the shipped ``dig``."""


def _margin(ctx: MachineContext, points: np.ndarray) -> float:
    """Smallest distance (share of each joint's soft range) of ``points`` (m, (n, 2) arm-tip
    positions) from the soft limits; -inf when one is out of reach."""
    lo, hi = ctx.kin.soft_joint_limits()
    try:
        q = ctx.kin.inverse_kinematics(points)
    except ValueError:
        return -math.inf
    return float(np.min(np.minimum(q - lo, hi - q) / (hi - lo)))


def workspace_paths(ctx: MachineContext) -> dict[str, dict[str, Any]]:
    """The evaluation paths placed in ``ctx``'s workspace (``control.task`` sections, same names
    as :data:`PATHS`): the paper's two circles scaled (:data:`CIRCLE_RADIUS_SHARE`, the paper's
    angular rates, so the tip speed scales with the radius) and centred as in the paper
    (:data:`CIRCLE_PLACES`), the line and the digging pass relative to the simulation circle.
    Every path keeps :data:`WORKSPACE_MARGIN` of each joint's soft range from its limits
    (checked on the densely sampled reference); raises ValueError when the workspace cannot
    hold one."""
    kin = ctx.kin
    lo, hi = kin.soft_joint_limits()
    radius = round(CIRCLE_RADIUS_SHARE * float(np.sum(kin.link_length[:2])), 3)
    out: dict[str, dict[str, Any]] = {}
    for name, preset, laps in (("simulation_circle", SIMULATION_CIRCLE, 2),
                               ("experiment_circle", EXPERIMENT_CIRCLE, 1)):  # fmt: skip
        place = np.array(CIRCLE_PLACES[name.split("_")[0]])
        shapes = None
        for k in range(21):  # slide towards the box's middle until the paths fit
            f = place + (0.5 - place) * k / 20
            q_c = lo + f * (hi - lo)
            center = [round(float(v), 3) for v in kin.tip_position(q_c)]
            shapes = _shapes(name, center, radius, preset, laps)
            if all(_task_margin(ctx, cfg) >= WORKSPACE_MARGIN for cfg in shapes.values()):
                break
        else:
            raise ValueError(f"{ctx.machine.name}: no place in the workspace for the {name}")
        out.update(shapes)
    sim = out["simulation_circle"]
    out.update(placed_paths(ctx, tuple(sim["center"]), float(sim["radius"])))
    return {k: out[k] for k in paths_of("all")}


PLACED_SCALES = tuple(1.0 - 0.05 * k for k in range(11))
"""Shrink factors tried, in order, for a held-out path or tuning stroke that does not keep
:data:`WORKSPACE_MARGIN` as designed (towards the simulation circle's centre; 1 on the 39 t)."""


def placed_paths(
    ctx: MachineContext, center: tuple[float, float], radius: float
) -> dict[str, dict[str, Any]]:
    """The held-out set and the tuning set's strokes (:data:`revnm_tools.path_sets.PLACED`) on
    ``ctx``'s machine, placed relative to its simulation circle (``center`` m, ``radius`` m),
    each shrunk by the first of :data:`PLACED_SCALES` that keeps :data:`WORKSPACE_MARGIN`; the
    fast strokes' durations from the joint rate limits the controller side knows
    (``collection_max_rate`` of :func:`revnm.control.derived.derive_defaults`: description and
    commissioning file, never the ``plant`` section). Raises ValueError naming the path that
    fits nowhere."""
    limit = dict(derive_defaults(ctx.machine, ctx.commissioning).collection_max_rate)
    out: dict[str, dict[str, Any]] = {}
    for name, shape in PLACED.items():
        for scale in PLACED_SCALES:
            cfg = place(shape, center, radius, scale)
            if cfg.get("duration", 0.0) is None:
                try:
                    peak = _peak_joint_rates(ctx, {**cfg, "duration": 1.0})
                except ConfigError:
                    continue
                cfg["duration"] = rate_limited_duration(peak, limit)
            if _task_margin(ctx, cfg) >= WORKSPACE_MARGIN:
                out[name] = cfg
                break
        else:
            raise ValueError(
                f"{ctx.machine.name}: the {set_of(name).replace('_', '-')} path {name} "
                f"({shape.note}) fits nowhere in "
                f"the workspace (keeping {WORKSPACE_MARGIN} of each soft range)"
            )
    return out


def _peak_joint_rates(ctx: MachineContext, task_config: Mapping[str, Any]) -> dict[str, float]:
    """rad/s per joint: the largest |q'| of the task's reference (sampled every 5 ms)."""
    task = build_task(task_config, ctx)
    qd = np.array([task.sample(float(t)).qd for t in np.arange(0.0, task.duration, 0.005)])
    return {j: float(np.max(np.abs(qd[:, k]))) for k, j in enumerate(ctx.joints)}


def _shapes(
    name: str, center: list[float], radius: float, preset: Mapping[str, Any], laps: int
) -> dict[str, dict[str, Any]]:
    circle = {"kind": "circle", "center": center, "radius": radius,
              "angular_rate": float(preset["angular_rate"]), "laps": laps}  # fmt: skip
    if name != "simulation_circle":
        return {name: circle}

    def at(rel: tuple[float, float]) -> list[float]:
        return [round(center[0] + radius * rel[0], 3), round(center[1] + radius * rel[1], 3)]

    return {
        name: circle,
        "line": {
            "kind": "line",
            "start": at(LINE_ENDS[0]),
            "end": at(LINE_ENDS[1]),
            "duration": 6.0,
        },
        "dig": {
            "kind": "cartesian_spline",
            "waypoints": [{"t": t, "p": at(p)} for t, p in DIG_WAYPOINTS],
        },
    }


def _task_margin(ctx: MachineContext, task_config: Mapping[str, Any]) -> float:
    try:
        task = build_task(task_config, ctx)
    except ConfigError:
        return -math.inf
    return _margin(ctx, reference_path(task, 0.05))


def paths_for(ctx: MachineContext, *, workspace: bool) -> dict[str, dict[str, Any]]:
    """The paths to evaluate on: :data:`PATHS` (the paper's, for the shipped 39 t bench) or,
    with ``workspace`` or on another machine, :func:`workspace_paths`."""
    if not workspace and ctx.machine.name == DEFAULT_MACHINE:
        return PATHS
    return workspace_paths(ctx)


# --- controllers ---------------------------------------------------------------------------


@dataclass(frozen=True)
class ControllerSpec:
    """A controller as the daemon sees it: the ``control.controller`` section, plus top-level
    daemon config overrides (e.g. ``model:`` for the hybrid controller)."""

    name: str
    controller: Mapping[str, Any]
    daemon: Mapping[str, Any] = field(default_factory=dict)
    source: str = ""  #: the file it came from (for the report)
    machine: str | None = None  #: the machine it was tuned on (``tuning.machine``), if known
    machine_digest: str | None = None

    @property
    def kind(self) -> str:
        return str(self.controller["kind"])

    def _positive(self, *keys: str) -> bool:
        """Whether any of ``keys`` (one number or per joint) is positive in the section."""
        for key in keys:
            value = self.controller.get(key, 0.0)
            values = value.values() if isinstance(value, Mapping) else [value]
            if any(float(v) > 0.0 for v in values):
                return True
        return False

    @property
    def damped(self) -> bool:
        """Whether the section turns a damping option on (:mod:`revnm.control.damping`): a
        positive ``pressure_gain`` or ``disturbance_gain``."""
        return self._positive("pressure_gain", "disturbance_gain")

    @property
    def options(self) -> tuple[str, ...]:
        """The options beyond the paper the section turns on, in :data:`OPTIONS` order:
        ``damping`` (:attr:`damped`), ``contour`` (:mod:`revnm.control.contour`: a positive
        ``contour_gain`` or ``contour_ki``). Table 2 compares controllers with equal options."""
        on = {"damping": self.damped, "contour": self._positive("contour_gain", "contour_ki")}
        return tuple(o for o in OPTIONS if on[o])

    @property
    def label(self) -> str:
        return " + ".join([LABELS.get(self.kind, self.name), *self.options])


def load_controller(name_or_path: str, tuned_dir: Path = TUNED_DIR) -> ControllerSpec:
    """A tuned controller file (``<tuned_dir>/<name>.yaml``, or a path to one).

    File keys: ``controller`` (the daemon's ``control.controller`` section), optional
    ``daemon`` (top-level overrides) and ``name``.
    """
    path = Path(name_or_path)
    if not path.suffix:
        path = tuned_dir / f"{name_or_path}.yaml"
    data = yaml.safe_load(path.read_text())
    if not isinstance(data, dict) or "controller" not in data:
        raise ValueError(f"{path}: needs a 'controller' section")
    return ControllerSpec(
        name=str(data.get("name", path.stem)),
        controller=data["controller"],
        daemon=data.get("daemon") or {},
        source=str(path),
        machine=(data.get("tuning") or {}).get("machine"),
        machine_digest=(data.get("tuning") or {}).get("machine_digest"),
    )


# --- metrics (eq 33) -----------------------------------------------------------------------


def reference_path(task: Trajectory, step: float = PATH_STEP) -> np.ndarray:
    """The task's reference arm tip (m) every ``step`` s of task time, ends included: (m, 2)."""
    end = task.duration if math.isfinite(task.duration) else task.horizon
    s = np.append(np.arange(0.0, end, step), end)
    return np.array([task.sample(float(x)).p for x in s])


def motion_start(
    q: np.ndarray, quantum: float, n_quanta: int = START_QUANTA, baseline_rows: int = BASELINE_ROWS
) -> int | None:
    """Index of the first sample where ``q`` (rad, 1-D) differs from its start (median of the
    first ``baseline_rows``) by more than ``n_quanta * quantum`` rad; None if it never does."""
    q = np.asarray(q, float)
    if q.size == 0:
        return None
    moved = np.abs(q - np.median(q[:baseline_rows])) > n_quanta * quantum
    return int(np.argmax(moved)) if moved.any() else None


def counting_start(
    q: np.ndarray, q_ref: np.ndarray, ctx: MachineContext | None = None
) -> tuple[int | None, list[str]]:
    """(index of the first counted row, the joints considered) of a task's rows: ``q`` and
    ``q_ref`` (rad, (n, joints)). The joints the reference moves (by more than
    :data:`START_QUANTA` quanta over the task) are considered; counting starts at the first
    row where any of them has moved :data:`START_QUANTA` quanta from its start
    (:func:`motion_start`): the earliest joint, so a grading stroke that barely moves the boom
    counts from the arm's start, not 1.5 s later. None when none of them moved."""
    ctx = ctx or default_context()
    quantum = [ctx.angle_quantum[j] for j in ctx.joints]
    q_ref = np.asarray(q_ref, float)
    moving = []
    for k in range(len(ctx.joints)):
        finite = q_ref[np.isfinite(q_ref[:, k]), k]
        if finite.size and np.ptp(finite) > START_QUANTA * quantum[k]:
            moving.append(k)
    starts = [motion_start(q[:, k], quantum[k]) for k in moving]
    starts = [x for x in starts if x is not None]
    return (min(starts) if starts else None), [ctx.joints[k] for k in moving]


def min_rows(task: Trajectory, ctx: MachineContext | None = None) -> int:
    """Counted rows a run needs to be scored: :data:`MIN_ROWS`, or half the task's rows (its
    duration in sampling periods) when that is fewer, so a 2.5 s stroke (50 rows) is scored
    from 25 rows on."""
    ctx = ctx or default_context()
    rows = math.floor(task.duration / ctx.machine.sampling_period + 1e-9)
    return max(1, min(MIN_ROWS, rows // 2))


def build_task(task_config: Mapping[str, Any], ctx: MachineContext | None = None) -> Trajectory:
    """The task of a daemon ``control.task`` section on ``ctx``'s machine (default: the shipped
    one); raises ConfigError when unusable."""
    ctx = ctx or default_context()
    return task_from_config(Section(dict(task_config), "<task>"), ctx.kin, ctx.joints)


def joint_columns(tel: np.ndarray, prefix: str, joints: Sequence[str]) -> np.ndarray:
    """(rows, joints) float: the telemetry's per-joint columns ``<prefix><joint>`` (``q``,
    ``q_ref``, ...) side by side, in ``joints``' order."""
    return np.stack([np.asarray(tel[f"{prefix}{j}"], float) for j in joints], axis=-1)


def task_time(
    tel: np.ndarray,
    task: Trajectory,
    approach: ApproachLimits,
    path: np.ndarray | None = None,
    ctx: MachineContext | None = None,
) -> tuple[np.ndarray, np.ndarray, int]:
    """(task time s, on-task mask, holds) of the telemetry rows. Task time is known on the
    first RUNNING stint's task rows (NaN elsewhere); on-task also holds the rows of later
    stints (after a hold) whose reference lies on the path; holds counts RUNNING left and
    entered again before ``done``. See the module doc."""
    running = np.asarray(tel["state"] == "running")
    s = np.full(len(tel), np.nan)
    if not running.any():
        return s, np.zeros(len(tel), bool), 0
    edges = np.flatnonzero(np.diff(np.concatenate([[0], running.astype(int), [0]])))
    stints = list(zip(edges[::2], edges[1::2], strict=True))
    first, end = stints[0]
    ctx = ctx or default_context()
    q0 = joint_columns(tel, "q", ctx.joints)[first]
    plan = with_approach(ctx.kin, task, q0, approach)
    t_approach = plan.segments[0].duration if isinstance(plan, PlanSequence) else 0.0
    tau = np.asarray(tel["tau"], float)
    local = tau[first:end] - t_approach
    s[first:end] = np.where(local >= 0.0, np.minimum(local, task.duration), np.nan)
    p_ref = np.stack([tel["p_refx"], tel["p_refy"]], axis=-1).astype(float)
    for i in np.flatnonzero(np.isfinite(s)):
        if np.linalg.norm(task.sample(float(s[i])).p - p_ref[i]) > ON_PATH_TOLERANCE:
            raise RuntimeError(
                f"telemetry row {i}: the daemon's reference is not the reconstructed plan's "
                "(did its planning change?)"
            )
    on_task = np.isfinite(s)
    if len(stints) > 1:  # after a hold: keep rows whose reference is on the path
        path = reference_path(task) if path is None else path
        for a, b in stints[1:]:
            on_task[a:b] = polyline_distance(p_ref[a:b], path) < ON_PATH_TOLERANCE
    return s, on_task, len(stints) - 1


def counted_rows(
    tel: np.ndarray,
    task: Trajectory,
    approach: ApproachLimits,
    ctx: MachineContext,
    path: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """(task rows, counted rows, task time s, holds): the indices of the telemetry rows on the
    task and of those eq 33 counts (from the first row a joint the reference moves has moved:
    :func:`counting_start`), with :func:`task_time`'s task time per row and holds. ValueError
    when no row follows the task, no such joint moved, or fewer than :func:`min_rows` rows are
    left."""
    s, on_task, holds = task_time(tel, task, approach, path, ctx)
    if not on_task.any():
        raise ValueError("no telemetry row follows the task")
    rows = np.flatnonzero(on_task)
    q = joint_columns(tel, "q", ctx.joints)[rows]
    start, moving = counting_start(q, joint_columns(tel, "q_ref", ctx.joints)[rows], ctx)
    if start is None:
        raise ValueError(
            f"no joint the reference moves ({', '.join(moving) or 'none'}) moved during the task"
        )
    counted = rows[start:]
    need = min_rows(task, ctx)
    if len(counted) < need:
        raise ValueError(
            f"only {len(counted)} rows after the first joint started (needs {need}): nothing "
            "to evaluate"
        )
    return rows, counted, s, holds


def evaluate_telemetry(
    tel: np.ndarray,
    task: Trajectory,
    approach: ApproachLimits | None = None,
    ctx: MachineContext | None = None,
) -> dict[str, Any]:
    """Eq 33 and companions for one run's telemetry (a :func:`read_telemetry` array).

    Returns (lengths m, times s): ``path``, ``trajectory``, per-joint ``joint_rmse`` (rad),
    ``rows``, ``t_start`` (sim s of the first counted row), ``t_task_start``,
    ``start_delay`` (s from the task start to the boom moving), ``t_end``,
    ``clock_lag_s``, ``holds``, ``max_tip_error``, ``path_power_cm2`` (cm^2 per band of
    :data:`revnm_tools.metrics.BANDS`: the power of the signed cross-track error, the path
    error with its side, at the telemetry's 20 Hz).
    """
    ctx = ctx or default_context()
    joint_names = ctx.joints
    approach = approach or ApproachLimits.default(len(joint_names))
    path = reference_path(task)
    rows, counted, s, holds = counted_rows(tel, task, approach, ctx, path)
    q = joint_columns(tel, "q", joint_names)
    p = ctx.kin.tip_position(q[counted])
    p_ref = np.stack([tel["p_refx"][counted], tel["p_refy"][counted]], -1).astype(float)
    t = np.asarray(tel["t"], float)
    q_err = q[counted] - joint_columns(tel, "q_ref", joint_names)[counted]
    # time the start logic held the reference back (first stint: its task time is known)
    known = counted[np.isfinite(s[counted])]
    # NaN when no counted row is in the first stint (the boom started moving only after a
    # hold; seen once under net5): the RMSEs stand, the clock lag is unknown
    lag = (
        float((t[known[-1]] - t[known[0]]) - (s[known[-1]] - s[known[0]]))
        if len(known) > 1
        else math.nan
    )
    # the signed cross-track error's spectrum: what the hydraulic response adds where
    cross, _ = polyline_projection(p, path)
    power = band_powers(cross * 100.0, 1.0 / ctx.machine.sampling_period)  # cm -> cm^2
    return {
        "path": rmse_path(p, path),
        "path_power_cm2": power,
        "trajectory": rmse_trajectory(p, p_ref),
        "max_tip_error": float(np.max(np.linalg.norm(p - p_ref, axis=1))),
        "joint_rmse": {
            j: float(np.sqrt(np.mean(q_err[:, k] ** 2))) for k, j in enumerate(joint_names)
        },
        "rows": len(counted),
        "t_task_start": float(t[rows[0]]),
        "t_start": float(t[counted[0]]),
        "start_delay": float(t[counted[0]] - t[rows[0]]),
        "t_end": float(t[counted[-1]]),
        "clock_lag_s": lag,
        "holds": holds,
    }


# --- running the closed loop ---------------------------------------------------------------


@dataclass
class RunResult:
    """One controller on one path under one network condition."""

    controller: str
    path: str
    faults: str
    ok: bool
    metrics: dict[str, Any]
    error: str | None
    folder: Path
    wall_s: float
    exit_codes: list[int]
    final_state: str | None
    startup_failed: bool = False  #: a process did not start: the bench, not the controller
    attempts: int = 1  #: runs it took (tick-overrun retries, see run_one)
    machine_s: float = 0.0  #: s of machine time: the telemetry's ``t`` span (0: none)
    seed: int | None = None  #: the HIL seed (None: a cab's run, its noise its own)

    def summary(self) -> dict[str, Any]:
        return {
            "controller": self.controller,
            "path": self.path,
            "path_set": set_of(self.path),
            "faults": self.faults,
            "seed": self.seed,
            "ok": self.ok,
            "error": self.error,
            "metrics": self.metrics,
            "folder": str(self.folder),
            "wall_s": round(self.wall_s, 2),
            "exit_codes": self.exit_codes,
            "final_state": self.final_state,
            "startup_failed": self.startup_failed,
            "attempts": self.attempts,
            "machine_s": round(self.machine_s, 2),
        }


_TERMINAL = {"done", "fault", "cab_fault", "estop"}


async def _wait_terminal(session: ClosedLoopSession, timeout: float) -> dict[str, Any]:
    """The first supervisor event of a terminal state the daemon logs (done, or a fault)."""
    daemon = session.daemons[0]
    async with asyncio.timeout(timeout):
        while True:
            for event in daemon.events("supervisor"):
                if event.get("state") in _TERMINAL:
                    return event
            if daemon.proc.returncode is not None:
                raise RuntimeError(daemon.stderr_text()[-2000:])
            await asyncio.sleep(0.02)


def patch_daemon_config(config: Path, overrides: Mapping[str, Any]) -> None:
    """Top-level daemon overrides (ClosedLoopSession only replaces ``control`` keys)."""
    if not overrides:
        return
    data = yaml.safe_load(config.read_text())
    data.update(overrides)
    config.write_text(yaml.safe_dump(data, sort_keys=False))


OVERRUN_RETRIES = 2
"""Reruns of a run the daemon ended with a tick overrun, or that lost its port (see
:func:`run_one`)."""

PORT_TAKEN = "Address already in use"
"""The daemon's error when the port the session picked for it (free when picked, then
closed) was taken before it bound: another session's process got it from the kernel."""


def error_text(exc: BaseException, limit: int = 2000) -> str:
    """A run's error for its result: its start and its end within ``limit`` characters (a
    process that did not start puts its whole log in the message: its config first, the
    reason it stopped last)."""
    text = f"{type(exc).__name__}: {exc}"
    if len(text) <= limit:
        return text
    head = limit // 4
    return f"{text[:head]} [...] {text[-(limit - head - 7) :]}"


def _rerun(result: RunResult) -> bool:
    """Whether a failed run is the computer's doing, which a rerun cures: a tick overrun, or
    the daemon's port taken before it bound."""
    error = result.error or ""
    return '"input": "tick_overrun"' in error or (result.startup_failed and PORT_TAKEN in error)


async def run_one(
    spec: ControllerSpec,
    path_name: str,
    task_config: Mapping[str, Any],
    folder: Path,
    *,
    faults: str = "none",
    pacing: str = "lockstep",
    seed: int = 0,
    cab: CabTarget | None = None,
    ctx: MachineContext | None = None,
) -> RunResult:
    """Run ``spec`` on a path until a terminal state, then evaluate: in a ClosedLoopSession
    (the bench), or with ``cab`` one revnm-daemon against that cab (``faults``, ``pacing``
    and ``seed`` are then the cab's business; raises :class:`OperatorReleasedError`).

    A run the daemon faulted with ``tick_overrun`` (a tick's compute beyond its 20 ms budget:
    on a shared computer, the scheduler's doing more than the controller's) is run again, up
    to :data:`OVERRUN_RETRIES` times; ``attempts`` in the result says how many it took. A
    controller that overruns every time still fails. So is a run whose daemon did not start
    because its port was taken meanwhile (:data:`PORT_TAKEN`: the session picks a free port
    and hands it over, and with several sessions at once another process can get it first).
    A daemon that exited 0.6 s after its start was seen once in 140 runs of
    ``tools/learn_pass.py bench --jobs 2``, its reason cut off the message (hence
    :func:`error_text`); this is the start failure that fits. ``machine_s`` counts every
    attempt.
    """
    ctx = ctx or default_context()
    machine_s = 0.0
    for attempt in range(1, OVERRUN_RETRIES + 2):
        if cab is not None:
            result = await _run_cab(spec, path_name, task_config, folder, cab, ctx)
        else:
            result = await _run_once(
                spec, path_name, task_config, folder, faults=faults, pacing=pacing, seed=seed,
                ctx=ctx,
            )  # fmt: skip
        machine_s += result.machine_s
        result.machine_s = machine_s
        result.attempts = attempt
        result.seed = None if cab is not None else seed
        if result.ok or not _rerun(result):
            break
    return result


async def _run_once(
    spec: ControllerSpec,
    path_name: str,
    task_config: Mapping[str, Any],
    folder: Path,
    *,
    faults: str,
    pacing: str,
    seed: int,
    ctx: MachineContext,
) -> RunResult:
    folder.mkdir(parents=True, exist_ok=True)
    for stale in [*folder.glob("daemon-*.log"), folder / "evaluation-error.txt"]:
        stale.unlink(missing_ok=True)  # an earlier run's or attempt's (its telemetry: the session)
    task = build_task(task_config, ctx)
    hil_args = ["--seed", str(seed), "--pacing", pacing]  # later options win (argparse)
    if FAULTS[faults] is not None:
        hil_args += ["--scenario", str(FAULTS[faults])]
    # generous: realtime runs at 1x; approach (< 10 s) + task + arming
    timeout = 60.0 + 3.0 * (task.duration + 10.0) if pacing == "realtime" else 300.0
    t0 = time.monotonic()
    session = ClosedLoopSession(
        folder, hil_args=tuple(hil_args), task=dict(task_config), controller=dict(spec.controller)
    )
    patch_daemon_config(session.config, spec.daemon)
    state, error, metrics = None, None, {}
    event: dict[str, Any] = {}
    try:
        async with session:
            event = await _wait_terminal(session, timeout)
            state = str(event["state"])
    except Exception as exc:  # any failure is this run's result, never the whole matrix's:
        # an exception escaping into gather() cancelled the other runs, and asyncio's
        # cleanup then hung on a session's process shutdown (seen once, 24 runs in)
        error = error_text(exc)
    wall = time.monotonic() - t0
    # the processes' JSON logs, for a post-mortem of any run
    (folder / "hil.log").write_text(session.hil.stderr_text())
    for i, daemon in enumerate(session.daemons):
        (folder / f"daemon-{i}.log").write_text(daemon.stderr_text())
    if error is None and state != "done":
        reason = {k: v for k, v in event.items() if k not in ("event", "timestamp", "level")}
        error = f"ended in {state}: {json.dumps(reason, default=str)[:300]}"
    result = RunResult(
        spec.name, path_name, faults, error is None, metrics, error, folder, wall,
        list(session.exit_codes), state, startup_failed=error is not None and
        "did not get ready" in error,
    )  # fmt: skip
    _evaluate_run(result, session.telemetry(), session.config, task, ctx)
    return result


async def run_matrix(
    specs: Sequence[ControllerSpec],
    paths: Sequence[str],
    faults: Sequence[str],
    out: Path,
    *,
    pacing: str = "lockstep",
    jobs: int = 1,
    seed: int = 0,
    path_configs: Mapping[str, Mapping[str, Any]] | None = None,
    cab: CabTarget | None = None,
    ctx: MachineContext | None = None,
    seeds: Sequence[int] | None = None,
) -> list[RunResult]:
    """Every controller x path x fault condition x HIL seed (``seeds``, default ``(seed,)``),
    at most ``jobs`` sessions at once (``path_configs``: the paths' task sections, default
    :data:`PATHS`); a run's folder is ``runs/<fault>-<path>-<controller>`` with one seed,
    ``...-seed<n>`` with several. With ``cab``: one run at a time against it (``faults`` and
    seeds ignored: reported as "cab"); an operator release ends the matrix with the runs done
    so far."""
    path_configs = PATHS if path_configs is None else path_configs
    seeds = tuple(seeds) if seeds else (seed,)
    limit = asyncio.Semaphore(max(1, jobs))

    async def one(spec: ControllerSpec, path: str, fault: str, seed: int = seed) -> RunResult:
        name = f"{fault}-{path}-{spec.name}" + (f"-seed{seed}" if len(seeds) > 1 else "")
        async with limit:
            result = await run_one(
                spec, path, path_configs[path], out / "runs" / name,
                faults=fault, pacing=pacing, seed=seed, cab=cab, ctx=ctx,
            )  # fmt: skip
            m = result.metrics
            text = (
                f"path {m['path'] * 100:.1f} cm, trajectory {m['trajectory'] * 100:.1f} cm"
                if result.ok
                else result.error.splitlines()[0][:200]
            )
            tag = "" if len(seeds) == 1 else f" seed {seed}"
            print(f"  {fault:5s} {path:18s} {spec.name:16s}{tag} {result.wall_s:6.1f} s  {text}",
                  flush=True)  # fmt: skip
            return result

    if cab is None:
        return list(
            await asyncio.gather(
                *(one(c, p, f, s) for f in faults for p in paths for s in seeds for c in specs)
            )
        )
    results: list[RunResult] = []
    for p in paths:
        for c in specs:
            try:
                results.append(await one(c, p, "cab"))
            except OperatorReleasedError as exc:
                print(f"  stopped: {exc}", flush=True)
                return results
    return results


# --- a cab somebody else runs ----------------------------------------------------------------


@dataclass(frozen=True)
class CabTarget:
    """A cab computer (or a ``revnm-hil`` somebody started) at ``cab``, sending its states to
    ``listen``; the daemon runs with ``base_config`` (the user's, default the shipped one)
    patched per run: task, controller, ``machine``, ``commissioning``."""

    cab: str  #: HOST:PORT of the cab (PROTOCOL.md port 47801)
    listen: str = "127.0.0.1:47800"  #: HOST:PORT the daemon binds (where the cab sends)
    machine: str = DEFAULT_MACHINE  #: a shipped name or a YAML path
    base_config: Path = SHIPPED
    commissioning: Path | None = None
    arm_timeout: float = 60.0  #: wall s for the operator to give enable before a run gives up


def cab_daemon_config(
    target: CabTarget, task: Mapping[str, Any], spec: ControllerSpec, folder: Path
) -> Path:
    """``folder/daemon.yaml``: the base config with this run's task, controller, overrides,
    machine and commissioning file; paths in it made absolute."""
    data = read_base_config(target.base_config)
    data["machine"] = machine_value(target.machine)
    if target.commissioning is not None:
        data["commissioning"] = str(target.commissioning.resolve())
    data.update(spec.daemon)
    data.pop("telemetry", None)  # given on the command line: the run's own file
    control = dict(data.get("control") or {})
    control["task"] = dict(task)
    control["controller"] = dict(spec.controller)
    data["control"] = control
    path = folder / "daemon.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


async def _run_cab(
    spec: ControllerSpec,
    path_name: str,
    task_config: Mapping[str, Any],
    folder: Path,
    target: CabTarget,
    ctx: MachineContext,
) -> RunResult:
    """One daemon against ``target`` until a terminal state; results from its telemetry.
    Raises :class:`OperatorReleasedError` (after stopping the daemon and saving its log)."""
    folder.mkdir(parents=True, exist_ok=True)
    for stale in [*folder.glob("daemon-*.log"), *folder.glob("telemetry-*.csv"),
                  folder / "evaluation-error.txt"]:  # fmt: skip
        stale.unlink(missing_ok=True)  # the daemon appends to an existing telemetry file
    task = build_task(task_config, ctx)
    config = cab_daemon_config(target, task_config, spec, folder)
    telemetry = folder / "telemetry-0.csv"
    daemon = DaemonProcess(
        "--config", str(config), "--listen", target.listen, "--cab", target.cab,
        "--telemetry", str(telemetry), "--log-level", "info",
    )  # fmt: skip
    # wall s: a real cab runs at 1x; approach (< 20 s) + task + arming, generous
    timeout = target.arm_timeout + 3.0 * (task.duration + 20.0)
    t0 = time.monotonic()
    state, error, metrics, event, released = None, None, {}, {}, None
    codes: list[int] = []
    try:
        await daemon.start()
        event = await wait_outcome(daemon, timeout, target.arm_timeout)
        state = str(event["state"])
    except OperatorReleasedError as exc:
        released = exc
    except Exception as exc:  # this run's result, never the whole matrix's
        error = error_text(exc)
    finally:
        if daemon.proc is not None:
            codes.append(await daemon.stop(signal.SIGTERM))
        (folder / "daemon-0.log").write_text(daemon.stderr_text())
    if released is not None:
        raise released
    wall = time.monotonic() - t0
    if error is None and state != "done":
        reason = {k: v for k, v in event.items() if k not in ("event", "timestamp", "level")}
        error = f"ended in {state}: {json.dumps(reason, default=str)[:300]}"
    result = RunResult(
        spec.name, path_name, "cab", error is None, metrics, error, folder, wall, codes, state,
        startup_failed=error is not None and "did not get ready" in error,
    )  # fmt: skip
    _evaluate_run(result, telemetry, config, task, ctx)
    return result


def _evaluate_run(
    result: RunResult, telemetry: Path, config: Path, task: Trajectory, ctx: MachineContext
) -> None:
    """Fill ``result``'s machine time and (when it reached done) its eq 33 metrics from the
    daemon's telemetry and its configuration's approach limits."""
    try:
        tel = read_telemetry(telemetry) if telemetry.exists() else None
    except Exception:  # an empty or cut file: no machine time known
        tel = None
    if tel is not None and tel.size > 1:
        result.machine_s = float(tel["t"][-1] - tel["t"][0])
    if result.error is not None:
        return
    try:
        if tel is None:
            raise ValueError(f"no telemetry in {telemetry}")
        control = yaml.safe_load(config.read_text())["control"]
        approach = ApproachLimits.from_config(
            Section(control, str(config)).section("approach", None), ctx.joints
        )
        result.metrics = evaluate_telemetry(tel, task, approach, ctx)
    except Exception as exc:  # a run that cannot be evaluated is reported, with its cause
        result.error = f"evaluation: {type(exc).__name__}: {exc}"
        result.ok = False
        (result.folder / "evaluation-error.txt").write_text(traceback.format_exc())


# --- table and figures ---------------------------------------------------------------------


SET_TITLES: dict[str, str] = {
    "tuning": "Tuning set (the paths the gain search scores)",
    "held_out": "Held-out set (never seen by the tuning)",
    "shipped": "Shipped extras (the line and dig from before the split)",
    "other": "Other paths",
}


OPTIONS = ("damping", "contour")
"""The options beyond the paper (:attr:`ControllerSpec.options`), in the order they are named."""


def _order(specs: Sequence[ControllerSpec]) -> list[ControllerSpec]:
    """Table 2's column order (hybrid, PD with compensation, manufacturer PD), the paper's
    controllers first, then the same with damping, then with damping and contour feedback."""

    def key(c: ControllerSpec) -> tuple[int, tuple[int, ...], int]:
        kind = list(LABELS).index(c.kind) if c.kind in LABELS else 9
        return len(c.options), tuple(OPTIONS.index(o) for o in c.options), kind

    return sorted(specs, key=key)


def aggregate(results: Sequence[RunResult]) -> list[dict[str, Any]]:
    """Per network condition x path x controller, over its HIL seeds: ``runs``, ``ok`` (runs
    that reached done and were scored), ``seeds`` and ``stats``: per metric (``path``,
    ``trajectory`` m; ``power <band>`` of ``path_power_cm2``, cm^2) the ``mean``, ``min``,
    ``max`` and ``std`` (population) over the scored runs (None when none was)."""
    groups: dict[tuple[str, str, str], list[RunResult]] = {}
    for r in results:
        groups.setdefault((r.faults, r.path, r.controller), []).append(r)
    out = []
    for (fault, path, controller), runs in groups.items():
        good = [r for r in runs if r.ok]
        values = {
            "path": [r.metrics["path"] for r in good],
            "trajectory": [r.metrics["trajectory"] for r in good],
            **{f"power {b}": [r.metrics["path_power_cm2"][b] for r in good] for b in BANDS},
        }
        stats = {k: _stats(v) for k, v in values.items()}
        out.append({
            "faults": fault, "path": path, "path_set": set_of(path), "controller": controller,
            "runs": len(runs), "ok": len(good), "seeds": [r.seed for r in runs],
            "stats": stats,
        })  # fmt: skip
    return out


def _stats(v: Sequence[float]) -> dict[str, float] | None:
    if not v:
        return None
    return {"mean": float(np.mean(v)), "min": float(np.min(v)), "max": float(np.max(v)),
            "std": float(np.std(v))}  # fmt: skip


def _cell(stat: Mapping[str, float] | None, scale: float, fmt: str, spread: bool) -> str:
    if stat is None:
        return "failed"
    mean = format(stat["mean"] * scale, fmt)
    if not spread:
        return mean
    return f"{mean} ({format(stat['min'] * scale, fmt)}-{format(stat['max'] * scale, fmt)})"


def table_markdown(results: Sequence[RunResult], specs: Sequence[ControllerSpec]) -> str:
    """Table 2 per path set (tuning, held-out, shipped) and network condition: one row per
    path x controller with the eq 33 RMSEs (cm) and the path error's power in each band of
    :data:`revnm_tools.metrics.BANDS` (cm^2), each the mean over the HIL seeds and, with
    more than one seed, (min-max) over them; on the hybrid row the ratios hybrid / PD with
    compensation of the mean path and trajectory RMSEs, when both ran with the same options
    (a damped hybrid against the damped PD-comp: what the model buys apart from what damping
    buys)."""
    order = _order(specs)
    by_kind = {(c.kind, c.options): c.name for c in order}
    pairs = [
        o
        for o in dict.fromkeys(c.options for c in order)
        if ("hybrid", o) in by_kind and ("pd_compensated", o) in by_kind
    ]
    ratio = bool(pairs)
    stats = {(a["faults"], a["path"], a["controller"]): a for a in aggregate(results)}
    seeds = sorted({r.seed for r in results if r.seed is not None})
    spread = len(seeds) > 1
    lines: list[str] = []
    for fault in dict.fromkeys(r.faults for r in results):
        for set_name, title in SET_TITLES.items():
            paths = [p for p in dict.fromkeys(r.path for r in results) if set_of(p) == set_name]
            if not paths:
                continue
            seeds_text = (
                f"HIL seeds {', '.join(map(str, seeds))}: mean (min-max) over the seeds"
                if spread
                else f"HIL seed {seeds[0]}"
                if seeds
                else "the cab's runs"
            )
            lines.append(f"**{title}** (network: {fault}; {seeds_text}), "
                         "RMSE of eq 33 and power of the signed path error\n")  # fmt: skip
            head = ["path", "controller", "path RMSE, cm", "trajectory RMSE, cm",
                    *(f"path error {b}, cm²" for b in BANDS)]  # fmt: skip
            head += ["hybrid / PD-comp, path", "hybrid / PD-comp, trajectory"] if ratio else []
            lines.append("| " + " | ".join(head) + " |")
            lines.append("|" + "|".join("---" for _ in head) + "|")
            for path in paths:
                for c in order:
                    a = stats.get((fault, path, c.name))
                    if a is None:
                        continue
                    row = [path, f"{c.label} (`{c.name}`)"]
                    note = "" if a["ok"] == a["runs"] else f" [{a['ok']}/{a['runs']} scored]"
                    st = a["stats"]
                    row.append(_cell(st["path"], 100.0, ".2f", spread) + note)
                    row.append(_cell(st["trajectory"], 100.0, ".2f", spread))
                    row += [_cell(st[f"power {b}"], 1.0, ".3g", spread) for b in BANDS]
                    if ratio:
                        row += [_ratio(stats, fault, path, by_kind, m, c.options)
                                if c.kind == "hybrid" and c.options in pairs else ""
                                for m in ("path", "trajectory")]  # fmt: skip
                    lines.append("| " + " | ".join(row) + " |")
            if ratio:
                lines.append("")
                lines += [_ratio_summary(stats, fault, paths, by_kind, d) for d in pairs]
            lines.append("")
    return "\n".join(lines)


def _ratio_summary(
    stats: Mapping[tuple[str, str, str], Mapping[str, Any]],
    fault: str,
    paths: Sequence[str],
    by_kind: Mapping[tuple[str, tuple[str, ...]], str],
    options: tuple[str, ...] = (),
) -> str:
    """One line under a set's table: the largest and the mean hybrid / PD-comp ratio over its
    paths (path and trajectory), so "on every path" reads off the largest; ``options``: of the
    pair with those options."""
    parts = []
    for metric in ("path", "trajectory"):
        ratios = {p: _ratio(stats, fault, p, by_kind, metric, options) for p in paths}
        known = {p: float(v) for p, v in ratios.items() if v != "--"}
        if not known:
            continue
        worst = max(known, key=known.__getitem__)
        parts.append(f"{metric} largest {known[worst]:.2f} ({worst}), mean "
                     f"{np.mean(list(known.values())):.2f}")  # fmt: skip
    n = sum(1 for p in paths if _ratio(stats, fault, p, by_kind, "path", options) != "--")
    both = f", both with {' and '.join(options)}," if options else ""
    pair = f"hybrid / PD-comp{both}"
    return f"{pair} over {n} of {len(paths)} paths: " + "; ".join(parts or ["--"])


def _ratio(
    stats: Mapping[tuple[str, str, str], Mapping[str, Any]],
    fault: str,
    path: str,
    by_kind: Mapping[tuple[str, tuple[str, ...]], str],
    metric: str,
    options: tuple[str, ...] = (),
) -> str:
    """hybrid / PD-comp (both with ``options``) of the means of ``metric`` on one path ("--"
    when one has none)."""
    h_name, pc_name = by_kind.get(("hybrid", options)), by_kind.get(("pd_compensated", options))
    h = (stats.get((fault, path, h_name)) or {}).get("stats", {}).get(metric)
    pc = (stats.get((fault, path, pc_name)) or {}).get("stats", {}).get(metric)
    return f"{h['mean'] / pc['mean']:.2f}" if h and pc and pc["mean"] > 0 else "--"


def _plots(
    results: Sequence[RunResult],
    out: Path,
    path_configs: Mapping[str, Mapping[str, Any]],
    ctx: MachineContext,
) -> list[str]:
    """The paper's figures per path (nominal network when it ran): joints, Cartesian, input."""
    import matplotlib  # noqa: PLC0415 (only the evaluation draws)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    written: list[str] = []
    if not results:  # (a session stopped before its first run: nothing to draw)
        return written
    fault = "none" if any(r.faults == "none" for r in results) else results[0].faults
    seeds = [r.seed for r in results if r.seed is not None]
    seed = min(seeds) if seeds else None  # one seed's runs: the figures show one of each
    for path in dict.fromkeys(r.path for r in results):
        runs = [r for r in results
                if r.path == path and r.faults == fault and r.ok and r.seed == seed]  # fmt: skip
        if not runs:
            continue
        tels = {r.controller: read_telemetry(r.folder / "telemetry-0.csv") for r in runs}
        task = build_task(path_configs[path], ctx)
        joints = ctx.joints
        # joints: reference and measured q, error on a second axis
        fig, axes = plt.subplots(len(joints), len(runs), figsize=(4.5 * len(runs), 6),
                                 squeeze=False, sharex="col")  # fmt: skip
        for col, r in enumerate(runs):
            tel, t0 = tels[r.controller], r.metrics["t_task_start"]
            keep = np.isfinite(np.asarray(tel[f"q_ref{joints[0]}"], float)) & (tel["t"] >= t0)
            t = tel["t"][keep] - t0
            for k, j in enumerate(joints):
                ax = axes[k, col]
                ax.plot(t, tel[f"q_ref{j}"][keep], "k--", lw=1, label="reference")
                ax.plot(t, tel[f"q{j}"][keep], lw=1.2, label="measured")
                ax.axvline(r.metrics["t_start"] - t0, color="0.5", lw=0.8, ls=":")
                ax.set_ylabel(f"{j}, rad")
                err = ax.twinx()
                err.plot(t, (tel[f"q{j}"] - tel[f"q_ref{j}"])[keep] * 1e3, "r", lw=0.7, alpha=0.7)
                err.set_ylabel("error, mrad", color="r")
                if k == 0:
                    ax.set_title(r.controller)
                    ax.legend(fontsize=7, loc="upper right")
            axes[-1, col].set_xlabel("s from the task start")
        fig.tight_layout()
        name = f"joints-{path}.png"
        fig.savefig(out / name, dpi=100)
        plt.close(fig)
        written.append(name)
        # Cartesian path
        fig, ax = plt.subplots(figsize=(6.5, 6))
        ref = reference_path(task)
        ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1, label="reference")
        for r in runs:
            tel = tels[r.controller]
            keep = (tel["t"] >= r.metrics["t_start"]) & (tel["t"] <= r.metrics["t_end"])
            p = ctx.kin.tip_position(joint_columns(tel[keep], "q", joints))
            ax.plot(p[:, 0], p[:, 1], lw=1.2,
                    label=f"{r.controller}: path {r.metrics['path'] * 100:.1f} cm, "
                          f"traj. {r.metrics['trajectory'] * 100:.1f} cm")  # fmt: skip
        ax.set_aspect("equal")
        ax.set_xlabel("x, m (from the boom foot)")
        ax.set_ylabel("y, m")
        ax.set_title(f"{path} ({fault})")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        name = f"cartesian-{path}.png"
        fig.savefig(out / name, dpi=100)
        plt.close(fig)
        written.append(name)
        # input u per joint, swashplate start phase shaded
        fig, axes = plt.subplots(len(joints), 1, figsize=(8, 5.5), sharex=True)
        for r in runs:
            tel, t0 = tels[r.controller], r.metrics["t_task_start"]
            keep = tel["t"] >= t0
            for k, j in enumerate(joints):
                axes[k].plot(tel["t"][keep] - t0, tel[f"u{j}"][keep], lw=1, label=r.controller)
        tel, t0 = tels[runs[0].controller], runs[0].metrics["t_task_start"]
        starting = np.asarray(tel["start_phase"] == "starting") & (tel["t"] >= t0)
        for k, j in enumerate(joints):
            axes[k].fill_between(tel["t"] - t0, 0, 1, where=starting, color="gold", alpha=0.4,
                                 transform=axes[k].get_xaxis_transform(),
                                 label=f"start phase ({runs[0].controller})")  # fmt: skip
            axes[k].set_ylabel(f"u {j}")
            axes[k].grid(alpha=0.3)
        axes[0].legend(fontsize=7)
        axes[-1].set_xlabel("s from the task start")
        fig.tight_layout()
        name = f"input-{path}.png"
        fig.savefig(out / name, dpi=100)
        plt.close(fig)
        written.append(name)
        if path_configs[path].get("kind") == "line":
            written.append(_deviation_plot(runs, tels, ref, out, path, fault, ctx))
    return written


def _deviation_plot(
    runs: Sequence[RunResult],
    tels: Mapping[str, np.ndarray],
    ref: np.ndarray,
    out: Path,
    path: str,
    fault: str,
    ctx: MachineContext,
) -> str:
    """``deviation-<path>.png`` for a straight path: the error across the path (signed,
    positive to the left of the direction of travel) and along it (measured minus reference
    arc length: negative = behind), cm, against the measured tip's arc length along the path
    (m), one line per controller; on equal axes the path is a thin strip."""
    import matplotlib.pyplot as plt  # noqa: PLC0415 (only the evaluation draws)

    fig, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    for r in runs:
        tel = tels[r.controller]
        keep = (tel["t"] >= r.metrics["t_start"]) & (tel["t"] <= r.metrics["t_end"])
        p = ctx.kin.tip_position(joint_columns(tel[keep], "q", ctx.joints))
        p_ref = np.stack([tel["p_refx"][keep], tel["p_refy"][keep]], -1).astype(float)
        cross, arc = polyline_projection(p, ref)
        _, arc_ref = polyline_projection(p_ref, ref)
        label = f"{r.controller}: path {r.metrics['path'] * 100:.2f} cm"
        axes[0].plot(arc, cross * 100.0, lw=1.1, label=label)
        axes[1].plot(arc, (arc - arc_ref) * 100.0, lw=1.1, label=r.controller)
    axes[0].set_ylabel("across the path, cm\n(+: left of travel)")
    axes[1].set_ylabel("along the path, cm\n(+: ahead of the reference)")
    axes[1].set_xlabel("arc length along the reference path, m")
    for ax in axes:
        ax.axhline(0.0, color="k", lw=0.6)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    axes[0].set_title(f"{path} ({fault}): deviation against arc length")
    fig.tight_layout()
    name = f"deviation-{path}.png"
    fig.savefig(out / name, dpi=100)
    plt.close(fig)
    return name


def _versions() -> dict[str, str]:
    out = {"python": platform.python_version(), "numpy": np.__version__}
    for dist in ("revnm", "scipy", "matplotlib", "onnxruntime"):
        with contextlib.suppress(metadata.PackageNotFoundError):
            out[dist] = metadata.version(dist)
    return out


def write_report(
    results: Sequence[RunResult],
    specs: Sequence[ControllerSpec],
    out: Path,
    args: dict,
    command: Sequence[str] = (),
    path_configs: Mapping[str, Mapping[str, Any]] | None = None,
    ctx: MachineContext | None = None,
) -> str:
    """report.json, table.md and the figures into ``out``; returns the table."""
    path_configs = PATHS if path_configs is None else path_configs
    ctx = ctx or default_context()
    table = table_markdown(results, specs)
    (out / "table.md").write_text(table + "\n")
    figures = _plots(results, out, path_configs, ctx)
    scenarios = {k: (v.read_text() if v else None) for k, v in FAULTS.items()}
    report = {
        "created": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "command": " ".join(shlex.quote(a) for a in (command or sys.argv)),
        "arguments": args,
        "versions": _versions(),
        "metric": {
            "definition": "eq 33; see revnm_tools.evaluation module docstring",
            "path_step_s": PATH_STEP,
            "start_quanta": START_QUANTA,
            "start_rule": "first row where any joint the reference moves has moved "
            "start_quanta quanta; at least min(MIN_ROWS, half the task's rows) rows",
            "min_rows": MIN_ROWS,
            "power_bands_hz": BANDS,
            "power_units": "cm^2 (signed cross-track error, Welch PSD integrated over the band)",
            "spread": "min-max over the HIL seeds (report.json aggregate: also std)",
            "units": "m (RMSE), rad (joint_rmse), s (times)",
        },
        "controllers": {
            c.name: {"source": c.source, "controller": dict(c.controller), "daemon": dict(c.daemon)}
            for c in specs
        },
        "machine": {
            "name": ctx.machine.name,
            "digest": ctx.machine.digest,
            "source": str(ctx.machine.source),
        },
        "commissioning": ctx.commissioning.source if ctx.commissioning else None,
        "paths": {p: dict(path_configs[p]) for p in dict.fromkeys(r.path for r in results)},
        "scenarios": {f: scenarios.get(f) for f in dict.fromkeys(r.faults for r in results)},
        "daemon_configs": {
            r.folder.name: yaml.safe_load((r.folder / "daemon.yaml").read_text())
            for r in results
            if (r.folder / "daemon.yaml").exists()
        },
        "path_sets": {k: list(v) for k, v in PATH_SETS.items()},
        "runs": [r.summary() for r in results],
        "aggregate": aggregate(results),
        "figures": figures,
    }
    (out / "report.json").write_text(json.dumps(report, indent=2, default=str))
    return table


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--controllers",
        nargs="+",
        default=["pd", "pd_compensated"],
        help="tuned controller names (files in the tuned folder) or YAML paths",
    )
    parser.add_argument("--tuned-dir", type=Path, default=TUNED_DIR)
    parser.add_argument(
        "--path-set",
        choices=SET_NAMES,
        default=None,
        help="a named set of paths (revnm_tools.path_sets): tuning (what the tuner scores), "
        "held_out (never tuned on), shipped (line, dig) or all (default, when no --paths)",
    )
    parser.add_argument(
        "--paths",
        nargs="+",
        default=None,
        choices=list(PATHS),
        help="evaluation paths by name, any set (with --cab: placed in the machine's "
        "workspace); with --path-set: added to the set",
    )
    parser.add_argument(
        "--faults",
        nargs="+",
        default=["none"],
        choices=list(FAULTS),
        help="bench network conditions (not with --cab)",
    )
    parser.add_argument("--pacing", choices=("lockstep", "realtime"), default="lockstep")
    parser.add_argument("--seed", type=int, default=0, help="HIL seed (noise, faults)")
    parser.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        default=None,
        help="several HIL seeds: every run once per seed; the table reports mean (min-max) "
        "over them (default: --seed alone)",
    )
    parser.add_argument("--jobs", type=int, default=1, help="sessions run at once")
    parser.add_argument("--out", type=Path, default=None, help="output folder")
    add_cab_arguments(parser)
    args = parser.parse_args(argv)
    paths = select_paths(args.path_set, args.paths)
    seeds = list(dict.fromkeys(args.seeds)) if args.seeds else [args.seed]
    try:
        ctx, cab = cab_from_arguments(parser, args)
        path_configs = paths_for(ctx, workspace=cab is not None)
        specs = [load_controller(c, args.tuned_dir) for c in args.controllers]
    except (ConfigError, ValueError, OSError) as exc:
        print(f"revnm-evaluate: {exc}", file=sys.stderr)
        return 2
    for spec in specs:  # gains belong to a machine: say so when they come from another
        if spec.machine_digest not in (None, ctx.machine.digest):
            note = f"{spec.source} was tuned on {spec.machine} ({spec.machine_digest[:12]})"
            print(f"revnm-evaluate: note: {note}, not {ctx.machine.name}", file=sys.stderr)
    if cab is not None and args.faults != ["none"]:
        parser.error("--faults is the bench's: with --cab the network is the cab's")
    if cab is not None and len(seeds) > 1:
        parser.error("--seeds are the bench's HIL seeds: with --cab the noise is the cab's")
    out = args.out or Path(tempfile.mkdtemp(prefix="revnm-eval-"))
    out.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    results = asyncio.run(
        run_matrix(specs, paths, args.faults, out, pacing=args.pacing, jobs=args.jobs,
                   seeds=seeds, path_configs=path_configs, cab=cab, ctx=ctx)
    )  # fmt: skip
    command = sys.argv if argv is None else [sys.argv[0], *argv]
    arguments = {k: str(v) for k, v in vars(args).items()}
    table = write_report(results, specs, out, arguments, command, path_configs, ctx)
    print()
    print(table)
    print(f"report.json, table.md and figures in {out} ({time.monotonic() - started:.0f} s)")
    complete = len(results) == len(specs) * len(paths) * (
        1 if cab else len(args.faults) * len(seeds)
    )
    return 0 if complete and all(r.ok for r in results) else 1


def select_paths(path_set: str | None, paths: Sequence[str] | None) -> list[str]:
    """The paths of ``--path-set`` and ``--paths``: the set's, then the named ones it lacks;
    neither given: every set (``all``)."""
    chosen = list(paths_of(path_set)) if path_set else [] if paths else list(paths_of("all"))
    return chosen + [p for p in dict.fromkeys(paths or ()) if p not in chosen]


def add_cab_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of a tool that drives a cab (COMMISSIONING_API section 3)."""
    group = parser.add_argument_group(
        "a cab (the cab computer or a revnm-hil somebody started; without --cab: the bench)"
    )
    group.add_argument("--cab", metavar="HOST:PORT", default=None,
                       help="the cab computer, where the daemon sends its commands")  # fmt: skip
    group.add_argument("--listen", metavar="HOST:PORT", default="127.0.0.1:47800",
                       help="where the cab sends its states (the daemon binds it)")  # fmt: skip
    group.add_argument("--machine", metavar="NAME|FILE", default=DEFAULT_MACHINE,
                       help="machine description (shipped name or YAML)")  # fmt: skip
    group.add_argument("--base-config", type=Path, default=SHIPPED,
                       help="the daemon config each run patches (task, controller)")  # fmt: skip
    group.add_argument("--commissioning", type=Path, default=None,
                       help="commissioning file of the machine (revnm-identify)")  # fmt: skip
    group.add_argument("--arm-timeout", type=float, default=60.0,
                       help="wall s to wait for operator enable (then stop)")  # fmt: skip


def cab_from_arguments(
    parser: argparse.ArgumentParser, args: argparse.Namespace
) -> tuple[MachineContext, CabTarget | None]:
    """The machine and (with ``--cab``) the cab of :func:`add_cab_arguments`' options. Without
    ``--cab`` the bench rig emulates the shipped 39 t: another machine needs a cab (a
    ``revnm-hil --machine X`` started for it)."""
    if args.cab is None:
        if (
            args.commissioning is not None
            or args.base_config != SHIPPED
            or (load_machine(args.machine).name != DEFAULT_MACHINE)
        ):
            parser.error(
                "--machine, --commissioning and --base-config need --cab: the bench rig runs the "
                f"shipped {DEFAULT_MACHINE} (start revnm-hil --machine X and pass --cab HOST:PORT)"
            )
        return default_context(), None
    ctx = MachineContext.load(args.machine, args.commissioning)
    if not args.base_config.is_file():
        raise ConfigError(str(args.base_config), "", "no such daemon config file")
    cab = CabTarget(args.cab, args.listen, str(args.machine), args.base_config,
                    args.commissioning, args.arm_timeout)  # fmt: skip
    return ctx, cab


if __name__ == "__main__":
    sys.exit(main())
