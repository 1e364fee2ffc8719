"""The evaluation's path sets: what the tuner sees, what it never sees, and the shipped extras.

Three named sets (``revnm-evaluate --path-set NAME``; ``all`` is their union in this order):

- ``tuning``: the paper's two circles and two strokes of the tuning set's own
  (:data:`TUNING_SHAPES`: a fast lift up and in near the rate limits, a slow S curve from
  rest), the only paths the gain search (:mod:`revnm_tools.tuning`, its ``OBJECTIVE_PATHS``)
  scores. One definition: the tuner takes its objective's paths from :data:`PATH_SETS`
  ``["tuning"]``.
- ``held_out``: paths of other kinds the tuner never saw (:data:`HELD_OUT`): a constant-height
  grading stroke, a vertical wall stroke, a large slow circle low in the workspace, a small
  fast circle, a figure eight, two strokes near the joint speed limits (one arm-limited,
  horizontal; one boom-limited, diagonal and shorter than 3 s), a slow ramp stroke (a sloped
  grading pass), a digging pass unlike the shipped one and a levelling stroke at loading
  height (high in the workspace, where of the tuning set only the experiment circle goes).
  Table 2 reports them apart from the tuning set: a controller must not be judged on the
  paths it was tuned on.
- ``shipped``: the line and the digging pass the evaluation had before the split. Neither the
  tuner nor the held-out goals use them; they stay so earlier tables can be compared.

Geometry (all machines alike, as :func:`revnm_tools.evaluation.workspace_paths` places the line
and the dig): every point of a held-out path or a tuning stroke is given relative to the
simulation circle as placed in the machine's workspace, centre ``c`` plus ``R`` (its radius, 1 m
on the 39 t) times the offset here; durations are s and stay the same on every machine (like the
paper's angular rates, so speeds scale with ``R``), except the fast strokes', which follow from
the joint rate limits the controller side knows (:data:`FAST_RATE_SHARE`). On the 39 t bench the
result is :data:`revnm_tools.evaluation.PATHS` exactly (a test checks it).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

PAPER_CIRCLES: tuple[str, ...] = ("simulation_circle", "experiment_circle")
"""The paper's two circles, the tuning set's first paths."""
SHIPPED_EXTRA: tuple[str, ...] = ("line", "dig")
"""The line and digging pass shipped before the split: neither tuning nor held out."""

FAST_RATE_SHARE = 0.9
"""The fast strokes' peak joint rate: this share of the fastest joint's rate limit, the
``collection_max_rate`` of :func:`revnm.control.derived.derive_defaults` (from the
commissioning file when there is one; on the uncommissioned 39 t 0.15 / 0.40 rad/s for boom /
arm, 0.87 / 0.93 of the 0.173 / 0.429 rad/s its valves reach fully open), so 0.9 of it is
0.78 / 0.84 of what the valve can do: near the limit, with the margin a tracking controller
needs. Never the emulator's ``plant`` section."""
DURATION_STEP = 0.05
"""s: rate-derived durations are rounded up to this (one control period)."""


@dataclass(frozen=True)
class Shape:
    """A held-out path relative to the simulation circle (centre ``c``, radius ``R``).

    ``kind``: ``line`` (``points`` = start, end), ``circle`` (``points`` = (centre,),
    ``size`` = radius in R, ``period`` s, ``laps``), ``eight`` (a figure eight through
    ``segments`` + 1 waypoints, ``points`` = (centre,), ``size`` = (half width, half height)
    in R, one loop in ``duration`` s; a clamped ``cartesian_spline``, at rest at both ends) or
    ``spline`` (``points`` at ``times``). ``duration`` None: from the rate limits
    (:data:`FAST_RATE_SHARE`). ``note``: what it stands for."""

    kind: str
    points: tuple[tuple[float, float], ...]
    note: str
    duration: float | None = None
    size: Any = None
    period: float = 0.0
    laps: int = 1
    times: tuple[float, ...] = ()
    segments: int = 16


