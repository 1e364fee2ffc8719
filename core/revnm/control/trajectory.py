"""Reference trajectories: tasks in joint or arm-tip space, approach segments, checks, config.

A :class:`Trajectory` maps trajectory time ``t`` (s, from the task's start, as counted by
:mod:`revnm.control.clock`) to a :class:`Reference`: joint angles and their first three
derivatives. The third derivative is what the third-order model-inversion controller needs
(paper eq 16-21: ``x1_ref = q``, ``x2_ref = qd``, ``x3_ref = qdd`` and ``x3_ref' = qddd``).

Tasks (all behind the one protocol):

==========================  =================================================================
task                        reference
==========================  =================================================================
:class:`CircleTask`         arm tip on a circle at constant angular rate (both circles of the
                            paper: :func:`simulation_circle`, :func:`experiment_circle`)
:class:`LineTask`           arm tip on a straight line, rest to rest (quintic timing)
:class:`CartesianSplineTask` arm tip through waypoints: clamped cubic spline per coordinate
:class:`JointSplineTask`    joint angles through waypoints: clamped cubic spline per joint
:class:`QuinticApproach`    joint space, rest to rest: brings the machine to a task's start
:class:`Ramped`             any task with a smooth time warp so it starts (and ends) at rest
:class:`Sequence`           segments one after another (an approach, then the task)
==========================  =================================================================

Cartesian tasks go through the machine's inverse kinematics (elbow down) with exact
derivatives (:func:`joint_reference_from_tip`): the tip velocity through the tip Jacobian, the
higher derivatives by differentiating the planar two-link chain analytically. Arm-tip
positions are m relative to the boom foot, x forward, y up; angles rad.

Everything here is pure (no clock, no IO). ``sample`` runs every tick (real-time path). Each
task of this module evaluates in Python floats (``_floats``: the same IEEE operations, in
the same order, as the array formulas in the docstrings, so the result is bit for bit that of
numpy on the (2,) arrays, at a fraction of the cost of a numpy call per operation) and builds
the :class:`Reference`'s arrays once at the end; :func:`sample_time_scaled` does the clock's
time scaling in the same pass. Building and checking a task (:func:`check_trajectory`,
:func:`task_from_config`, :func:`plan_approach`) are not real-time.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Mapping
from collections.abc import Sequence as SequenceABC
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from revnm._frozen import constructor
from revnm.config import ConfigError, Section
from revnm.control._config import per_joint_values
from revnm.kinematics import Kinematics

__all__ = [
    "EXPERIMENT_CIRCLE",
    "SIMULATION_CIRCLE",
    "TASK_KINDS",
    "ApproachLimits",
    "CartesianSplineTask",
    "CircleTask",
    "ClampedCubicSpline",
    "JointSplineTask",
    "LineTask",
    "QuinticApproach",
    "Ramped",
    "Reference",
    "Sequence",
    "TaskError",
    "TimeShifted",
    "Trajectory",
    "check_trajectory",
    "experiment_circle",
    "joint_reference_from_tip",
    "plan_approach",
    "resume_plan",
    "sample_time_scaled",
    "simulation_circle",
    "task_from_config",
    "with_approach",
]

FloatArray = np.ndarray

SIMULATION_CIRCLE: Mapping[str, Any] = {
    "center": (6.80, -2.12),
    "radius": 1.0,
    "angular_rate": 0.2 * math.pi,
}
"""The paper's co-simulation circle: x = 6.80 + cos(0.2 pi t), y = -2.12 + sin(0.2 pi t), m."""
EXPERIMENT_CIRCLE: Mapping[str, Any] = {
    "center": (6.77, 1.39),
    "radius": 1.0,
    "angular_rate": 0.1 * math.pi,
}
"""The paper's experiment circle: x = 6.77 + cos(0.1 pi t), y = 1.39 + sin(0.1 pi t), m (eq 33)."""


class TaskError(ValueError):
    """A task is unusable: outside the soft joint limits, out of reach, or malformed."""


@dataclass(frozen=True, slots=True)
class Reference:
    """The reference at one instant. Arrays have shape ``(n_joints,)`` (``p``, ``pd``: ``(2,)``).

    q: rad; qd: rad/s; qdd: rad/s^2; qddd: rad/s^3 (joint order of the machine description).
    p: arm-tip position, m (relative to the boom foot); pd: its velocity, m/s. Both are filled
    for every task of this module (joint tasks through forward kinematics), for telemetry and
    the path metrics (eq 33).
    """

    q: FloatArray
    qd: FloatArray
    qdd: FloatArray
    qddd: FloatArray
    p: FloatArray | None = None
    pd: FloatArray | None = None
    as_floats: list[list[float]] | None = field(default=None, init=False, repr=False, compare=False)
    """q, qd, qdd, qddd as lists of Python floats (their arrays' tolist), when the reference
    was made by this module's real-time path (None otherwise: ``floats(ref.q)`` then);
    never changed once made. A derived reference (``dataclasses.replace``, :meth:`time_scaled`)
    has None."""

    @classmethod
    def at_rest(cls, q: FloatArray, p: FloatArray | None = None) -> Reference:
        """A reference standing still at ``q`` (rad)."""
        q = np.array(q, dtype=float)
        zero = np.zeros_like(q)
        pd = None if p is None else np.zeros(2)
        return cls(q, zero, zero, zero, None if p is None else np.asarray(p, float), pd)

    def time_scaled(self, rate: float, rate_dot: float = 0.0) -> Reference:
        """The reference seen through a clock running at ``rate`` (trajectory s per s).

        With tau(t) advancing at r = ``rate`` and r' = ``rate_dot`` (1/s): q' = q_tau r,
        q'' = q_tautau r^2 + q_tau r', q''' = q_tautautau r^3 + 3 q_tautau r r' (r'' is
        neglected: it is impulsive at the ends of the clock's linear rate ramps). Real-time.
        """
        if rate == 1.0 and rate_dot == 0.0:
            return self
        r, rd = float(rate), float(rate_dot)
        return Reference(
            q=self.q,
            qd=self.qd * r,
            qdd=self.qdd * (r * r) + self.qd * rd,
            qddd=self.qddd * (r * r * r) + self.qdd * (3.0 * r * rd),
            p=self.p,
            pd=None if self.pd is None else self.pd * r,
        )


