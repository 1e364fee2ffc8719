"""Fair gain tuning: the same search, with the same budget, for every controller.

Search (identical for every controller; only the parameter box differs, see :data:`BOXES`):

1. evaluation 1: the controller's starting point, so tuning never ends worse than what was
   there: ``--start shipped`` (:data:`BASES`: the shipped gains for the two PD baselines, the
   hybrid's defaults) or ``--start tuned`` (each controller's current tuned configuration, a
   parameter it lacks from :data:`BASES`: a warm start, for all controllers alike);
2. then a quarter of the budget's evaluations (:func:`sobol_points`: a power of two, 1-32;
   8 of 60; with a budget in machine minutes, of what it pays for at the first evaluation's
   cost) as scrambled Sobol points (``scipy.stats.qmc.Sobol``, seeded) over the box, mapped
   per parameter linearly or log-uniformly (gains: log scale);
3. the rest of the budget: coordinate refinement around the best point in the unit cube: for
   each joint move of the box (:data:`JOINT_MOVES`: parameters that pay only together, moved
   at once), then each parameter in turn, try best +- step (clipped to the box; a point
   already run is not run again), keep any improvement and, where a joint move improved,
   step on in its direction while it improves (a pattern move; ``--pattern all``: along every
   direction); after a round without improvement the step halves (0.125, 0.0625, ...). A box
   without a joint move is searched as before joint moves existed.

Objective (m): RMSE_path + RMSE_trajectory of eq 33 (:mod:`revnm_tools.evaluation`), the mean
over the tuning set (:data:`OBJECTIVE_PATHS`: the paper's simulation circle, 2 laps, and
experiment circle, 1 lap, a fast lift stroke and a slow S curve), lockstep pacing, nominal
network, HIL seed 0; ``--band-weight W`` adds W x the mean RMS of the path error's 1-3 Hz band
(:func:`score_of`; from the 1.93 cm contour hybrid, W = 2 found no point of a lower score in
60 evaluations: docs/PRECISION.md, "Starts from rest and the supply"). A run that does not
reach ``done`` (trip, fault, timeout, crash) or cannot be evaluated scores +inf; a daemon or
HIL that does not start stops the tuning (:class:`BenchError`): that is the bench's fault (or a
box outside what the configuration accepts), never the controller's; a run ended by a tick
overrun (the shared computer's scheduler) is rerun, at most twice
(:func:`revnm_tools.evaluation.run_one`), and still counts as one evaluation.

``--sampler tpe`` replaces steps 2-3 by Optuna's TPE (multivariate, seeded, ask-and-tell;
the starting point first, :data:`TPE_STARTUP` points before it models): the same box, budget
and objective. Compared at equal budgets (``python -m revnm_tools.sampler_comparison
--controller pd --budget-minutes 8 --seeds 0 1``: the 39 t bench HIL through ``--cab``, 6-7
evaluations of ~1.1 machine minutes each), the best objective reached was Sobol 17.87 / 17.10
cm (seeds 0 / 1) and TPE 17.79 / 17.73 cm, from starting points of 17.6-17.9 cm (the shipped
gains; the spread is the start pose a shared cab leaves); only Sobol (seed 1) improved on its
start, so Sobol + coordinate search stays the default. The comparison is small (the
computer is shared): rerun it with real budgets before concluding more.

Budget: ``--budget N`` closed-loop evaluations (default 60) and/or ``--budget-minutes M`` of
machine time (the runs' telemetry ``t`` span, approach and overrun reruns included; an
evaluation that the rest of the budget cannot pay for at the mean cost so far is not started).
On a real machine an evaluation (the four paths, approaches included) costs about 1.8 machine
minutes.

On a machine (``--cab HOST:PORT --listen HOST:PORT --machine FILE [--base-config FILE]
[--commissioning FILE] --out-dir DIR``, see :func:`revnm_tools.evaluation.add_cab_arguments`):
one revnm-daemon at a time against that cab, the user's daemon config patched per run, the
paths placed in the machine's workspace (:func:`revnm_tools.evaluation.workspace_paths`), the
results read from the daemon's telemetry. An operator release (status bit 1 cleared: the
daemon goes to ``armed_holding``), or no enable within ``--arm-timeout`` s, stops the tuning
cleanly: the best so far is written (``stopped`` in its ``tuning`` section), the remaining
controllers are not tuned.

Writes ``<out-dir>/<controller>.yaml`` (default ``daemon/revnm_daemon/configs/tuned``: the
best controller section, with a header naming the search, budget, seed, objective and date;
its ``tuning`` section records the machine's name and digest and, for the hybrid, the model's
sha256) and ``<controller>.json`` (every evaluation). ``revnm_tools.evaluation`` reads these.

Usage: tools/tune_gains.py pd [--budget 60] [--budget-minutes M] [--sampler sobol|tpe]
[--pattern joint|all] [--band-weight 0] [--seed 0] [--start shipped|tuned] [--jobs 1]
[--out-dir DIR] [--cab HOST:PORT ...]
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

from revnm.config import ConfigError
from revnm.control.controllers import CONTROLLER_KINDS
from revnm_daemon.config import DEFAULT_MODEL, model_file
from revnm_tools.closed_loop import SHIPPED
from revnm_tools.evaluation import (
    TUNED_DIR,
    CabTarget,
    ControllerSpec,
    MachineContext,
    OperatorReleasedError,
    RunResult,
    add_cab_arguments,
    cab_from_arguments,
    default_context,
    paths_for,
    run_one,
)
from revnm_tools.metrics import RINGING_BAND
from revnm_tools.path_sets import PATH_SETS

OBJECTIVE_PATHS: tuple[str, ...] = PATH_SETS["tuning"]
"""The evaluation's tuning set (:mod:`revnm_tools.path_sets`: one definition): both circles
of the paper, since tuned on the simulation circle alone the PD gains went up until the boom
oscillated on the experiment circle (higher in the workspace, slower), 4-5 times the path
error of the shipped gains there; and two strokes, since tuned on the circles alone the
hybrid kept a fraction of its arm's dead-zone inverse and no integral, which left joints
starting slowly from rest, or driven near their rate limits, behind (docs/PRECISION.md). The
held-out set (and the shipped line and dig) stay unseen."""
SOBOL_SHARE = 0.25
"""Share of a search's evaluations the Sobol phase may take; the rest refines. It was 32 of
60 (and of what 30 machine minutes pay for). Every improvement in nine warm-started re-tunings
of the 39 t came from the refinement, and on the 22 t through the commissioning flow (30
machine minutes: 17 evaluations of the four tuning paths) 16 Sobol points left no evaluation
to refine: hybrid 7.13 cm, PD-comp 11.78 cm; 8 points, 5.00 / 7.57 cm; 4 points, 4.44 / 7.37
cm (docs/COMMISSIONING_22T.md)."""
MAX_SOBOL_POINTS = 32
"""The Sobol phase's size for budgets of 128 evaluations or more."""
FIRST_STEP = 0.125
"""Initial coordinate step, in unit-cube coordinates (1/8 of each parameter's range)."""
PATTERNS = ("joint", "all")
"""``--pattern``: the directions a pattern move steps on along, the joint moves (default) or
every direction. On the 22 t through the wire (30 machine minutes, docs/PRECISION.md, "The
tuner's joint move") pattern moves along every parameter without a joint move cost (the
damped hybrid 4.05 cm against 3.59 for the search without them: each step on is an evaluation
the next parameter does not get), and with the joint move the two were level (3.11 / 3.01
against 3.25 / 2.84 for the damped and contour hybrid). On the 39 t contour hybrid, from the
same start, the default reached 1.87 cm against 1.93 with ``all`` (docs/PRECISION.md, "The
default search from the pre-grid start")."""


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
# The damping option (revnm.control.damping: high-passed load-pressure feedback, command per
# 100 bar) is tuned as its own variant of each kind, ``<kind>_damped``, by the same search and
# budget with three more parameters: Table 2 then shows what damping buys apart from what the
# model buys (issue 14). Gains log-uniform over two decades (0.01 is practically off; above
# about 1 the feedback fights the load on the 39 t), the corner one number for both joints.
DAMPED = "_damped"
_DAMPING = [
    Param("pressure_gain.boom", 0.01, 1.0),
    Param("pressure_gain.arm", 0.01, 1.0),
    Param("pressure_cutoff.*", 0.1, 2.0),
]
BOXES.update({f"{kind}{DAMPED}": box + _DAMPING for kind, box in list(BOXES.items())})
# Cross-coupled contour control (revnm.control.contour: feedback of the tip's error across the
# path through the tip Jacobian, with integral) on top of the damped variant, ``<kind>_contour``
# (issue 14), four more parameters: the proportional gain per joint (u per rad of the joint
# move that cancels the cross-track error; 0.1 is practically off, above about 10 it rings on
# the experiment circle), the integral's gain and its clamp, one number each for both joints.
# Not the low pass of the proportional part (``contour_cutoff``): in the box (0.2-25 Hz, from
# 20, practically none) 100 evaluations left the hybrid's objective where it was (3.47 cm,
# cutoff at the box's top) and PD-comp's worse (6.13 against 5.70 cm: one more dimension for
# the same budget), so it stays a manual option, off (docs/PRECISION.md).
# They come first in the box: the variant starts from the tuned damped gains (``--start
# tuned``), and the coordinate refinement goes through the box in order, so at the shared
# budget its four new numbers are refined before the parent's, which were refined already.
# With a dead-zone inverse (pd_compensated, hybrid) the contour variant also tunes where the
# inverse takes its side from (``compensation_switch`` per joint, 0: the PD sum as in the
# paper, 1: the reference's direction, revnm.control.controllers.DeadZoneCompensatedPD; first
# of all, from 0): the other part of a slow, steady joint motion's error that the joint-space
# PD leaves standing (issue 14; the sweep in docs/PRECISION.md).
# Before those, the joint-space integral action (revnm.control.damping: ``ki`` per joint, u per
# rad s, its share clamped at ``integral_limit`` 0.2, held by the start logic): the slow bias a
# PD of the hybrid's gain leaves on a slow stroke or near the rate limits. Log-uniform, so never
# quite off; the start is 3 on both joints (BASES; kp / ki of 3-7 s for the hybrid's kp), where
# a manual sweep of the contour hybrid found it (docs/PRECISION.md): it cut the held-out fast
# stroke, ramp and S curve by 20-26 % and cost the experiment circle 15 %, which is why a
# tuning set of the circles alone never wanted it.
# The contour integral's gain (u per rad s of the cross-track error mapped to the joints)
# spans 0.5-100: a 1 cm bias across the path is about 1.5 mrad of joint motion at the 39 t's
# reach, so removing it within a second or two takes 10-30, and the old box's top (10) with
# its start (0.5: 0.0008 u per second for that bias) left it practically off. Its start is 10
# (BASES).
CONTOUR = "_contour"
_CONTOUR = [
    Param("contour_gain.boom", 0.1, 20.0),
    Param("contour_gain.arm", 0.1, 20.0),
    Param("contour_ki.*", 0.5, 100.0),
    Param("contour_limit.*", 0.01, 0.2),
]
_SWITCH = [
    Param("compensation_switch.boom", 0.0, 1.0, log=False),
    Param("compensation_switch.arm", 0.0, 1.0, log=False),
]
_INTEGRAL = [Param("ki.boom", 0.3, 10.0), Param("ki.arm", 0.3, 10.0)]
# First of all, the moment-arm gain schedule (revnm.control.schedule: the feedback's gain as
# (J(q_ref) / J(q_mid)) ^ exponent, J the cylinder's moment arm; 0 = off), linear 0-2 per joint,
# from 1 (BASES: feedback on the piston's error, where the crossover stays put as the boom
# rises; a hand sweep on the 39 t found it let the boom's kp go from 20 to 30, one step of the
# refinement, without the experiment circle's ringing: docs/PRECISION.md, "The moment arm").
_SCHEDULE = [
    Param("schedule_exponent.boom", 0.0, 2.0, log=False),
    Param("schedule_exponent.arm", 0.0, 2.0, log=False),
]
# Then the supply-deficit feedforward (revnm.control.supply: the spool opened further
# while the supply stands below the pressure of the chamber the joint must fill, the
# open-centre bypass's load-dependent breakaway; command per 100 bar, linear from 0 = off,
# which is where the warm start has it) and its margin (Pa, one number for both joints).
_SUPPLY = [
    Param("supply_gain.boom", 0.0, 2.0, log=False),
    Param("supply_gain.arm", 0.0, 2.0, log=False),
    Param("supply_margin.*", 0.0, 3.0e6, log=False),
]
_DEAD_ZONE_INVERSE = tuple(k for k in CONTROLLER_KINDS if k != "pd")
"""The kinds with a dead-zone inverse (whose contour variant tunes its switch)."""
BOXES.update(
    {
        f"{k}{CONTOUR}": _SCHEDULE
        + _SUPPLY
        + _INTEGRAL
        + (_SWITCH if k in _DEAD_ZONE_INVERSE else [])
        + _CONTOUR
        + BOXES[f"{k}{DAMPED}"]
        for k in CONTROLLER_KINDS
    }
)
"""Search box per controller kind (see the comment above)."""