# (the shapes as a table, one entry each: not reformatted)
# fmt: off
HELD_OUT: dict[str, Shape] = {
    "grading": Shape(
        "line", ((1.9, -0.63), (-1.6, -0.63)), duration=10.0,
        note="grading stroke: 3.5 R at constant height, far to near, rest to rest "
             "(the boom barely moves: 0.11 rad on the 39 t, the arm 1.25 rad)",
    ),
    "wall": Shape(
        "line", ((0.6, 1.22), (0.6, -1.58)), duration=7.0,
        note="vertical wall stroke: 2.8 R straight down at constant reach",
    ),
    "large_circle": Shape(
        "circle", ((0.2, -0.88),), size=1.4, period=30.0, laps=1,
        note="large slow circle low in the workspace: radius 1.4 R, 30 s a lap",
    ),
    "small_circle": Shape(
        "circle", ((0.5, 1.02),), size=0.35, period=3.0, laps=3,
        note="small fast circle: radius 0.35 R, 3 s a lap, 3 laps",
    ),
    "figure_eight": Shape(
        "eight", ((0.3, 0.62),), size=(1.2, 0.6), duration=16.0,
        note="figure eight 2.4 x 1.2 R in 16 s (cartesian_spline through 17 waypoints)",
    ),
    "fast_stroke": Shape(
        "line", ((-1.2, 0.42), (1.8, 0.42)),
        note="horizontal stroke outwards, 3 R, as fast as the arm's rate limit allows "
             "(FAST_RATE_SHARE; 5.45 s on the 39 t)",
    ),
    "short_stroke": Shape(
        "line", ((1.0, 0.82), (-0.2, -0.38)),
        note="diagonal stroke down and in, 1.7 R, as fast as the boom's rate limit allows "
             "(FAST_RATE_SHARE; 2.35 s on the 39 t: a path shorter than 3 s)",
    ),
    "ramp": Shape(
        "line", ((1.5, 0.62), (-1.2, -0.28)), duration=8.0,
        note="ramp stroke: 2.85 R down and in at a 1:3 slope in 8 s, rest to rest (a sloped "
             "grading pass; the boom rises slowly and comes to rest against its load)",
    ),
    "dig_pass": Shape(
        "spline", ((1.8, 0.62), (1.4, -0.68), (0.2, -1.08), (-0.9, -0.88), (-1.3, 0.52)),
        times=(0.0, 2.5, 6.0, 8.5, 11.0),
        note="digging pass unlike the shipped dig: penetrate far out, a long low drag, "
             "lift out close in (11 s)",
    ),
    "high_stroke": Shape(
        "line", ((1.2, 3.5), (-0.8, 3.5)), duration=8.0,
        note="levelling stroke at loading height: 2 R at constant height, 3.5 R above the "
             "simulation circle's centre, far to near, rest to rest in 8 s (the boom at "
             "0.53-0.64 rad on the 39 t, where of the tuning set only the experiment circle "
             "goes: the cylinders' moment arms short, the gains' schedule at work)",
    ),
}
"""The held-out paths (see the module doc), by name."""

TUNING_SHAPES: dict[str, Shape] = {
    "lift_stroke": Shape(
        "line", ((1.3, -0.95), (-0.5, 0.85)),
        note="diagonal stroke up and in, 2.5 R, as fast as the joint rate limits allow "
             "(FAST_RATE_SHARE): the boom lifting its load near its limit, from rest",
    ),
    "s_curve": Shape(
        "spline", ((-1.4, -0.25), (-0.5, -0.75), (0.6, -0.35), (1.6, -0.8)),
        times=(0.0, 3.5, 6.5, 10.0),
        note="slow S curve low in the workspace, near to far, rest to rest in 10 s: "
             "joints that start slowly and reverse",
    ),
}
# fmt: on
"""The tuning set's own strokes beside the paper's circles (placed like :data:`HELD_OUT`). Why:
the circles alone never start a joint slowly from rest nor drive one near its rate limit, and
gains tuned on them kept a fraction of the arm's dead-zone inverse and no integral action, which
left the held-out strokes a slow start and a standing bias (docs/PRECISION.md). Kinds the
held-out set also has (a fast stroke, a slow start), never its paths: other places, directions
and shapes."""
TUNING: tuple[str, ...] = (*PAPER_CIRCLES, *TUNING_SHAPES)
"""The tuner's objective paths (see :mod:`revnm_tools.tuning`)."""
PLACED: dict[str, Shape] = {**TUNING_SHAPES, **HELD_OUT}
"""Every path given relative to the simulation circle, by name."""

