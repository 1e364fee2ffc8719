"""Trajectories: derivatives against finite differences and IK, limits, approach, config."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from revnm.config import ConfigError
from revnm.control.trajectory import (
    ApproachLimits,
    CartesianSplineTask,
    CircleTask,
    ClampedCubicSpline,
    JointSplineTask,
    LineTask,
    QuinticApproach,
    Ramped,
    Reference,
    Sequence,
    TaskError,
    TimeShifted,
    Trajectory,
    check_trajectory,
    experiment_circle,
    joint_reference_from_tip,
    plan_approach,
    resume_plan,
    simulation_circle,
    task_from_config,
    with_approach,
)
from revnm.kinematics import Kinematics
from revnm.machine import load_machine

KIN = Kinematics.from_machine(load_machine())
H = 1e-4  # s, finite-difference step


def assert_derivatives(traj: Trajectory, times, *, rtol: float = 1e-4, atol: float = 1e-6):
    """Each derivative against the central difference of the one below it."""
    for t in times:
        lo, mid, hi = traj.sample(t - H), traj.sample(t), traj.sample(t + H)
        for name, below in (("qd", "q"), ("qdd", "qd"), ("qddd", "qdd")):
            fd = (getattr(hi, below) - getattr(lo, below)) / (2 * H)
            np.testing.assert_allclose(
                getattr(mid, name), fd, rtol=rtol, atol=atol, err_msg=f"{name} at t={t}"
            )
        if mid.p is not None:
            np.testing.assert_allclose(mid.pd, (hi.p - lo.p) / (2 * H), rtol=rtol, atol=atol)


def test_circle_matches_inverse_kinematics_and_the_tip_jacobian() -> None:
    circle = simulation_circle(KIN)
    for t in np.linspace(0.0, 10.0, 23):
        ref = circle.sample(float(t))
        np.testing.assert_allclose(ref.q, KIN.inverse_kinematics(ref.p), atol=1e-12)
        np.testing.assert_allclose(KIN.tip_position(ref.q), ref.p, atol=1e-12)
        np.testing.assert_allclose(KIN.tip_jacobian(ref.q) @ ref.qd, ref.pd, atol=1e-12)
        w = 0.2 * math.pi
        expected = [6.80 + math.cos(w * t), -2.12 + math.sin(w * t)]
        np.testing.assert_allclose(ref.p, expected, atol=1e-12)


@pytest.mark.parametrize("make", [simulation_circle, experiment_circle])
def test_circle_derivatives_against_finite_differences(make) -> None:
    assert_derivatives(make(KIN), np.linspace(0.1, 19.0, 17))


@given(
    st.floats(4.0, 9.5),
    st.floats(-3.5, 3.5),
)
@settings(max_examples=200, deadline=None)
def test_scalar_inverse_kinematics_agrees_with_kinematics(x: float, y: float) -> None:
    p = np.array([x, y])
    try:
        expected = KIN.inverse_kinematics(p)
    except ValueError:
        with pytest.raises(ValueError):
            joint_reference_from_tip(KIN, p, np.zeros(2), np.zeros(2), np.zeros(2))
        return
    ref = joint_reference_from_tip(KIN, p, np.zeros(2), np.zeros(2), np.zeros(2))
    np.testing.assert_allclose(ref.q, expected, atol=1e-12)


@pytest.mark.parametrize("make", [simulation_circle, experiment_circle])
def test_both_paper_circles_stay_inside_the_soft_limits(make) -> None:
    circle = make(KIN)
    check_trajectory(circle, KIN)
    check_trajectory(Ramped(circle, 2.0, 0.0), KIN)
    assert circle.duration == math.inf and circle.horizon == pytest.approx(circle.period)


def test_circle_starts_where_the_paper_starts() -> None:
    np.testing.assert_allclose(simulation_circle(KIN).sample(0.0).p, [7.80, -2.12])
    np.testing.assert_allclose(experiment_circle(KIN).sample(0.0).p, [7.77, 1.39])


def test_a_circle_outside_the_soft_limits_is_rejected_naming_the_joint() -> None:
    big = CircleTask(KIN, (6.8, -2.12), 2.5, 0.2 * math.pi)
    with pytest.raises(TaskError, match=r"(boom|arm) angle .* outside the soft limits"):
        check_trajectory(big, KIN)
    far = CircleTask(KIN, (11.0, 0.0), 1.0, 0.2)
    with pytest.raises(TaskError, match="out of reach"):
        check_trajectory(far, KIN)


def test_circle_with_laps_ends_at_rest() -> None:
    circle = simulation_circle(KIN, laps=1.5)
    assert circle.duration == pytest.approx(15.0)
    end = circle.sample(20.0)
    assert np.all(end.qd == 0.0) and np.all(end.qdd == 0.0)
    np.testing.assert_allclose(end.p, [6.80 - 1.0, -2.12], atol=1e-12)


def test_ramped_circle_starts_and_ends_at_rest_on_the_same_path() -> None:
    circle = simulation_circle(KIN, laps=1)
    ramped = Ramped(circle, 2.0, 3.0)
    assert ramped.duration == pytest.approx(10.0 + 2.5)
    for t in (0.0, ramped.duration):
        ref = ramped.sample(t)
        assert np.allclose(ref.qd, 0.0) and np.allclose(ref.qdd, 0.0)
    for t in np.linspace(0.0, ramped.duration, 50):
        p = ramped.sample(float(t)).p
        assert np.hypot(p[0] - 6.80, p[1] + 2.12) == pytest.approx(1.0)
    assert_derivatives(ramped, [0.3, 1.0, 1.7, 2.5, 6.0, 10.4, 11.6], rtol=1e-3, atol=1e-6)
    # the middle runs at the circle's own speed
    np.testing.assert_allclose(ramped.sample(6.0).qd, circle.sample(5.0).qd, atol=1e-12)
    with pytest.raises(TaskError, match="do not fit"):
        Ramped(simulation_circle(KIN, laps=0.1), 2.0, 2.0)


def test_line_is_straight_rest_to_rest_with_consistent_derivatives() -> None:
    line = LineTask(KIN, (7.5, -2.0), (6.5, -1.0), 4.0)
    assert np.allclose(line.sample(0.0).p, (7.5, -2.0))
    assert np.allclose(line.sample(4.0).p, (6.5, -1.0))
    for t in (0.0, 4.0):
        assert np.allclose(line.sample(t).qd, 0.0)
    for t in np.linspace(0.0, 4.0, 9):
        p = line.sample(float(t)).p
        assert (p[0] - 7.5) == pytest.approx(-(p[1] + 2.0))  # on the line x + y = 5.5
    assert_derivatives(line, np.linspace(0.2, 3.8, 7))
    check_trajectory(line, KIN)


def test_clamped_spline_agrees_with_scipy() -> None:
    interpolate = pytest.importorskip("scipy.interpolate")
    times = np.array([0.0, 1.0, 2.5, 4.0, 6.0])
    values = np.array([[0.0, 1.0], [0.5, 0.2], [0.1, -0.3], [0.7, 0.0], [0.2, 0.4]])
    ours = ClampedCubicSpline(times, values)
    ref = interpolate.CubicSpline(times, values, bc_type="clamped")
    for t in np.linspace(0.01, 5.99, 57):
        got = ours.evaluate(float(t))
        for k in range(4):
            np.testing.assert_allclose(got[k], ref(t, k), atol=1e-10)
    with pytest.raises(TaskError, match="increase"):
        ClampedCubicSpline(np.array([0.0, 1.0, 1.0]), np.zeros((3, 2)))


def test_cartesian_spline_passes_its_waypoints_and_rests_at_the_ends() -> None:
    points = ((7.8, -2.12), (7.2, -1.4), (6.4, -2.0), (7.0, -2.8))
    task = CartesianSplineTask(KIN, (0.0, 3.0, 6.0, 9.0), points)
    for t, p in zip((0.0, 3.0, 6.0, 9.0), points, strict=True):
        np.testing.assert_allclose(task.sample(t).p, p, atol=1e-12)
    assert np.allclose(task.sample(0.0).qd, 0.0) and np.allclose(task.sample(9.0).qd, 0.0)
    assert_derivatives(task, [0.5, 2.2, 4.4, 7.7])  # away from the knots (qddd jumps there)
    check_trajectory(task, KIN)


def test_joint_spline_passes_its_waypoints_with_tip_filled_in() -> None:
    q = ((0.1, -1.45), (0.4, -1.8), (0.2, -1.2))
    task = JointSplineTask(KIN, (0.0, 4.0, 8.0), q)
    np.testing.assert_allclose(task.start_q, q[0])
    np.testing.assert_allclose(task.sample(4.0).q, q[1])
    ref = task.sample(2.0)
    np.testing.assert_allclose(ref.p, KIN.tip_position(ref.q))
    np.testing.assert_allclose(ref.pd, KIN.tip_jacobian(ref.q) @ ref.qd)
    assert_derivatives(task, [1.0, 3.0, 5.5, 7.0])
    with pytest.raises(TaskError, match="first waypoint time must be 0"):
        JointSplineTask(KIN, (1.0, 2.0), ((0.1, -1.4), (0.2, -1.5)))


def test_approach_respects_its_limits_and_joins_without_a_step() -> None:
    limits = ApproachLimits(np.array([0.05, 0.08]), np.array([0.04, 0.1]), 1.0)
    q_now = np.array([-0.3, -2.2])
    task = Ramped(simulation_circle(KIN), 2.0, 0.0)
    plan = with_approach(KIN, task, q_now, limits)
    assert isinstance(plan, Sequence)
    approach = plan.segments[0]
    assert isinstance(approach, QuinticApproach)
    ts = np.linspace(0.0, approach.duration, 2001)
    refs = [approach.sample(float(t)) for t in ts]
    peak_rate = np.max(np.abs([r.qd for r in refs]), axis=0)
    peak_accel = np.max(np.abs([r.qdd for r in refs]), axis=0)
    assert np.all(peak_rate <= limits.max_rate * (1 + 1e-6))
    assert np.all(peak_accel <= limits.max_accel * (1 + 1e-3))
    assert np.any(np.isclose(peak_rate, limits.max_rate, rtol=1e-3)) or np.any(
        np.isclose(peak_accel, limits.max_accel, rtol=1e-2)
    )  # as short as the limits allow
    np.testing.assert_allclose(plan.sample(0.0).q, q_now)
    assert np.allclose(plan.sample(0.0).qd, 0.0)
    seam = approach.duration
    before, after = plan.sample(seam - 1e-9), plan.sample(seam + 1e-9)
    for name in ("q", "qd", "qdd"):
        np.testing.assert_allclose(getattr(before, name), getattr(after, name), atol=1e-6)
    assert_derivatives(plan, [0.5 * seam, seam + 0.7, seam + 5.0], rtol=1e-3)
    check_trajectory(plan, KIN, start_tolerance=0.0)


def test_no_approach_when_already_at_the_start() -> None:
    task = Ramped(simulation_circle(KIN), 2.0, 0.0)
    assert with_approach(KIN, task, task.start_q, ApproachLimits.default()) is task


def test_plan_approach_minimum_duration() -> None:
    q = np.array([0.1, -1.5])
    short = plan_approach(KIN, q, q + 1e-3, ApproachLimits.default())
    assert short.duration == 1.0
    assert np.allclose(short.sample(5.0).q, q + 1e-3)


def test_sequence_rules() -> None:
    circle = simulation_circle(KIN)
    line = LineTask(KIN, (7.8, -2.12), (7.0, -2.0), 3.0)
    with pytest.raises(TaskError, match="only the last"):
        Sequence((circle, line))
    seq = Sequence((line, TimeShifted(line, 1.0)))
    assert seq.duration == pytest.approx(5.0)
    assert seq.segment_at(3.5) == (1, pytest.approx(0.5))


def test_resume_plan_goes_back_to_where_the_reference_stopped() -> None:
    task = Ramped(simulation_circle(KIN), 2.0, 0.0)
    tau = 4.3
    stopped = task.sample(tau)
    q_now = stopped.q + np.array([0.05, -0.04])
    plan = resume_plan(KIN, task, tau, q_now, ApproachLimits.default(), ramp=1.0)
    np.testing.assert_allclose(plan.sample(0.0).q, q_now)
    assert np.allclose(plan.sample(0.0).qd, 0.0)
    approach = plan.segments[0]
    at_join = plan.sample(approach.duration)
    np.testing.assert_allclose(at_join.q, stopped.q, atol=1e-12)
    assert np.allclose(at_join.qd, 0.0)
    # then the rest of the task, on the same path, at full speed after the ramp
    later = plan.sample(approach.duration + 1.0 + 2.0)
    np.testing.assert_allclose(later.q, task.sample(tau + 2.5).q, atol=1e-9)


def test_reference_time_scaling() -> None:
    ref = Reference(np.ones(2), np.array([1.0, 2.0]), np.array([3.0, 4.0]), np.ones(2))
    assert ref.time_scaled(1.0) is ref
    half = ref.time_scaled(0.5, 0.25)
    np.testing.assert_allclose(half.qd, [0.5, 1.0])
    np.testing.assert_allclose(half.qdd, [3.0 * 0.25 + 0.25, 4.0 * 0.25 + 0.5])
    np.testing.assert_allclose(half.qddd, [0.125 + 3 * 3.0 * 0.5 * 0.25, 0.125 + 3 * 4.0 * 0.125])
    rest = Reference.at_rest([0.1, -1.2])
    assert np.all(rest.qd == 0.0) and rest.p is None


# --- configuration ---------------------------------------------------------------------------


def test_task_from_config_circle_presets() -> None:
    task = task_from_config({"kind": "circle", "preset": "simulation", "laps": 2}, KIN)
    assert isinstance(task, Ramped) and task.duration == pytest.approx(20.0 + 2.0)
    np.testing.assert_allclose(task.sample(0.0).p, [7.80, -2.12])
    forever = task_from_config({"kind": "circle", "preset": "experiment", "ramp": 0}, KIN)
    assert isinstance(forever, CircleTask) and forever.duration == math.inf
    custom = task_from_config(
        {"kind": "circle", "center": [6.8, -2.0], "radius": 0.5, "period": 8.0, "phase": 1.0},
        KIN,
    )
    assert custom.horizon == pytest.approx(2.0 + 8.0)


def test_task_from_config_other_kinds() -> None:
    line = task_from_config(
        {"kind": "line", "start": [7.5, -2], "end": [6.5, -1], "duration": 4}, KIN
    )
    assert line.duration == 4.0
    spline = task_from_config(
        {
            "kind": "cartesian_spline",
            "waypoints": [{"t": 0, "p": [7.8, -2.12]}, {"t": 3, "p": [7.2, -1.4]}],
        },
        KIN,
    )
    assert spline.duration == 3.0
    joints = task_from_config(
        {
            "kind": "joint_spline",
            "waypoints": [
                {"t": 0, "q": {"boom": 0.1, "arm": -1.45}},
                {"t": 5, "q": {"boom": 0.3, "arm": -1.6}},
            ],
        },
        KIN,
    )
    np.testing.assert_allclose(joints.sample(5.0).q, [0.3, -1.6])


@pytest.mark.parametrize(
    ("data", "key", "reason"),
    [
        ({"kind": "spiral"}, "kind", "must be one of"),
        ({"kind": "circle", "preset": "simulation", "radus": 1}, "radus", "unknown key"),
        ({"kind": "circle", "center": [6.8, -2.1]}, "radius", "required key is missing"),
        (
            {"kind": "circle", "preset": "simulation", "period": 5, "angular_rate": 1},
            "period",
            "not both",
        ),
        ({"kind": "circle", "preset": "simulation", "radius": 2.5}, "task", "soft limits"),
        (
            {"kind": "line", "start": [7.5, -2], "end": [16, 0], "duration": 2},
            "task",
            "soft limits|reach",
        ),
        (
            {"kind": "cartesian_spline", "waypoints": [{"t": 0, "p": [7, -2]}]},
            "waypoints",
            "at least 2",
        ),
        (
            {"kind": "joint_spline", "waypoints": [{"t": 0, "q": {"boom": 0}}, {"t": 1}]},
            "waypoints[0].q.arm",
            "missing",
        ),
    ],
)
def test_task_from_config_errors_name_the_key(data, key: str, reason: str) -> None:
    with pytest.raises(ConfigError, match=reason) as info:
        task_from_config(data, KIN, source="daemon.yaml")
    assert info.value.file == "daemon.yaml"
    assert info.value.key.endswith(key)