@dataclass(frozen=True)
class JointMove:
    """A direction of the refinement that moves several parameters at once: ``weights`` maps
    box keys to their share of one step (in unit-cube coordinates: 1 is a whole step)."""

    name: str
    weights: tuple[tuple[str, float], ...]

    def vector(self, params: Sequence[Param]) -> np.ndarray:
        """The move's direction in the unit cube of ``params`` (every key must be there)."""
        keys = [p.key for p in params]
        v = np.zeros(len(params))
        for key, weight in self.weights:
            v[keys.index(key)] = weight
        return v


_DAMPING_WITH_GAIN = (
    ("pressure_gain.boom", 1.0), ("pressure_gain.arm", 1.0),
    ("kp.boom", 1.0 / 3.0), ("kp.arm", 1.0 / 3.0),
)  # fmt: skip
JOINT_MOVES: tuple[JointMove, ...] = (JointMove("damping with gain", _DAMPING_WITH_GAIN),)
"""Parameters that pay only together, so that a search stepping one at a time cannot find
them (docs/PRECISION.md, "The loop's limit"): the pressure feedback damps the oil column's
resonance, which is what holds kp down, so more damping pays only with more gain, and more
gain only with more damping. On the 39 t's tuning set pressure gain 0.1 -> 0.3 alone gave
2.60 -> 2.57 cm, kp x 1.3 alone 3.58, the two together 2.41; on the 22 t through the wire
pressure gain 0.6 with kp x 1.3 3.13 against 3.93 (alone 3.40 / 5.08). One step of 1/8 moves
both joints' pressure gains x 1.78 (their box spans two decades) and their kp x 1.14 (a third
of a step: their box spans 25 x), so the 39 t's pair is two steps (the pattern move takes
the second at once; re-tuning the contour hybrid, it went three, to pressure gain 0.56 with kp
x 1.50: docs/PRECISION.md, "The tuner's joint move"). A box without all of a move's keys does
not have the move."""