PATH_SETS: dict[str, tuple[str, ...]] = {
    "tuning": TUNING,
    "held_out": tuple(HELD_OUT),
    "shipped": SHIPPED_EXTRA,
}
"""Named path sets; ``all`` (:func:`paths_of`) is their union in this order."""
SET_NAMES: tuple[str, ...] = (*PATH_SETS, "all")


def paths_of(name: str) -> tuple[str, ...]:
    """The path names of set ``name`` (a key of :data:`PATH_SETS` or ``all``); KeyError else."""
    if name == "all":
        return tuple(p for names in PATH_SETS.values() for p in names)
    return PATH_SETS[name]


def set_of(path: str) -> str:
    """The set a path belongs to (``other`` for a path of none, e.g. one a test added)."""
    return next((k for k, names in PATH_SETS.items() if path in names), "other")


def place(
    shape: Shape, center: tuple[float, float], radius: float, scale: float = 1.0
) -> dict[str, Any]:
    """The ``control.task`` section of ``shape`` around ``center`` (m) with unit ``radius``
    (m), its offsets shrunk by ``scale`` towards ``center`` (1: as designed). Lengths are
    rounded to mm. A shape with ``duration`` None gets ``duration: None``: the caller derives
    it from the joint rate limits."""
    cx, cy = center

    def at(rel: tuple[float, float]) -> list[float]:
        return [round(cx + radius * scale * rel[0], 3), round(cy + radius * scale * rel[1], 3)]

    if shape.kind == "line":
        return {"kind": "line", "start": at(shape.points[0]), "end": at(shape.points[1]),
                "duration": shape.duration}  # fmt: skip
    if shape.kind == "circle":
        return {"kind": "circle", "center": at(shape.points[0]),
                "radius": round(radius * scale * shape.size, 3), "period": shape.period,
                "laps": shape.laps}  # fmt: skip
    if shape.kind == "eight":
        a, b = shape.size
        ox, oy = shape.points[0]
        n = shape.segments
        waypoints = []
        for k in range(n + 1):  # x = a sin(th), y = b sin(2 th): the lobes left and right
            th = 2.0 * math.pi * k / n
            rel = (ox + a * math.sin(th), oy + b * math.sin(2.0 * th))
            waypoints.append({"t": round(float(shape.duration) * k / n, 3), "p": at(rel)})
        return {"kind": "cartesian_spline", "waypoints": waypoints}
    if shape.kind == "spline":
        return {"kind": "cartesian_spline",
                "waypoints": [{"t": t, "p": at(p)}
                              for t, p in zip(shape.times, shape.points, strict=True)]}  # fmt: skip
    raise ValueError(f"unknown shape kind {shape.kind!r}")


def rate_limited_duration(
    peak_rate_at_1s: Mapping[str, float], limit: Mapping[str, float]
) -> float:
    """s: the shortest duration (rounded up to :data:`DURATION_STEP`) at which a path whose
    peak joint rates are ``peak_rate_at_1s`` (rad/s per joint when run in 1 s; rates scale
    as 1 / duration) keeps every joint within :data:`FAST_RATE_SHARE` of its ``limit``."""
    need = max(peak_rate_at_1s[j] / (FAST_RATE_SHARE * limit[j]) for j in limit)
    return round(math.ceil(need / DURATION_STEP - 1e-9) * DURATION_STEP, 3)