@runtime_checkable
class Trajectory(Protocol):
    """A reference as a function of trajectory time t (s, 0 at the start).

    duration: s, or ``math.inf`` for a task that repeats forever; after ``duration`` the
        reference stands still where it ended.
    horizon: s; sampling [0, horizon] visits every reference the trajectory can produce (the
        duration when finite; for a periodic task, its ramp plus one period). What
        :func:`check_trajectory` samples.
    start_q: rad, the joint angles at t = 0 (where an approach must bring the machine).
    """

    @property
    def duration(self) -> float: ...

    @property
    def horizon(self) -> float: ...

    @property
    def start_q(self) -> FloatArray: ...

    def sample(self, t: float) -> Reference: ...


Floats = SequenceABC[float]
Sample = tuple[Floats, Floats, Floats, Floats, Floats | None, Floats | None]
"""A reference in Python floats: (q, qd, qdd, qddd, p, pd), each a tuple or list per joint
(p, pd: (x, y) or None; never changed once made). The real-time form the tasks of this
module compute (``_floats``)."""


def _floats(traj: Trajectory, t: float) -> Sample:
    """``traj`` at ``t`` in Python floats: its own float path, or its :meth:`sample` (a
    trajectory from elsewhere) converted. Real-time path."""
    fast = getattr(traj, "_floats", None)
    if fast is not None:
        return fast(t)
    ref = traj.sample(t)
    return (
        tuple(ref.q.tolist()),
        tuple(ref.qd.tolist()),
        tuple(ref.qdd.tolist()),
        tuple(ref.qddd.tolist()),
        None if ref.p is None else tuple(np.asarray(ref.p, float).tolist()),
        None if ref.pd is None else tuple(np.asarray(ref.pd, float).tolist()),
    )


_reference_of = constructor(Reference)  # (every tick's reference, built through its slots)
_set_as_floats = Reference.__dict__["as_floats"].__set__  # type: ignore[attr-defined]


def _reference(f: Sample) -> Reference:
    """The :class:`Reference` of a float sample: its joint arrays are the rows (views) of one
    array built once, the tip's of another, or of the same one when there are as many joints
    as tip coordinates (nothing changes a Reference's arrays). Real-time path."""
    q, qd, qdd, qddd, p, pd = f
    if p is not None and pd is not None and len(q) == len(p):  # (two joints: one build)
        rows = np.array((q, qd, qdd, qddd, p, pd))
        ref = _reference_of(rows[0], rows[1], rows[2], rows[3], rows[4], rows[5])
        _set_as_floats(ref, rows[:4].tolist())
        return ref
    joint = np.array((q, qd, qdd, qddd))
    if p is None or pd is None:
        tip = (None if p is None else np.array(p), None if pd is None else np.array(pd))
    else:
        both = np.array((p, pd))
        tip = (both[0], both[1])
    ref = _reference_of(joint[0], joint[1], joint[2], joint[3], *tip)
    # the joint rows as floats, from the array (so exactly its values, whatever f held)
    _set_as_floats(ref, joint.tolist())
    return ref


def sample_time_scaled(traj: Trajectory, t: float, rate: float, rate_dot: float) -> Reference:
    """``traj.sample(t).time_scaled(rate, rate_dot)`` (:meth:`Reference.time_scaled`) in one
    pass of float arithmetic, bit for bit the same. Real-time path (the loop's reference)."""
    q, qd, qdd, qddd, p, pd = _floats(traj, t)
    if not (rate == 1.0 and rate_dot == 0.0):
        r, rd = float(rate), float(rate_dot)
        r2, r3, k = r * r, r * r * r, 3.0 * r * rd
        qd, qdd, qddd = (
            [v * r for v in qd],
            [a * r2 + v * rd for a, v in zip(qdd, qd, strict=True)],
            [j * r3 + a * k for j, a in zip(qddd, qdd, strict=True)],
        )
        pd = None if pd is None else [v * r for v in pd]
    return _reference((q, qd, qdd, qddd, p, pd))


def _tip_floats(l1: float, l2: float, q: Floats, qd: Floats) -> tuple[Floats, Floats]:
    """(p, pd) of a two-link chain: :meth:`Kinematics.tip_position` in floats (the same sums in
    the same order) and ``tip_jacobian(q) @ qd`` (the Jacobian in floats, the product by
    numpy's matmul, as there: it may fuse multiply and add)."""
    a1, a2 = q[0], q[0] + q[1]  # absolute angles (cumsum)
    c1, c2, s1, s2 = math.cos(a1), math.cos(a2), math.sin(a1), math.sin(a2)
    # the Jacobian's columns: reverse cumulative sums of -l sin, l cos
    dx1, dx2, dy1, dy2 = -l1 * s1, -l2 * s2, l1 * c1, l2 * c2
    jacobian = np.array(((dx2 + dx1, dx2), (dy2 + dy1, dy2)))
    return (l1 * c1 + l2 * c2, l1 * s1 + l2 * s2), tuple((jacobian @ np.array(qd)).tolist())


# --- arm tip -> joints -------------------------------------------------------------------


def joint_reference_from_tip(
    kin: Kinematics, p: FloatArray, pd: FloatArray, pdd: FloatArray, pddd: FloatArray
) -> Reference:
    """Joint reference for an arm-tip position p (m) and its derivatives (m/s, m/s^2, m/s^3).

    q by the elbow-down inverse kinematics. With the absolute link angles phi_i = sum q (the
    planar chain p = sum l_i e_i, e_i = (cos phi_i, sin phi_i), n_i = (-sin phi_i, cos phi_i)),
    and A = [l_1 n_1, l_2 n_2] (the tip Jacobian in phi coordinates):

        p'   = A phi'
        p''  = A phi''  - sum l_i phi_i'^2 e_i
        p''' = A phi''' - sum l_i (3 phi_i' phi_i'' e_i + phi_i'^3 n_i)

    solved for phi', phi'', phi''' in turn (det A = l_1 l_2 sin(q_arm), never 0 inside the
    arm's stroke). Raises ValueError out of reach. Real-time path.
    """
    l1, l2 = float(kin.link_length[0]), float(kin.link_length[1])
    tip = tuple(map(float, p)), tuple(map(float, pd)), tuple(map(float, pdd))
    return _reference(_joints_from_tip(l1, l2, *tip, tuple(map(float, pddd))))