def joint_moves(kind: str) -> list[JointMove]:
    """The :data:`JOINT_MOVES` whose keys are all in ``kind``'s box (the damped and contour
    variants: the move needs the pressure feedback's gains)."""
    keys = {p.key for p in BOXES[kind]}
    return [m for m in JOINT_MOVES if all(key in keys for key, _ in m.weights)]


def kind_of(name: str) -> str:
    """The controller kind of a tuned variant's name (``hybrid_damped``, ``hybrid_contour``
    -> ``hybrid``)."""
    return name.removesuffix(CONTOUR).removesuffix(DAMPED)


def parent_of(name: str) -> str | None:
    """The variant whose tuned gains a variant starts from (``--start tuned``) and which must
    be tuned before it: ``<kind>_damped`` -> ``<kind>``, ``<kind>_contour`` ->
    ``<kind>_damped``; None for a kind."""
    if name.endswith(CONTOUR):
        return kind_of(name) + DAMPED
    return kind_of(name) if name != kind_of(name) else None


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
    damping = {
        "pressure_gain": {"boom": 0.1, "arm": 0.1},
        "pressure_cutoff": {"boom": 0.5, "arm": 0.5},
    }
    contour = {
        "contour_gain": {"boom": 1.0, "arm": 1.0},
        "contour_ki": {"boom": 10.0, "arm": 10.0},
        "contour_limit": {"boom": 0.05, "arm": 0.05},
        "ki": {"boom": 3.0, "arm": 3.0},
        "supply_gain": {"boom": 0.0, "arm": 0.0},
        "supply_margin": {"boom": 1.0e6, "arm": 1.0e6},
        "schedule_exponent": {"boom": 1.0, "arm": 1.0},
    }
    bases = {"pd": pd, "pd_compensated": comp, "hybrid": hybrid}
    damped = {f"{k}{DAMPED}": dict(v, **damping) for k, v in bases.items()}
    switch = {"compensation_switch": {"boom": 0.0, "arm": 0.0}}  # (the paper's: on the PD sum)
    contoured = {
        f"{k}{CONTOUR}": dict(
            v, **damping, **contour, **(switch if k in _DEAD_ZONE_INVERSE else {})
        )
        for k, v in bases.items()
    }
    return {**bases, **damped, **contoured}


