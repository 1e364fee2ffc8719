"""The command limiter: saturation, slew rate, soft joint limits, the resume rule."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from revnm.config import ConfigError, Section
from revnm.control.limits import CommandLimiter, soft_limit_scale
from revnm.kinematics import Kinematics
from revnm.machine import load_machine

MACHINE = load_machine()
KIN = Kinematics.from_machine(MACHINE)
MID = np.array([0.1, -1.45])  # well inside both strokes
T = 0.05


def limiter(**kw) -> CommandLimiter:
    return CommandLimiter.from_machine(MACHINE, **kw)


def q_at_piston(y: np.ndarray) -> np.ndarray:
    return KIN.joint_from_piston(np.asarray(y, float))


def test_saturation_and_slew() -> None:
    lim = CommandLimiter(KIN, 0.8, 8.0, period=T)
    out = lim.apply(np.array([2.0, -2.0]), MID, T)
    np.testing.assert_allclose(out.u, [0.4, -0.4])  # one slew step of 8/s * 50 ms
    assert out.rate_limited.all() and out.saturated.all()
    for _ in range(3):
        out = lim.apply(np.array([2.0, -2.0]), MID, T)
    np.testing.assert_allclose(out.u, [0.8, -0.8])  # then the bound
    assert not out.rate_limited.any() and out.saturated.all()
    assert out.active(("boom", "arm")) == ("saturation:boom", "saturation:arm")


def test_slew_never_grows_with_a_gap() -> None:
    lim = limiter()
    out = lim.apply(np.array([1.0, 1.0]), MID, 2.0)  # 2 s since the last command
    np.testing.assert_allclose(out.u, [0.4, 0.4])


@given(
    st.lists(
        st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.floats(0.0, 0.5)),
        min_size=1,
        max_size=60,
    ),
    st.floats(0.1, 1.0),
)
@settings(max_examples=200, deadline=None)
def test_output_bounded_and_slew_limited(steps, max_abs: float) -> None:
    lim = CommandLimiter(KIN, max_abs, 8.0, period=T)
    previous = np.zeros(2)
    for a, b, dt in steps:
        out = lim.apply(np.array([a, b]), MID, dt)
        assert np.all(np.abs(out.u) <= max_abs + 1e-12)
        assert np.all(np.abs(out.u - previous) <= 8.0 * min(dt, T) + 1e-12)
        previous = out.u


def test_soft_limit_scale_law() -> None:
    margin = np.array([0.06])
    assert soft_limit_scale(np.array([0.06]), margin, 0.25) == pytest.approx(1.0)
    assert soft_limit_scale(np.array([0.2]), margin, 0.25) == 1.0
    assert soft_limit_scale(np.array([0.015]), margin, 0.25) == 0.0
    assert soft_limit_scale(np.array([0.0]), margin, 0.25) == 0.0
    d = np.linspace(0.0, 0.1, 201)
    k = soft_limit_scale(d, np.full_like(d, 0.06), 0.25)
    assert np.all(np.diff(k) >= 0.0)  # monotone: decelerates as the end nears
    assert soft_limit_scale(np.array([0.0375]), margin, 0.25) == pytest.approx(0.5)


@pytest.mark.parametrize("joint", [0, 1])
def test_soft_limits_scale_only_towards_the_near_end(joint: int) -> None:
    lim = limiter()
    stroke, margin = KIN.stroke[joint], KIN.soft_margin[joint]
    y = KIN.piston_position(MID)
    y[joint] = stroke - 0.5 * margin  # inside the margin at the extended end
    q = q_at_piston(y)
    u = np.zeros(2)
    u[joint] = 0.3
    lim.reset()
    towards = lim.apply(u, q, T)
    expected = soft_limit_scale(np.array([0.5 * margin]), np.array([margin]), 0.25)[0]
    assert towards.soft_scale[joint] == pytest.approx(expected)
    assert towards.u[joint] == pytest.approx(0.3 * expected)
    assert f"soft:{('boom', 'arm')[joint]}" in towards.active(("boom", "arm"))
    lim.reset()
    away = lim.apply(-u, q, T)
    assert away.soft_scale[joint] == 1.0 and away.u[joint] == pytest.approx(-0.3)
    y[joint] = 0.1 * margin  # now at the retracted end, in the zero zone
    lim.reset()
    stopped = lim.apply(-u, q_at_piston(y), T)
    assert stopped.u[joint] == 0.0


def test_resume_starts_from_the_cabs_applied_command() -> None:
    lim = limiter()
    for _ in range(10):
        lim.apply(np.array([0.9, -0.9]), MID, T)
    lim.reset()  # after a hold: valves neutral
    out = lim.apply(np.array([0.9, -0.9]), MID, T)
    np.testing.assert_allclose(out.u, [0.4, -0.4])
    lim.reset(np.array([0.3, 0.0]))  # the cab reports what it applies
    out = lim.apply(np.array([0.9, -0.9]), MID, T)
    np.testing.assert_allclose(out.u, [0.7, -0.4])
    lim.reset(np.array([np.nan, 5.0]))
    np.testing.assert_allclose(lim.previous, [0.0, 1.0])


def test_non_finite_inputs_go_neutral() -> None:
    lim = limiter()
    out = lim.apply(np.array([np.nan, 0.2]), MID, T)
    assert out.u[0] == 0.0 and out.invalid[0] and not out.invalid[1]
    assert "invalid:boom" in out.active(("boom", "arm"))
    lim.reset()
    out = lim.apply(np.array([0.2, 0.2]), np.array([np.nan, -1.45]), T)
    assert out.u[0] == 0.0 and out.u[1] == pytest.approx(0.2)


def test_from_config_may_only_tighten() -> None:
    lim = CommandLimiter.from_config(Section({"max_abs": 0.7, "max_rate": 4.0}, "d.yaml"), MACHINE)
    assert lim.max_abs == 0.7 and lim.max_rate == 4.0
    with pytest.raises(ConfigError, match="max_rate"):
        CommandLimiter.from_config(Section({"max_rate": 20.0}, "d.yaml"), MACHINE)