def _joints_from_tip(
    l1: float, l2: float, p: Floats, pd: Floats, pdd: Floats, pddd: Floats
) -> Sample:
    """:func:`joint_reference_from_tip` in floats (link lengths l1, l2 m). Real-time path."""
    x, y = p[0], p[1]
    # elbow-down inverse kinematics, as Kinematics.inverse_kinematics, in scalar arithmetic
    # (this runs every tick; the tests check that both agree)
    cos_q2 = (x * x + y * y - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    if not -1.0 <= cos_q2 <= 1.0:
        raise ValueError("arm-tip position out of reach of boom and arm")
    q2 = -math.acos(cos_q2)
    q1 = math.atan2(y, x) - math.atan2(l2 * math.sin(q2), l1 + l2 * cos_q2)
    phi1, phi2 = q1, q1 + q2
    c1, s1, c2, s2 = math.cos(phi1), math.sin(phi1), math.cos(phi2), math.sin(phi2)
    # A = [[-l1 s1, -l2 s2], [l1 c1, l2 c2]]; its inverse in closed form
    det = l1 * l2 * (s2 * c1 - s1 * c2)
    if abs(det) < 1e-9:
        raise ValueError("arm fully stretched: the tip Jacobian is singular")
    a00, a01, a10, a11 = -l1 * s1, -l2 * s2, l1 * c1, l2 * c2
    # each solve A (x1, x2) = (bx, by): x1 = (a11 bx - a01 by) / det, x2 = (a00 by - a10 bx) / det
    bx, by = pd[0], pd[1]
    w1, w2 = (a11 * bx - a01 * by) / det, (a00 * by - a10 * bx) / det
    bx = pdd[0] + l1 * w1 * w1 * c1 + l2 * w2 * w2 * c2
    by = pdd[1] + l1 * w1 * w1 * s1 + l2 * w2 * w2 * s2
    al1, al2 = (a11 * bx - a01 * by) / det, (a00 * by - a10 * bx) / det
    k1, k2 = 3.0 * w1 * al1, 3.0 * w2 * al2
    j1, j2 = w1**3, w2**3
    bx = pddd[0] + l1 * (k1 * c1 - j1 * s1) + l2 * (k2 * c2 - j2 * s2)
    by = pddd[1] + l1 * (k1 * s1 + j1 * c1) + l2 * (k2 * s2 + j2 * c2)
    je1, je2 = (a11 * bx - a01 * by) / det, (a00 * by - a10 * bx) / det
    return (q1, q2), (w1, w2 - w1), (al1, al2 - al1), (je1, je2 - je1), p, pd


def _with_tip(
    kin: Kinematics, q: FloatArray, qd: FloatArray, qdd: FloatArray, qddd: FloatArray
) -> Reference:
    """A joint-space reference with the arm tip filled in by forward kinematics."""
    return _reference(
        _with_tip_floats(kin, *(tuple(np.asarray(a, float).tolist()) for a in (q, qd, qdd, qddd)))
    )


def _with_tip_floats(kin: Kinematics, q: Floats, qd: Floats, qdd: Floats, qddd: Floats) -> Sample:
    """:func:`_with_tip` in floats (two links; other chains through numpy). Real-time path."""
    lengths = kin.lengths
    if len(q) == 2 and len(lengths) == 2:
        p, pd = _tip_floats(lengths[0], lengths[1], q, qd)
    else:
        qa = np.array(q)
        p = tuple(kin.tip_position(qa).tolist())
        pd = tuple((kin.tip_jacobian(qa) @ np.array(qd)).tolist())
    return q, qd, qdd, qddd, p, pd


# --- smooth primitives -------------------------------------------------------------------


def _smoothstep5(x: float) -> tuple[float, float, float, float]:
    """sigma(x) = 10x^3 - 15x^4 + 6x^5 on [0, 1] and its first three derivatives in x.

    Rest to rest: sigma' and sigma'' vanish at both ends; max sigma' = 1.875 (x = 1/2),
    max |sigma''| = 10/sqrt(3) = 5.774.
    """
    if x <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    if x >= 1.0:
        return 1.0, 0.0, 0.0, 0.0
    x2 = x * x
    return (
        x2 * x * (10.0 - 15.0 * x + 6.0 * x2),
        30.0 * x2 * (1.0 - x) ** 2,
        60.0 * x * (1.0 - x) * (1.0 - 2.0 * x),
        60.0 - 360.0 * x + 360.0 * x2,
    )


_ZERO2 = (0.0, 0.0)
SMOOTHSTEP_PEAK_RATE = 1.875
SMOOTHSTEP_PEAK_ACCEL = 10.0 / math.sqrt(3.0)


@dataclass(frozen=True)
class ClampedCubicSpline:
    """Cubic spline through ``(times[i], values[i])`` with zero slope at both ends.

    values: shape ``(n_points, dim)``. Position, velocity and acceleration are continuous; the
    third derivative is piecewise constant (it jumps at the knots: a property of cubic splines
    that a third-order controller sees as a small step in x3_ref'). Before the first and after
    the last knot the spline stands still at the end values.

    A numpy implementation (the sans-IO core does not depend on scipy); it agrees with
    ``scipy.interpolate.CubicSpline(bc_type="clamped")`` (checked in the tests).
    """

    times: FloatArray
    values: FloatArray
    _coef: FloatArray = field(init=False, repr=False)  #: (n-1, 4, dim): a + b x + c x^2 + d x^3
    _knots: list[float] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        t = np.asarray(self.times, dtype=float)
        y = np.asarray(self.values, dtype=float)
        if y.ndim == 1:
            y = y[:, None]
        if t.ndim != 1 or t.size < 2 or y.shape[0] != t.size:
            raise TaskError("a spline needs at least 2 waypoints, one time per waypoint")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(y))):
            raise TaskError("spline waypoints must be finite")
        h = np.diff(t)
        if np.any(h <= 0.0):
            raise TaskError(f"waypoint times must increase strictly, got {t.tolist()}")
        n = t.size
        slope = np.diff(y, axis=0) / h[:, None]
        # second derivatives M at the knots: the clamped-spline tridiagonal system
        a = np.zeros((n, n))
        rhs = np.zeros((n, y.shape[1]))
        a[0, 0], a[0, 1] = 2.0 * h[0], h[0]
        rhs[0] = 6.0 * slope[0]
        a[-1, -2], a[-1, -1] = h[-1], 2.0 * h[-1]
        rhs[-1] = -6.0 * slope[-1]
        for i in range(1, n - 1):
            a[i, i - 1], a[i, i], a[i, i + 1] = h[i - 1], 2.0 * (h[i - 1] + h[i]), h[i]
            rhs[i] = 6.0 * (slope[i] - slope[i - 1])
        m = np.linalg.solve(a, rhs)
        coef = np.empty((n - 1, 4, y.shape[1]))
        coef[:, 0] = y[:-1]
        coef[:, 1] = slope - h[:, None] * (2.0 * m[:-1] + m[1:]) / 6.0
        coef[:, 2] = 0.5 * m[:-1]
        coef[:, 3] = (m[1:] - m[:-1]) / (6.0 * h[:, None])
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "values", y)
        object.__setattr__(self, "_coef", coef)
        object.__setattr__(self, "_knots", t.tolist())

    @property
    def duration(self) -> float:
        return float(self.times[-1] - self.times[0])

    def evaluate(self, t: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """(value, first, second, third derivative) at time ``t`` (s). Real-time path."""
        knots = self._knots
        if t <= knots[0]:
            zero = np.zeros(self.values.shape[1])
            return self.values[0].copy(), zero, zero, zero
        if t >= knots[-1]:
            zero = np.zeros(self.values.shape[1])
            return self.values[-1].copy(), zero, zero, zero
        i = min(bisect.bisect_right(knots, t) - 1, len(knots) - 2)
        x = t - knots[i]
        a, b, c, d = self._coef[i]
        return (
            a + x * (b + x * (c + x * d)),
            b + x * (2.0 * c + 3.0 * x * d),
            2.0 * c + 6.0 * x * d,
            6.0 * d,
        )


# --- tasks ---------------------------------------------------------------------------------


class _CartesianTask:
    """Shared part of arm-tip tasks: subclasses give the tip and its derivatives."""

    kin: Kinematics

    def tip(self, t: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        raise NotImplementedError

    def tip_floats(self, t: float) -> tuple[Floats, Floats, Floats, Floats]:
        """:meth:`tip` in floats (subclasses with a float form override it)."""
        return tuple(tuple(np.asarray(a, float).tolist()) for a in self.tip(t))  # type: ignore[return-value]

    def _floats(self, t: float) -> Sample:
        l1, l2 = self.kin.lengths
        return _joints_from_tip(l1, l2, *self.tip_floats(t))

    def sample(self, t: float) -> Reference:
        """Real-time path."""
        return _reference(self._floats(t))

    @property
    def start_q(self) -> FloatArray:
        return self.kin.inverse_kinematics(self.tip(0.0)[0])


@dataclass(frozen=True)
class CircleTask(_CartesianTask):
    """Arm tip on a circle: p = center + radius (cos theta, sin theta), theta = w t + phase.

    center: m; radius: m; angular_rate w: rad/s (positive: counter-clockwise, seen with x
    forward and y up); phase: rad at t = 0; laps: number of laps, None for forever. The
    reference starts moving at full speed: wrap it in :class:`Ramped` to start from rest.
    """

    kin: Kinematics
    center: tuple[float, float]
    radius: float
    angular_rate: float
    phase: float = 0.0
    laps: float | None = None

    def __post_init__(self) -> None:
        if not (self.radius > 0.0 and math.isfinite(self.radius)):
            raise TaskError(f"circle radius must be > 0 m, got {self.radius}")
        if self.angular_rate == 0.0 or not math.isfinite(self.angular_rate):
            raise TaskError(f"circle angular_rate must be non-zero, got {self.angular_rate}")
        if self.laps is not None and not self.laps > 0.0:
            raise TaskError(f"circle laps must be > 0, got {self.laps}")
        object.__setattr__(self, "_end", self.duration)  # (constant: read every tick)

    @property
    def period(self) -> float:
        """s per lap."""
        return 2.0 * math.pi / abs(self.angular_rate)

    @property
    def duration(self) -> float:
        return math.inf if self.laps is None else self.laps * self.period

    @property
    def horizon(self) -> float:
        return min(self.duration, self.period)

    def tip(self, t: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        return tuple(np.array(a) for a in self.tip_floats(t))  # type: ignore[return-value]

    def tip_floats(self, t: float) -> tuple[Floats, Floats, Floats, Floats]:
        duration = self._end
        finished = t >= duration
        t = min(max(t, 0.0), duration)
        w, r = self.angular_rate, self.radius
        theta = w * t + self.phase
        c, s = math.cos(theta), math.sin(theta)
        p = (self.center[0] + r * c, self.center[1] + r * s)
        if finished:  # stand still where the last lap ended
            return p, _ZERO2, _ZERO2, _ZERO2
        return (
            p,
            (-r * w * s, r * w * c),
            (-r * w * w * c, -r * w * w * s),
            (r * w**3 * s, -r * w**3 * c),
        )


def simulation_circle(kin: Kinematics, laps: float | None = None) -> CircleTask:
    """The paper's co-simulation circle (starts at x = 7.80, y = -2.12 m, 10 s per lap)."""
    return CircleTask(kin, laps=laps, **SIMULATION_CIRCLE)


def experiment_circle(kin: Kinematics, laps: float | None = None) -> CircleTask:
    """The paper's experiment circle (starts at x = 7.77, y = 1.39 m, 20 s per lap)."""
    return CircleTask(kin, laps=laps, **EXPERIMENT_CIRCLE)


@dataclass(frozen=True)
class LineTask(_CartesianTask):
    """Arm tip on a straight line from ``start`` to ``end`` (m), rest to rest in ``duration`` s.

    p = start + (end - start) sigma(t / duration) with the quintic smoothstep sigma (zero
    velocity and acceleration at both ends); peak speed 1.875 |end - start| / duration.
    """

    kin: Kinematics
    start: tuple[float, float]
    end: tuple[float, float]
    line_duration: float

    def __post_init__(self) -> None:
        if not (self.line_duration > 0.0 and math.isfinite(self.line_duration)):
            raise TaskError(f"line duration must be > 0 s, got {self.line_duration}")

    @property
    def duration(self) -> float:
        return self.line_duration

    @property
    def horizon(self) -> float:
        return self.line_duration

    def tip(self, t: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        return tuple(np.array(a) for a in self.tip_floats(t))  # type: ignore[return-value]

    def tip_floats(self, t: float) -> tuple[Floats, Floats, Floats, Floats]:
        a = (float(self.start[0]), float(self.start[1]))
        big_t = self.line_duration
        s, s1, s2, s3 = _smoothstep5(t / big_t)
        d = (float(self.end[0]) - a[0], float(self.end[1]) - a[1])
        k1, k2, k3 = s1 / big_t, s2 / big_t**2, s3 / big_t**3
        return (
            (a[0] + d[0] * s, a[1] + d[1] * s),
            (d[0] * k1, d[1] * k1),
            (d[0] * k2, d[1] * k2),
            (d[0] * k3, d[1] * k3),
        )


@dataclass(frozen=True)
class CartesianSplineTask(_CartesianTask):
    """Arm tip through waypoints ``points`` (m, shape (k, 2)) at ``times`` (s, from 0).

    A clamped cubic spline per coordinate (:class:`ClampedCubicSpline`): starts and ends at
    rest at the first and last waypoint.
    """

    kin: Kinematics
    times: tuple[float, ...]
    points: tuple[tuple[float, float], ...]
    spline: ClampedCubicSpline = field(init=False, repr=False)

    def __post_init__(self) -> None:
        points = np.asarray(self.points, dtype=float)
        if points.ndim != 2 or points.shape[1] != 2:
            raise TaskError("Cartesian waypoints must be (x, y) pairs in m")
        object.__setattr__(self, "spline", _spline_from_zero(self.times, points))

    @property
    def duration(self) -> float:
        return self.spline.duration

    @property
    def horizon(self) -> float:
        return self.spline.duration

    def tip(self, t: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        return self.spline.evaluate(t)


@dataclass(frozen=True)
class JointSplineTask:
    """Joint angles through waypoints ``points`` (rad, shape (k, n_joints)) at ``times`` (s).

    A clamped cubic spline per joint: starts and ends at rest.
    """

    kin: Kinematics
    times: tuple[float, ...]
    points: tuple[tuple[float, ...], ...]
    spline: ClampedCubicSpline = field(init=False, repr=False)

    def __post_init__(self) -> None:
        points = np.asarray(self.points, dtype=float)
        if points.ndim != 2 or points.shape[1] != self.kin.link_length.size:
            raise TaskError(f"joint waypoints need {self.kin.link_length.size} angles each")
        object.__setattr__(self, "spline", _spline_from_zero(self.times, points))

    @property
    def duration(self) -> float:
        return self.spline.duration

    @property
    def horizon(self) -> float:
        return self.spline.duration

    @property
    def start_q(self) -> FloatArray:
        return self.spline.values[0].copy()

    def _floats(self, t: float) -> Sample:
        parts = (tuple(a.tolist()) for a in self.spline.evaluate(t))
        return _with_tip_floats(self.kin, *parts)

    def sample(self, t: float) -> Reference:
        """Real-time path."""
        return _reference(self._floats(t))


def _spline_from_zero(times: SequenceABC[float], points: FloatArray) -> ClampedCubicSpline:
    t = np.asarray(times, dtype=float)
    if t.ndim != 1 or t.size != points.shape[0]:
        raise TaskError("give one time per waypoint")
    if t.size and t[0] != 0.0:
        raise TaskError(f"the first waypoint time must be 0 s, got {t[0]}")
    return ClampedCubicSpline(t, points)


@dataclass(frozen=True)
class QuinticApproach:
    """Joint space, rest to rest: q = q0 + (q1 - q0) sigma(t / duration), quintic smoothstep.

    Velocity and acceleration are zero at both ends, so it joins a machine at rest and a task
    that starts at rest (a :class:`Ramped` or rest-to-rest task) without a step in q, qd or
    qdd. Each joint's path is monotone, so it stays inside any joint-space box (such as the
    soft joint limits) that holds both ends.
    """

    kin: Kinematics
    q0: FloatArray
    q1: FloatArray
    approach_duration: float

    @property
    def duration(self) -> float:
        return self.approach_duration

    @property
    def horizon(self) -> float:
        return self.approach_duration

    @property
    def start_q(self) -> FloatArray:
        return np.array(self.q0, dtype=float)

    def _floats(self, t: float) -> Sample:
        big_t = self.approach_duration
        q1 = tuple(np.asarray(self.q1, float).tolist())
        if big_t <= 0.0:  # a zero-length approach: already there
            zero = (0.0,) * len(q1)
            return _with_tip_floats(self.kin, q1, zero, zero, zero)
        s, s1, s2, s3 = _smoothstep5(t / big_t)
        q0 = tuple(np.asarray(self.q0, float).tolist())
        d = tuple(b - a for a, b in zip(q0, q1, strict=True))
        k1, k2, k3 = s1 / big_t, s2 / big_t**2, s3 / big_t**3
        return _with_tip_floats(
            self.kin,
            tuple(a + di * s for a, di in zip(q0, d, strict=True)),
            tuple(di * k1 for di in d),
            tuple(di * k2 for di in d),
            tuple(di * k3 for di in d),
        )

    def sample(self, t: float) -> Reference:
        """Real-time path."""
        return _reference(self._floats(t))


@dataclass(frozen=True)
class ApproachLimits:
    """Limits an approach segment is planned to (per joint, joint order of the machine).

    max_rate: rad/s; max_accel: rad/s^2; min_duration: s (short moves still take this long).
    """

    max_rate: FloatArray
    max_accel: FloatArray
    min_duration: float = 1.0

    def __post_init__(self) -> None:
        rate, accel = np.asarray(self.max_rate, float), np.asarray(self.max_accel, float)
        if np.any(~(rate > 0.0)) or np.any(~(accel > 0.0)):
            raise TaskError("approach max_rate and max_accel must be > 0")
        object.__setattr__(self, "max_rate", rate)
        object.__setattr__(self, "max_accel", accel)

    @classmethod
    def default(cls, n_joints: int = 2) -> ApproachLimits:
        """0.08 rad/s (4.6 deg/s) and 0.08 rad/s^2 per joint: a slow, deliberate approach
        (the emulated boom's full speed is about 0.19 rad/s, the arm's about 0.5 rad/s)."""
        return cls(np.full(n_joints, 0.08), np.full(n_joints, 0.08), 1.0)

    @classmethod
    def from_config(cls, sec: Section, joints: SequenceABC[str]) -> ApproachLimits:
        """Keys (all optional): ``max_rate`` and ``max_accel`` (maps joint -> value, rad/s and
        rad/s^2, or one number for all joints), ``min_duration`` (s)."""
        base = cls.default(len(joints))
        out = cls(
            per_joint_values(sec, "max_rate", joints, base.max_rate, gt=0.0),
            per_joint_values(sec, "max_accel", joints, base.max_accel, gt=0.0),
            sec.number("min_duration", base.min_duration, ge=0.0),
        )
        sec.done()
        return out


def plan_approach(
    kin: Kinematics, q_now: FloatArray, q_target: FloatArray, limits: ApproachLimits
) -> QuinticApproach:
    """The approach from ``q_now`` to ``q_target`` (rad), as short as the limits allow.

    duration = max over joints of 1.875 |dq| / max_rate and sqrt(5.774 |dq| / max_accel)
    (the quintic's peak velocity and acceleration), at least ``min_duration``.
    """
    q0, q1 = np.asarray(q_now, float), np.asarray(q_target, float)
    dq = np.abs(q1 - q0)
    big_t = max(
        float(np.max(SMOOTHSTEP_PEAK_RATE * dq / limits.max_rate)),
        float(np.max(np.sqrt(SMOOTHSTEP_PEAK_ACCEL * dq / limits.max_accel))),
        limits.min_duration,
    )
    return QuinticApproach(kin, q0, q1, big_t)


# --- composition ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Ramped:
    """A task seen through a smooth time warp s(t) that starts (and ends) at rest.

    s'(t) rises from 0 to 1 as the quintic smoothstep over ``ramp_in`` s, stays 1, and, for a
    finite task, falls back to 0 over the last ``ramp_out`` s. The path is the task's own;
    only its timing changes near the ends (ramp_in / 2 s and ramp_out / 2 s are added to the
    duration). Chain rule: qd = q_s s', qdd = q_ss s'^2 + q_s s'',
    qddd = q_sss s'^3 + 3 q_ss s' s'' + q_s s''' (exact: s is a polynomial by pieces).
    """

    task: Trajectory
    ramp_in: float = 2.0
    ramp_out: float = 2.0

    def __post_init__(self) -> None:
        if self.ramp_in < 0.0 or self.ramp_out < 0.0:
            raise TaskError("ramp times must be >= 0 s")
        inner = self.task.duration
        if math.isfinite(inner) and 0.5 * (self.ramp_in + self.ramp_out) > inner:
            raise TaskError(
                f"ramps of {self.ramp_in} s and {self.ramp_out} s do not fit a task of {inner} s"
            )
        # constants warp reads every tick (the task is frozen)
        object.__setattr__(self, "_inner", inner)
        object.__setattr__(self, "_end", inner + 0.5 * (self.ramp_in + self.ramp_out))

    @property
    def duration(self) -> float:
        return self.task.duration + 0.5 * (self.ramp_in + self.ramp_out)

    @property
    def horizon(self) -> float:
        if math.isfinite(self.task.duration):
            return self.duration
        return self.ramp_in + self.task.horizon

    @property
    def start_q(self) -> FloatArray:
        return self.task.start_q

    def warp(self, t: float) -> tuple[float, float, float, float]:
        """(s, s', s'', s''') at warped time t."""
        t_in, t_out = self.ramp_in, self.ramp_out
        if t <= 0.0:
            return 0.0, 0.0, 0.0, 0.0
        if t < t_in:
            x = t / t_in
            # s = t_in * integral of sigma = t_in (2.5 x^4 - 3 x^5 + x^6)
            x2 = x * x
            s = t_in * x2 * x2 * (2.5 - 3.0 * x + x2)
            sig, sig1, sig2, _ = _smoothstep5(x)
            return s, sig, sig1 / t_in, sig2 / t_in**2
        s = t - 0.5 * t_in
        end = self._end  # = self.duration
        if not math.isfinite(end) or t <= end - t_out:
            return s, 1.0, 0.0, 0.0
        if t >= end:
            return self._inner, 0.0, 0.0, 0.0
        # mirror image of the ramp-in, counted back from the end
        x = (end - t) / t_out
        x2 = x * x
        s = self._inner - t_out * x2 * x2 * (2.5 - 3.0 * x + x2)
        sig, sig1, sig2, _ = _smoothstep5(x)
        return s, sig, -sig1 / t_out, sig2 / t_out**2

    def _floats(self, t: float) -> Sample:
        s, s1, s2, s3 = self.warp(t)
        f = _floats(self.task, s)
        if s1 == 1.0 and s2 == 0.0 and s3 == 0.0:
            return f
        q, qd, qdd, qddd, p, pd = f
        k2, k3, k = s1 * s1, s1 * s1 * s1, 3.0 * s1 * s2
        return (
            q,
            [v * s1 for v in qd],
            [a * k2 + v * s2 for a, v in zip(qdd, qd, strict=True)],
            [j * k3 + a * k + v * s3 for j, a, v in zip(qddd, qdd, qd, strict=True)],
            p,
            None if pd is None else [v * s1 for v in pd],
        )

    def sample(self, t: float) -> Reference:
        """Real-time path."""
        return _reference(self._floats(t))


@dataclass(frozen=True)
class TimeShifted:
    """The rest of ``task`` from its time ``offset`` (s) on: sample(t) = task.sample(t + offset)."""

    task: Trajectory
    offset: float

    @property
    def duration(self) -> float:
        return max(self.task.duration - self.offset, 0.0)

    @property
    def horizon(self) -> float:
        if math.isfinite(self.duration):
            return self.duration
        return self.task.horizon  # periodic and infinite: the same set of references

    @property
    def start_q(self) -> FloatArray:
        return self.task.sample(self.offset).q

    def _floats(self, t: float) -> Sample:
        return _floats(self.task, t + self.offset)

    def sample(self, t: float) -> Reference:
        """Real-time path."""
        return _reference(self._floats(t))


@dataclass(frozen=True)
class Sequence:
    """Segments one after another; only the last may be infinite. Real-time ``sample``."""

    segments: tuple[Trajectory, ...]
    _starts: list[float] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not self.segments:
            raise TaskError("a sequence needs at least one segment")
        starts, t = [], 0.0
        for i, seg in enumerate(self.segments):
            if not math.isfinite(seg.duration) and i != len(self.segments) - 1:
                raise TaskError("only the last segment of a sequence may last forever")
            starts.append(t)
            t += seg.duration
        object.__setattr__(self, "_starts", starts)

    @property
    def duration(self) -> float:
        return self._starts[-1] + self.segments[-1].duration

    @property
    def horizon(self) -> float:
        return self._starts[-1] + self.segments[-1].horizon

    @property
    def start_q(self) -> FloatArray:
        return self.segments[0].start_q

    def segment_at(self, t: float) -> tuple[int, float]:
        """(index of the segment running at t, its local time)."""
        i = max(bisect.bisect_right(self._starts, t) - 1, 0)
        return i, t - self._starts[i]

    def _floats(self, t: float) -> Sample:
        i, local = self.segment_at(t)
        return _floats(self.segments[i], local)

    def sample(self, t: float) -> Reference:
        """Real-time path."""
        return _reference(self._floats(t))


def with_approach(
    kin: Kinematics, task: Trajectory, q_now: FloatArray, limits: ApproachLimits
) -> Trajectory:
    """``task`` preceded by an approach from ``q_now`` (rad) to its start, when one is needed.

    The approach ends at rest, so ``task`` should start at rest (rest-to-rest tasks, or
    :class:`Ramped`); no approach is added when the machine is already within 1e-4 rad.
    """
    start = task.start_q
    if np.max(np.abs(np.asarray(q_now, float) - start)) < 1e-4:
        return task
    return Sequence((plan_approach(kin, q_now, start, limits), task))


# --- checks ----------------------------------------------------------------------------------


def check_trajectory(
    traj: Trajectory,
    kin: Kinematics,
    *,
    joint_names: SequenceABC[str] = ("boom", "arm"),
    step: float = 0.02,
    max_rate: FloatArray | None = None,
    start_tolerance: float = 0.0,
) -> None:
    """Raise :class:`TaskError` unless every reference of ``traj`` is reachable, finite and
    inside the soft joint limits (``soft_limit_margin`` inside each cylinder end).

    Samples [0, horizon] every ``step`` s (and the end). ``max_rate`` (rad/s per joint), when
    given, also bounds the reference rates. ``start_tolerance`` (s) exempts the first part
    from the limit check (an approach may start from a parked machine outside the soft limits,
    but its end must be inside). The message names the joint, the time and the limit.
    """
    lo, hi = kin.soft_joint_limits()
    horizon = traj.horizon
    if not math.isfinite(horizon):
        raise TaskError("the task has no finite horizon to check")
    times = np.append(np.arange(0.0, horizon, step), horizon)
    for t in times:
        try:
            ref = traj.sample(float(t))
        except ValueError as exc:
            raise TaskError(f"t = {t:.2f} s: {exc}") from None
        if not all(np.all(np.isfinite(a)) for a in (ref.q, ref.qd, ref.qdd, ref.qddd)):
            raise TaskError(f"t = {t:.2f} s: the reference is not finite")
        if t < start_tolerance:
            continue
        for j, name in enumerate(joint_names):
            if not lo[j] - 1e-9 <= ref.q[j] <= hi[j] + 1e-9:
                raise TaskError(
                    f"t = {t:.2f} s: {name} angle {ref.q[j]:.4f} rad outside the soft limits "
                    f"[{lo[j]:.4f}, {hi[j]:.4f}] rad"
                    + ("" if ref.p is None else f" (arm tip at {np.round(ref.p, 3).tolist()} m)")
                )
            if max_rate is not None and abs(ref.qd[j]) > max_rate[j] + 1e-12:
                raise TaskError(
                    f"t = {t:.2f} s: {name} rate {ref.qd[j]:.4f} rad/s above {max_rate[j]} rad/s"
                )


# --- configuration ---------------------------------------------------------------------------

TASK_KINDS = ("circle", "line", "cartesian_spline", "joint_spline")


def task_from_config(
    data: Section | Mapping[str, Any],
    kin: Kinematics,
    joint_names: SequenceABC[str] = ("boom", "arm"),
    *,
    source: str = "<task>",
    check: bool = True,
) -> Trajectory:
    """Build and check a task from a config mapping (the daemon YAML's ``task`` section).

    Keys by ``kind`` (lengths m, times s, angles rad, rates rad/s):

    - ``circle``: ``preset`` (``simulation`` or ``experiment``: the paper's circles) or
      ``center: [x, y]``, ``radius``, and ``angular_rate`` or ``period``; optional ``phase``
      (rad, default 0), ``laps`` (default: forever), ``ramp`` (s, default 2: start and end at
      rest through :class:`Ramped`).
    - ``line``: ``start: [x, y]``, ``end: [x, y]``, ``duration``; rest to rest.
    - ``cartesian_spline``: ``waypoints``: a list of ``{t: s, p: [x, y]}``, t from 0.
    - ``joint_spline``: ``waypoints``: a list of ``{t: s, q: {joint: rad, ...}}``; optional
      ``start_at`` (s, default 0: the spline's time to start from, to continue a spline
      after an interruption; the rest is :class:`TimeShifted` and, as it may be moving
      there, :class:`Ramped` in over ``start_ramp`` s, default 1, so it starts at rest).

    Raises :class:`ConfigError` naming the file, the key and the reason (also when the task
    leaves the soft joint limits or the workspace). ``check=False`` skips the sampled check of
    the whole task (:func:`check_trajectory`, about a second per 10 minutes of task) for a
    task checked before, e.g. rebuilt offline to replay the daemon's plan.
    """
    sec = data if isinstance(data, Section) else Section(data, source)
    kind = sec.string("kind", choices=TASK_KINDS)
    try:
        if kind == "circle":
            task = _circle_from_config(sec, kin)
        elif kind == "line":
            task = LineTask(
                kin,
                _point(sec, "start"),
                _point(sec, "end"),
                sec.number("duration", gt=0.0),
            )
        elif kind == "cartesian_spline":
            times, points = [], []
            for item in _waypoints(sec):
                times.append(item.number("t", ge=0.0))
                points.append(_point(item, "p"))
                item.done()
            task = CartesianSplineTask(kin, tuple(times), tuple(points))
        else:
            times, rows = [], []
            for item in _waypoints(sec):
                times.append(item.number("t", ge=0.0))
                q_sec = item.section("q")
                rows.append(tuple(q_sec.number(name) for name in joint_names))
                q_sec.done()
                item.done()
            task = _started_at(sec, JointSplineTask(kin, tuple(times), tuple(rows)))
        sec.done()
        if check:
            check_trajectory(task, kin, joint_names=joint_names)
    except TaskError as exc:
        raise ConfigError(sec.file, sec.path or "task", str(exc)) from None
    return task


def _started_at(sec: Section, task: JointSplineTask) -> Trajectory:
    """``task`` from its ``start_at`` s on (keys ``start_at``, ``start_ramp``), ramped in from
    rest; ``task`` itself when ``start_at`` is 0."""
    start_at = sec.number("start_at", 0.0, ge=0.0)
    ramp = sec.number("start_ramp", 1.0, ge=0.0)
    if start_at == 0.0:
        return task
    if start_at >= task.duration:
        raise sec.error(
            "start_at", f"{start_at} s is not before the spline's end ({task.duration} s)"
        )
    rest = TimeShifted(task, start_at)
    ramp = min(ramp, 2.0 * rest.duration)  # a ramp must fit what is left (Ramped)
    return Ramped(rest, ramp, 0.0) if ramp > 0.0 else rest


def _circle_from_config(sec: Section, kin: Kinematics) -> Trajectory:
    preset: Mapping[str, Any] = {}
    if sec.has("preset"):
        name = sec.string("preset", choices=("simulation", "experiment"))
        preset = SIMULATION_CIRCLE if name == "simulation" else EXPERIMENT_CIRCLE
    center = _point(sec, "center", preset.get("center"))
    radius = _number_or_required(sec, "radius", preset.get("radius", _REQUIRED), gt=0.0)
    if sec.has("period"):
        if sec.has("angular_rate"):
            raise sec.error("period", "give angular_rate or period, not both")
        rate = 2.0 * math.pi / sec.number("period", gt=0.0)
    else:
        rate = _number_or_required(sec, "angular_rate", preset.get("angular_rate", _REQUIRED))
        if rate == 0.0:
            raise sec.error("angular_rate", "must be non-zero")
    laps = sec.number("laps", gt=0.0) if sec.has("laps") else None
    ramp = sec.number("ramp", 2.0, ge=0.0)
    circle = CircleTask(kin, center, radius, rate, sec.number("phase", 0.0), laps)
    return Ramped(circle, ramp, ramp if laps is not None else 0.0) if ramp > 0.0 else circle


_REQUIRED = object()


def _number_or_required(sec: Section, name: str, default: Any, **bounds: float) -> float:
    if default is _REQUIRED:
        return sec.number(name, **bounds)
    return sec.number(name, default, **bounds)


def _point(sec: Section, name: str, default: Any = None) -> tuple[float, float]:
    if default is None:
        return sec.number_pair(name)
    return sec.number_pair(name, tuple(default))


def _waypoints(sec: Section) -> list[Section]:
    raw = sec.raw("waypoints")
    if not isinstance(raw, list) or len(raw) < 2:
        raise sec.error("waypoints", "must be a list of at least 2 waypoints")
    return [Section(item, sec.file, f"{sec.key('waypoints')}[{i}]") for i, item in enumerate(raw)]


def resume_plan(
    kin: Kinematics,
    plan: Trajectory,
    tau: float,
    q_now: FloatArray,
    limits: ApproachLimits,
    *,
    ramp: float = 1.0,
) -> Trajectory:
    """A new plan after a hold that left the machine away from the reference at ``tau`` s:
    an approach from ``q_now`` (rad) to where the reference stood, then the rest of ``plan``
    from ``tau`` on, ramped in over ``ramp`` s so it starts from rest. The reference never
    jumps ahead to where it would have moved meanwhile (PROTOCOL.md, Controller watchdog).
    """
    rest = TimeShifted(plan, tau)
    if math.isfinite(rest.duration):
        ramp = min(ramp, 2.0 * rest.duration)
    tail = Ramped(rest, ramp, 0.0) if ramp > 0.0 else rest
    return Sequence((plan_approach(kin, q_now, rest.start_q, limits), tail))