BASES: dict[str, dict[str, Any]] = _bases()
"""Starting points (evaluation 1): the shipped gains; hybrid: them plus k1 = k2 = k3 = 0.7 /s
(the controller's default), smoothing 0.1 s, the whole inversion, no preview; a damped variant:
its kind's plus a pressure gain of 0.1 per 100 bar with a 0.5 Hz corner; a contour variant: the
damped one's plus a contour gain of 1 u/rad, an integral of 0.5 u/(rad s) clamped at 0.05
(and the dead-zone inverse's switch on the PD sum, as in the paper, the supply-deficit
feedforward off, with a 10 bar margin, and the moment-arm schedule's exponent 1)."""


def starting_point(kind: str, start: str, out_dir: Path = TUNED_DIR) -> dict[str, Any]:
    """Evaluation 1's controller section: :data:`BASES` (``shipped``) or the tuned file in
    ``out_dir`` over it (``tuned``; a key the file lacks keeps its BASES value). A variant not
    tuned yet starts from its parent's tuned file (:func:`parent_of`; plus the BASES values of
    what the parent lacks: the damping, the contour feedback)."""
    if start == "shipped":
        return BASES[kind]
    path = out_dir / f"{kind}.yaml"
    parent = parent_of(kind)
    if parent is not None and not path.is_file():
        path = out_dir / f"{parent}.yaml"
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


Stop = Callable[[list[dict[str, Any]]], bool]
"""Called before each batch with the log so far: True ends the search (a machine-time budget)."""


def sobol_points(evaluations: float) -> int:
    """The Sobol phase's size for a search of ``evaluations``: the largest power of two (Sobol
    balance properties) at most :data:`SOBOL_SHARE` of them, between 1 and
    :data:`MAX_SOBOL_POINTS`."""
    n = max(1, min(MAX_SOBOL_POINTS, int(SOBOL_SHARE * evaluations)))
    return 1 << (n.bit_length() - 1)


def search(
    objective: Objective,
    dim: int,
    budget: int,
    seed: int,
    base: np.ndarray | None,
    *,
    stop: Stop | None = None,
    log: list[dict[str, Any]] | None = None,
    batch: int = 0,
    evaluations: Callable[[list[dict[str, Any]]], float] | None = None,
    moves: Sequence[tuple[str, np.ndarray]] = (),
    names: Sequence[str] = (),
    pattern: str = "joint",
) -> list[dict[str, Any]]:
    """The documented search (module doc) over [0, 1]^dim; returns every evaluation in order.

    ``objective`` takes a batch of points (so a batch may run in parallel) and returns one
    dict per point with at least ``score`` (inf for a failed run). ``budget``: evaluations at
    most; ``stop``: ends the search early; ``log``: the list the evaluations are appended to
    (the caller keeps them when the objective raises); ``batch``: points per objective call
    (0: a phase's points at once); ``evaluations``: how many evaluations ``stop`` will allow,
    from the log once the starting point ran (:meth:`MachineBudget.evaluations`; None: ``budget``),
    which sizes the Sobol phase (:func:`sobol_points`); ``moves``: named directions in the
    unit cube (:meth:`JointMove.vector`) that each round of the refinement tries first, before
    the coordinates; ``names``: the coordinates' names in the log's phases (default x0, x1...);
    ``pattern``: step on along the joint moves only (``joint``) or every direction (``all``).
    """
    log = [] if log is None else log

    def run(points: list[np.ndarray], phase: str) -> None:
        points = points[: budget - len(log)]
        size = batch or max(len(points), 1)
        for i in range(0, len(points), size):
            if stop is not None and stop(log):
                return
            chunk = points[i : i + size]
            for x, r in zip(chunk, objective(chunk), strict=True):
                log.append({"phase": phase, "x": [float(v) for v in x], **r})

    if base is not None:
        run([np.asarray(base, float)], "base")
    expected = budget if evaluations is None or not log else min(budget, evaluations(log))
    sobol = qmc.Sobol(d=dim, scramble=True, seed=seed).random(sobol_points(expected))
    run(list(sobol), "sobol")
    names = list(names) or [f"x{k}" for k in range(dim)]
    directions = [*moves, *((names[k], np.eye(dim)[k]) for k in range(dim))]
    stepping_on = {name for name, _ in (directions if pattern == "all" else moves)}

    def spent() -> bool:
        return len(log) >= budget or (stop is not None and stop(log))

    def best_point() -> tuple[np.ndarray, float]:
        entry = min(log, key=lambda e: e["score"])
        return np.array(entry["x"]), entry["score"]

    def new(x: np.ndarray, best: np.ndarray) -> bool:
        """Moved, and not run before (a point already run costs no budget)."""
        moved = not np.allclose(x, best, rtol=0.0, atol=1e-9)
        return moved and not any(np.allclose(x, e["x"], rtol=0.0, atol=1e-9) for e in log)

    step = FIRST_STEP
    while not spent():
        before = min(e["score"] for e in log)
        if not math.isfinite(before):
            break  # nothing finished: nothing to refine around
        for name, d in directions:
            if spent():
                break
            best, score = best_point()
            steps = {sign: np.clip(best + sign * step * d, 0.0, 1.0) for sign in (1.0, -1.0)}
            candidates = {sign: x for sign, x in steps.items() if new(x, best)}
            run(list(candidates.values()), f"refine step {step:g} {name}")
            # a pattern move: on in the direction that improved, while it improves
            while name in stepping_on and not spent():
                moved, now = best_point()
                sign = next((s for s, x in candidates.items() if np.array_equal(x, moved)), None)
                if now >= score or sign is None:
                    break
                x = np.clip(moved + sign * step * d, 0.0, 1.0)
                if not new(x, moved):
                    break
                score, candidates = now, {sign: x}
                run([x], f"refine step {step:g} {name} on")
        if min(e["score"] for e in log) >= before:
            step /= 2  # a round without improvement: look closer
    return log


