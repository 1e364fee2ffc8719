"""The tick's scalar and fast forms (issue 13) decide exactly as the forms they replace:
the limiter's inlined clips as numpy's minimum / maximum (NaN, infinities, signed zeros),
the supervisor's handle_state as handle(StateReceived(...)) on any sequence of inputs, a
reference's floats as its arrays' values."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from revnm.control.limits import CommandLimiter
from revnm.control.supervisor import (
    Armed,
    Disarmed,
    LinkLost,
    ModelFault,
    Ready,
    Reset,
    StateReceived,
    StreamStarted,
    Supervisor,
    SupervisorError,
    TaskFinished,
)
from revnm.control.trajectory import (
    ApproachLimits,
    sample_time_scaled,
    task_from_config,
    with_approach,
)
from revnm.kinematics import Kinematics
from revnm.machine import load_machine
from revnm.protocol.events import DisarmCause
from revnm.protocol.messages import StatusBits

MACHINE = load_machine()
KIN = Kinematics.from_machine(MACHINE)
MID = np.array([0.1, -1.45])  # well inside both strokes: the soft limits do not act
SPECIAL = [np.nan, np.inf, -np.inf, 0.0, -0.0, 5e-324, -5e-324, 0.3, -0.3, 2.0, -2.0, 0.8]


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.array_equal(np.asarray(a).view(np.int64), np.asarray(b).view(np.int64)))


def test_the_limiters_clips_decide_as_numpys_minimum_and_maximum() -> None:
    max_abs, rate, period = 0.8, 8.0, 0.05
    for u0, u1, prev0, prev1 in itertools.product(SPECIAL, SPECIAL[:8], SPECIAL[3:], [-0.0]):
        lim = CommandLimiter(KIN, max_abs, rate, period=period)
        lim.reset(np.array([prev0, prev1]))
        previous = lim.previous
        u = np.array([u0, u1])
        out = lim.apply(u, MID, period)
        # the array form: neutral for what is not finite, saturation, slew
        f = np.where(np.isfinite(u), u, 0.0) * out.soft_scale
        clipped = np.minimum(np.maximum(f, -max_abs), max_abs)
        step = rate * period
        expected = np.minimum(np.maximum(clipped, previous - step), previous + step)
        assert _same_bits(out.u, expected), (u, previous, out.u, expected)
        assert out.saturated.tolist() == (clipped != f).tolist()
        assert out.rate_limited.tolist() == (expected != clipped).tolist()


_status = st.sampled_from(
    [
        StatusBits.OPERATOR_ENABLE,
        StatusBits(0),
        StatusBits.OPERATOR_ENABLE | StatusBits.EMERGENCY_STOP,
        StatusBits.OPERATOR_ENABLE | StatusBits.SENSOR_FAULT,
    ]
)
_state = st.builds(
    StateReceived, _status, st.booleans(), st.sampled_from([(), ("q[boom] jumped",)])
)
_other = st.sampled_from(
    [
        Ready(),
        StreamStarted(3, None),
        Armed(),
        Disarmed(DisarmCause.ENABLE_RELEASED),
        LinkLost(None, 1.0),  # type: ignore[arg-type]
        ModelFault("x"),
        TaskFinished(),
        Reset("operator"),
    ]
)


@settings(max_examples=300, deadline=None)
@given(inputs=st.lists(_state | _state | _state | _other, max_size=60), rearm=st.integers(1, 4))
def test_handle_state_is_handle_of_a_state_received(inputs: list, rearm: int) -> None:
    fast, slow = Supervisor(rearm), Supervisor(rearm)
    for event in inputs:
        results = []
        for sup in (fast, slow):
            try:
                if isinstance(event, StateReceived) and sup is fast:
                    results.append(sup.handle_state(event.status, event.armed, event.issues))
                else:
                    results.append(sup.handle(event))
            except SupervisorError as error:
                results.append(("refused", str(error)))
        assert results[0] == results[1]
        assert (fast.state, fast.good_streak, fast.model_ok, fast.command_mode()) == (
            slow.state,
            slow.good_streak,
            slow.model_ok,
            slow.command_mode(),
        )


def test_a_references_floats_are_its_arrays_values_and_derived_ones_have_none() -> None:
    """Reference.as_floats (what the tick reads instead of converting the arrays again)."""
    tasks = [
        {"kind": "circle", "preset": "simulation", "laps": 1},
        {"kind": "line", "start": [6.0, 1.0], "end": [7.0, 0.5], "duration": 4.0},
        {
            "kind": "joint_spline",
            "waypoints": [
                {"t": 0.0, "q": {"boom": 0.1, "arm": -1.6}},
                {"t": 3.0, "q": {"boom": 0.3, "arm": -1.4}},
            ],
        },
    ]
    for config in tasks:
        task = task_from_config(config, KIN)
        plan = with_approach(KIN, task, np.array([0.0, -1.7]), ApproachLimits.default(2))
        for t in np.linspace(0.0, plan.duration + 1.0, 37):
            for rate, rate_dot in ((1.0, 0.0), (0.6, 0.3)):
                ref = sample_time_scaled(plan, float(t), rate, rate_dot)
                assert ref.as_floats == [a.tolist() for a in (ref.q, ref.qd, ref.qdd, ref.qddd)]
                assert all(type(x) is float for row in ref.as_floats for x in row)
            assert plan.sample(float(t)).as_floats is not None
            assert ref.time_scaled(0.5).as_floats is None
            assert dataclasses.replace(ref, q=ref.q + 1.0).as_floats is None