TPE_STARTUP = 4
"""Points before TPE models the results, the starting point the first of them (Optuna's
default 10 is a third of what a real machine's 30 minutes buy: ~30 evaluations)."""
FAILED_SCORE = 1.0
"""m told to TPE for a run that did not reach done: worse than any finished run (so TPE
learns to avoid the region), finite (TPE's density split needs numbers)."""


def search_tpe(
    objective: Objective,
    dim: int,
    budget: int,
    seed: int,
    base: np.ndarray | None,
    *,
    stop: Stop | None = None,
    log: list[dict[str, Any]] | None = None,
    batch: int = 1,
) -> list[dict[str, Any]]:
    """Optuna's TPE (multivariate, seeded) over [0, 1]^dim through its ask-and-tell interface,
    the starting point enqueued first; same contract as :func:`search`."""
    import optuna  # noqa: PLC0415 (only this sampler needs it)

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sampler = optuna.samplers.TPESampler(seed=seed, n_startup_trials=TPE_STARTUP, multivariate=True)
    study = optuna.create_study(direction="minimize", sampler=sampler)
    space = {f"x{k}": optuna.distributions.FloatDistribution(0.0, 1.0) for k in range(dim)}
    if base is not None:
        study.enqueue_trial({f"x{k}": float(v) for k, v in enumerate(base)})
    log = [] if log is None else log
    while len(log) < budget and not (stop is not None and stop(log)):
        trials = [study.ask(space) for _ in range(min(max(batch, 1), budget - len(log)))]
        points = [np.array([t.params[f"x{k}"] for k in range(dim)]) for t in trials]
        for trial, x, r in zip(trials, points, objective(points), strict=True):
            phase = "base" if base is not None and not log else "tpe"
            log.append({"phase": phase, "x": [float(v) for v in x], **r})
            score = r["score"]
            study.tell(trial, score if math.isfinite(score) else FAILED_SCORE)
    return log


SAMPLERS: dict[str, Callable[..., list[dict[str, Any]]]] = {"sobol": search, "tpe": search_tpe}
"""``--sampler``: ``sobol`` (the module doc's Sobol + coordinate search) or ``tpe``."""


def _run_entry(r: RunResult) -> dict[str, Any]:
    return {"ok": r.ok, "error": r.error, "attempts": r.attempts,
            "path": r.metrics.get("path"), "trajectory": r.metrics.get("trajectory")}  # fmt: skip


BAND = RINGING_BAND
"""The band of the path error that ``band_weight`` weighs (:data:`revnm_tools.metrics.BANDS`:
where the boom and arm ring, issue 14)."""


def band_rms(metrics: Mapping[str, Any]) -> float:
    """m: the RMS of a run's signed path error in :data:`BAND` (the root of its power, cm^2)."""
    return math.sqrt(metrics["path_power_cm2"][BAND]) / 100.0


def score_of(path: float, trajectory: float, band: float, band_weight: float = 0.0) -> float:
    """The objective of one evaluation, m: mean RMSE_path + mean RMSE_trajectory (eq 33) plus
    ``band_weight`` x the mean RMS of the path error in :data:`BAND` (0, the default: the
    paper's two figures alone, whatever the band). The band is already inside RMSE_path; a
    weight > 0 counts it again, so that the search prefers a quieter loop at equal RMS. A band
    that could not be measured (NaN: a series too short) scores inf under a weight."""
    if not band_weight:
        return path + trajectory
    return path + trajectory + band_weight * band if math.isfinite(band) else math.inf


def make_objective(
    kind: str,
    params: Sequence[Param],
    folder: Path,
    jobs: int,
    daemon: Mapping[str, Any],
    loop: asyncio.AbstractEventLoop,
    repeats: int = 1,
    *,
    cab: CabTarget | None = None,
    ctx: MachineContext | None = None,
    band_weight: float = 0.0,
) -> Objective:
    """Closed-loop objective (m): :func:`score_of` the means over :data:`OBJECTIVE_PATHS` of
    RMSE_path, RMSE_trajectory and the path error's :data:`BAND` RMS (weighed by
    ``band_weight``); inf when any of the runs fails. ``repeats`` > 1 runs every path with HIL
    seeds 0 .. repeats-1 and averages (robust against a limit cycle that starts in one run
    and not in another; the bench only). With ``cab``: the runs go to that cab, on the paths
    placed in ``ctx``'s workspace (:func:`revnm_tools.evaluation.workspace_paths`); an
    operator release raises :class:`OperatorReleasedError`. Each entry's ``machine_s`` is the
    machine time its runs took (the telemetry's ``t`` span).

    Batches run on ``loop`` (one loop for the whole search: subprocess transports must not
    outlive the loop that made them)."""
    counter = [0]
    ctx = ctx or default_context()
    path_configs = paths_for(ctx, workspace=cab is not None)
    if cab is not None:
        jobs, repeats = 1, 1  # one daemon at a time; the cab's noise is its own

    async def batch(points: list[np.ndarray]) -> list[dict[str, Any]]:
        limit = asyncio.Semaphore(max(1, jobs))

        async def one(x: np.ndarray) -> dict[str, Any]:
            async with limit:
                counter[0] += 1
                n = counter[0]
                section = controller_section(kind_of(kind), params, x)
                spec = ControllerSpec(f"{kind}-{n}", section, daemon)
                runs = {}
                wanted = [(name, seed) for seed in range(repeats) for name in OBJECTIVE_PATHS]
                for name, seed in wanted:
                    key = name if repeats == 1 else f"{name}@seed{seed}"
                    r = await run_one(spec, name, path_configs[name], folder / f"{n:03d}-{key}",
                                      seed=seed, cab=cab, ctx=ctx)  # fmt: skip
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
            band = float(np.mean([band_rms(r.metrics) for r in runs.values()])) if ok else None
            score = (
                score_of(mean["path"], mean["trajectory"], band, band_weight) if ok else math.inf
            )
            error = next((f"{r.path}: {r.error}" for r in runs.values() if not r.ok), None)
            text = (f"path {mean['path'] * 100:5.2f} traj {mean['trajectory'] * 100:5.2f} cm"
                    if ok else (error or "")[:110])  # fmt: skip
            wall = sum(r.wall_s for r in runs.values())
            machine_s = sum(r.machine_s for r in runs.values())
            print(f"  {n:3d} {wall:5.1f} s ({machine_s:5.1f} machine s)  score "
                  f"{score * 100:7.2f} cm  {text}", flush=True)  # fmt: skip
            return {
                "n": n,
                "controller": section,
                "score": score,
                "path": mean["path"],
                "trajectory": mean["trajectory"],
                "band": band,
                "per_path": {k: _run_entry(r) for k, r in runs.items()},
                "error": error,
                "wall_s": round(wall, 2),
                "machine_s": round(machine_s, 2),
            }

        tasks = [asyncio.ensure_future(one(x)) for x in points]
        try:
            return list(await asyncio.gather(*tasks))
        except BaseException:  # an operator release or a bench error: end the others first
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            raise

    return lambda points: loop.run_until_complete(batch(points))


def _header(
    kind: str,
    budget: int,
    seed: int,
    best: dict[str, Any],
    wall: float,
    repeats: int = 1,
    start: str = "shipped",
    sampler: str = "sobol",
    budget_minutes: float | None = None,
    machine_s: float = 0.0,
    sobol: int = 0,
    pattern: str = "joint",
    band_weight: float = 0.0,
) -> str:
    box = ", ".join(
        f"{p.key} [{p.low:g}, {p.high:g}]{' log' if p.log else ''}" for p in BOXES[kind]
    )
    moves = "".join(
        f", {m.name} ({' '.join(f'{k} x{w:.3g}' for k, w in m.weights)})" for m in joint_moves(kind)
    )
    how = (
        f"{sobol} scrambled Sobol points (seed {seed}), then coordinate refinement "
        f"(step {FIRST_STEP:g}, halving; joint moves first{moves or ': none'}; pattern moves "
        f"along {'every direction' if pattern == 'all' else 'the joint moves'})"
        if sampler == "sobol"
        else f"Optuna TPE (multivariate, seed {seed}, {TPE_STARTUP} random points first)"
    )
    limit = f"{budget} closed-loop evaluations" + (
        f" or {budget_minutes:g} machine minutes ({machine_s / 60:.1f} used)"
        if budget_minutes is not None
        else ""
    )
    return (
        f"# Tuned {kind} controller (revnm_tools.tuning; rerun: tools/tune_gains.py {kind} "
        f"--budget {budget} --seed {seed}"
        f"{f' --budget-minutes {budget_minutes:g}' if budget_minutes is not None else ''}"
        f"{f' --sampler {sampler}' if sampler != 'sobol' else ''}"
        f"{f' --pattern {pattern}' if sampler == 'sobol' and pattern != 'joint' else ''}"
        f"{f' --repeats {repeats}' if repeats > 1 else ''}"
        f"{f' --band-weight {band_weight:g}' if band_weight else ''}"
        f"{' --start tuned' if start == 'tuned' else ''}).\n"
        f"# Search: the starting point ({start}), {how}; the same for every controller.\n"
        f"# Budget: {limit}. Box: {box}.\n"
        f"# Objective: {_objective_text(band_weight)}, mean over the paths "
        f"{', '.join(OBJECTIVE_PATHS)}; lockstep, nominal network, {_hil_seeds(repeats)}; "
        "a run not reaching done counts +inf (tick overruns rerun, at most twice).\n"
        f"# Best: evaluation {best['n']}, mean path {best['path'] * 100:.2f} cm, mean trajectory "
        f"{best['trajectory'] * 100:.2f} cm. Date: {dt.date.today().isoformat()}; wall time "
        f"{wall / 60:.1f} min. Log: {kind}.json\n"
    )


def _objective_text(band_weight: float) -> str:
    """The objective's sum in words (:func:`score_of`)."""
    band = f" + {band_weight:g} x the path error's {BAND} RMS" if band_weight else ""
    return f"RMSE_path + RMSE_trajectory (eq 33, m){band}"


def _hil_seeds(repeats: int) -> str:
    """The objective's HIL seeds in words (``repeats`` runs of every path: seeds 0..n-1)."""
    return "HIL seed 0" if repeats == 1 else f"the mean over HIL seeds 0-{repeats - 1}"


def _model_sha256(
    daemon: Mapping[str, Any], ctx: MachineContext, base_config: Path = SHIPPED
) -> str | None:
    """sha256 of the model file the hybrid runs were made with (the ``model`` override, else
    the base config's, relative to its folder): gains belong to a model."""
    value = daemon.get("model")
    folder = Path.cwd()
    if value is None:
        value = (yaml.safe_load(base_config.read_text()) or {}).get("model", DEFAULT_MODEL)
        folder = base_config.parent
    path = model_file(value, ctx.machine)
    if path is not None and not path.is_absolute():
        path = folder / path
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
    sampler: str = "sobol",
    budget_minutes: float | None = None,
    cab: CabTarget | None = None,
    ctx: MachineContext | None = None,
    pattern: str = "joint",
    band_weight: float = 0.0,
) -> dict[str, Any]:
    """Tune ``kind`` from ``start`` (:func:`starting_point`) with ``sampler``
    (:data:`SAMPLERS`); writes ``<out_dir>/<kind>.yaml`` and ``.json``; returns the best entry.

    ``budget``: evaluations at most; ``budget_minutes``: machine minutes at most (the runs'
    telemetry time: :class:`MachineBudget`); ``band_weight``: the objective's weight on the
    path error's 1-3 Hz RMS (:func:`score_of`). With ``cab`` the runs go to that cab
    (:func:`make_objective`); an operator release ends the search cleanly: what it found is
    written (``stopped`` in the result says why it ended).
    """
    params = BOXES[kind]
    ctx = ctx or default_context()
    work = work or Path(tempfile.mkdtemp(prefix=f"revnm-tune-{kind}-"))
    daemon = dict(daemon or {})
    started = time.monotonic()
    start_point = starting_point(kind, start, out_dir)
    base = unit_point(params, start_point)
    stop = MachineBudget(budget_minutes) if budget_minutes is not None else None
    moves = joint_moves(kind) if sampler == "sobol" else []  # (TPE has no refinement)
    log: list[dict[str, Any]] = []
    stopped = "budget"
    loop = asyncio.new_event_loop()
    try:
        objective = make_objective(
            kind, params, work, jobs, daemon, loop, repeats, cab=cab, ctx=ctx,
            band_weight=band_weight,
        )  # fmt: skip
        # a machine-time budget or a cab: one evaluation at a time (checked before each);
        # else a phase at once (Sobol) or ``jobs`` points per TPE ask
        batch = 1 if stop is not None or cab is not None else (jobs if sampler == "tpe" else 0)
        run_search = SAMPLERS[sampler]
        sized = stop is not None and sampler == "sobol"  # (TPE has no phases to size)
        sizing = {"evaluations": stop.evaluations} if sized else {}
        refining = (
            {"moves": [(m.name, m.vector(params)) for m in moves],
             "names": [p.key for p in params], "pattern": pattern}
            if sampler == "sobol" else {}
        )  # fmt: skip
        run_search(
            objective, len(params), budget, seed, base, stop=stop, log=log, batch=batch,
            **sizing, **refining,
        )  # fmt: skip
    except OperatorReleasedError as exc:
        stopped = f"operator: {exc}"  # released enable (armed_holding) or never gave it
        print(f"{kind}: stopped after {len(log)} evaluations ({exc}); saving", flush=True)
    finally:
        gc.collect()  # finalise the sessions' transports while their loop is open
        loop.close()
    wall = time.monotonic() - started
    machine_s = _machine_s(log)
    if not log or not math.isfinite(min(e["score"] for e in log)):
        raise RuntimeError(f"no {kind} run reached done: nothing written (see {work})")
    best = min(log, key=lambda e: e["score"])
    sobol = sum(e["phase"] == "sobol" for e in log)
    out_dir.mkdir(parents=True, exist_ok=True)
    model = (
        _model_sha256(daemon, ctx, cab.base_config if cab else SHIPPED)
        if kind_of(kind) == "hybrid"
        else None
    )
    machine = {"name": ctx.machine.name, "digest": ctx.machine.digest}
    band_fields = (
        {"band_weight": band_weight, "band_m": round(best["band"], 5)} if band_weight else {}
    )
    body = {
        "name": kind,
        "controller": best["controller"],
        "daemon": daemon,
        "tuning": {
            "objective_m": round(best["score"], 5),
            "path_m": round(best["path"], 5),
            "trajectory_m": round(best["trajectory"], 5),
            **band_fields,
            "evaluation": best["n"],
            "budget": budget,
            **({"budget_minutes": budget_minutes} if budget_minutes is not None else {}),
            "evaluations": len(log),
            "machine_minutes": round(machine_s / 60.0, 2),
            "stopped": stopped,
            "sampler": sampler,
            **({"sobol_points": sobol, "pattern": pattern} if sampler == "sobol" else {}),
            "seed": seed,
            "repeats": repeats,
            "start": start,
            "machine": machine["name"],
            "machine_digest": machine["digest"],
            **({"cab": cab.cab} if cab else {}),
            **({"model_sha256": model} if model else {}),
        },
    }
    text = _header(
        kind, budget, seed, best, wall, repeats, start, sampler, budget_minutes, machine_s, sobol,
        pattern, band_weight,
    ) + yaml.safe_dump(body, sort_keys=False)  # fmt: skip
    (out_dir / f"{kind}.yaml").write_text(text)
    record = {
        "kind": kind,
        "created": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "command": " ".join(sys.argv),
        "budget": budget,
        "budget_minutes": budget_minutes,
        "machine_s": round(machine_s, 1),
        "stopped": stopped,
        "sampler": sampler,
        "pattern": pattern if sampler == "sobol" else None,
        "machine": machine,
        "cab": cab.cab if cab else None,
        "paths": {k: paths_for(ctx, workspace=cab is not None)[k] for k in OBJECTIVE_PATHS},
        "seed": seed,
        "repeats": repeats,
        "objective": f"{_objective_text(band_weight)}, the means over objective_paths; "
        f"lockstep, nominal network, {_hil_seeds(repeats)}",
        "band_weight": band_weight,
        "objective_paths": list(OBJECTIVE_PATHS),
        "box": [vars(p) for p in params],
        "joint_moves": [{"name": m.name, "weights": dict(m.weights)} for m in moves],
        "start": start,
        "model_sha256": model,
        "base": start_point,
        "wall_s": round(wall, 1),
        "best": best,
        "evaluations": log,
    }
    (out_dir / f"{kind}.json").write_text(json.dumps(record, indent=2, default=str))
    return {**best, "stopped": stopped, "evaluations": len(log), "machine_s": machine_s}


class MachineBudget:
    """A budget of ``minutes`` of machine time (the runs' telemetry ``t`` span, overrun reruns
    included). Called with the log before each evaluation, True ends the search: it stops
    before an evaluation the remaining time cannot pay for at the mean cost of those so far
    (the first always runs), so the search stays within budget unless one run costs far more
    than the mean."""

    def __init__(self, minutes: float) -> None:
        self.seconds = 60.0 * minutes

    def __call__(self, log: list[dict[str, Any]]) -> bool:
        if not log:
            return False
        spent = _machine_s(log)
        return spent + spent / len(log) > self.seconds

    def evaluations(self, log: list[dict[str, Any]]) -> float:
        """What the budget pays for at the mean cost of the evaluations in ``log`` (at least
        one of them)."""
        spent = _machine_s(log)
        return self.seconds / (spent / len(log)) if spent > 0.0 else math.inf


def _machine_s(log: list[dict[str, Any]]) -> float:
    """Machine seconds the evaluations in ``log`` took."""
    return sum(e.get("machine_s", 0.0) for e in log)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("controllers", nargs="+", choices=list(BOXES))
    parser.add_argument("--budget", type=int, default=None,
                        help="closed-loop evaluations each (default 60, or unlimited with "
                        "--budget-minutes)")  # fmt: skip
    parser.add_argument("--budget-minutes", type=float, default=None,
                        help="machine minutes each (the runs' telemetry time)")  # fmt: skip
    parser.add_argument("--sampler", choices=list(SAMPLERS), default="sobol",
                        help="sobol: Sobol + coordinate search; tpe: Optuna's TPE")  # fmt: skip
    parser.add_argument("--pattern", choices=PATTERNS, default="joint",
                        help="sobol: step on along the joint moves (default) or every "
                        "direction while it improves")  # fmt: skip
    parser.add_argument("--band-weight", type=float, default=0.0,
                        help="the objective's weight on the path error's 1-3 Hz RMS, added to "
                        "RMSE_path + RMSE_trajectory (default 0: those alone)")  # fmt: skip
    parser.add_argument("--seed", type=int, default=0, help="sampler seed")
    parser.add_argument("--jobs", type=int, default=1, help="sessions at once (2 cores: 1-2)")
    parser.add_argument(
        "--repeats", type=int, default=1, help="runs per path (HIL seeds 0..N-1), averaged"
    )
    parser.add_argument(
        "--start", choices=("shipped", "tuned"), default="shipped",
        help="evaluation 1: the shipped gains, or each controller's tuned file (warm start)",
    )  # fmt: skip
    parser.add_argument("--out-dir", type=Path, default=None,
                        help=f"where the tuned files go (default {TUNED_DIR}; with --cab "
                        "required: those are the bench's)")  # fmt: skip
    parser.add_argument("--work", type=Path, default=None, help="folder for the runs")
    parser.add_argument(
        "--daemon", default="{}", help="top-level daemon overrides as YAML: '{model: x.onnx}'"
    )
    add_cab_arguments(parser)
    args = parser.parse_args(argv)
    try:
        ctx, cab = cab_from_arguments(parser, args)
    except (ConfigError, ValueError, OSError) as exc:
        print(f"tune_gains: {exc}", file=sys.stderr)
        return 2
    if cab is not None and args.out_dir is None:
        parser.error("--cab needs --out-dir: the shipped tuned files are the 39 t bench's")
    if args.budget_minutes is not None and args.budget_minutes <= 0:
        parser.error("--budget-minutes must be > 0")
    if not (math.isfinite(args.band_weight) and args.band_weight >= 0.0):
        parser.error(f"--band-weight must be a number >= 0, got {args.band_weight}")
    out_dir = args.out_dir or TUNED_DIR
    budget = args.budget or (10**6 if args.budget_minutes is not None else 60)
    daemon = yaml.safe_load(args.daemon) or {}
    for kind in args.controllers:
        print(f"tuning {kind}: budget {budget} evaluations"
              f"{f' / {args.budget_minutes:g} machine min' if args.budget_minutes else ''}, "
              f"sampler {args.sampler}, seed {args.seed}", flush=True)  # fmt: skip
        work = args.work / kind if args.work else None
        try:
            best = tune(kind, budget=budget, seed=args.seed, jobs=args.jobs, repeats=args.repeats,
                        out_dir=out_dir, work=work, daemon=daemon, start=args.start,
                        sampler=args.sampler, budget_minutes=args.budget_minutes, cab=cab,
                        ctx=ctx, pattern=args.pattern,
                        band_weight=args.band_weight)  # fmt: skip
        except (RuntimeError, BenchError) as exc:  # nothing reached done, or the bench broke
            print(f"{kind}: {exc}", file=sys.stderr)
            return 1
        print(f"{kind}: best {best['score'] * 100:.2f} cm after {best['evaluations']} "
              f"evaluations, {best['machine_s'] / 60:.1f} machine min -> "
              f"{out_dir / (kind + '.yaml')}")  # fmt: skip
        print(f"  {best['controller']}")
        if best["stopped"] != "budget":
            print(f"stopped by the operator: {best['stopped']}; not tuning the rest")
            break
    return 0


if __name__ == "__main__":
    sys.exit(main())
