"""The trajectory clock: sample times, pause and resume without catching up, rate ramps."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from revnm.control.clock import PauseReason, TrajectoryClock

T = 0.05


def run(clock: TrajectoryClock, t0: float, n: int, cap: float = 1.0) -> float:
    tau = clock.tau
    for k in range(n):
        tau = clock.update(t0 + k * T, cap)
    return tau


def test_runs_on_sample_times_after_a_linear_ramp() -> None:
    clock = TrajectoryClock(ramp_time=1.0)
    assert clock.update(100.0) == 0.0  # the first sample only anchors
    # the rate ramps 0 -> 1 over 1 s: 20 samples, then tau grows 1:1 with t
    run(clock, 100.05, 20)
    assert clock.rate == pytest.approx(1.0)
    tau = clock.tau
    run(clock, 101.05, 40)
    assert clock.tau - tau == pytest.approx(40 * T)
    assert clock.rate_dot == 0.0


def test_pause_holds_tau_and_resume_never_catches_up() -> None:
    clock = TrajectoryClock(ramp_time=0.5)
    run(clock, 0.0, 40)
    clock.pause(PauseReason.LINK_LOST)
    tau_paused = clock.update(40 * T)
    assert clock.rate == 0.0
    # 3 s of samples while paused (or none at all: see below): tau does not move
    assert run(clock, 41 * T, 60) == tau_paused
    clock.resume(PauseReason.LINK_LOST)
    tau = run(clock, 101 * T, 10)  # the ramp: 10 samples to full rate
    assert clock.rate == pytest.approx(1.0)
    ramp = sum(k / 10 * T for k in range(1, 11))  # rates 0.1, 0.2, ... 1.0 over 10 samples
    assert tau - tau_paused == pytest.approx(ramp)
    # from then on 1:1 with sample time: the reference stays behind by the pause, for good
    run(clock, 111 * T, 20)
    assert clock.tau == pytest.approx(tau_paused + ramp + 20 * T)


def test_resume_after_silence_does_not_count_the_gap() -> None:
    clock = TrajectoryClock(ramp_time=0.05, max_step=0.25)
    run(clock, 0.0, 30)
    tau = clock.tau
    clock.pause(PauseReason.LINK_LOST)  # no samples at all while the link is lost
    clock.resume(PauseReason.LINK_LOST)
    assert clock.update(10.0) == tau  # a 8.5 s gap: re-anchored, not counted
    assert clock.update(10.05) == pytest.approx(tau + T)


def test_several_reasons_all_must_be_lifted() -> None:
    clock = TrajectoryClock()
    clock.pause(PauseReason.NOT_RUNNING)
    clock.pause(PauseReason.LINK_LOST)
    clock.resume(PauseReason.LINK_LOST)
    assert clock.paused and clock.paused_by == {PauseReason.NOT_RUNNING}
    assert run(clock, 0.0, 20) == 0.0
    clock.resume(PauseReason.NOT_RUNNING)
    assert run(clock, 1.0, 30) > 0.0


def test_cap_slows_at_once_and_recovers_with_the_ramp() -> None:
    clock = TrajectoryClock(ramp_time=1.0)
    run(clock, 0.0, 40)
    clock.update(40 * T, 0.1)
    assert clock.rate == pytest.approx(0.1)
    tau = clock.tau
    run(clock, 41 * T, 20, cap=0.1)
    assert clock.tau - tau == pytest.approx(20 * T * 0.1)
    clock.update(61 * T, 1.0)
    assert clock.rate == pytest.approx(0.1 + T / 1.0)
    assert clock.rate_dot == pytest.approx(1.0)


def test_time_going_backwards_re_anchors() -> None:
    clock = TrajectoryClock(ramp_time=0.05)
    run(clock, 50.0, 10)
    tau = clock.tau
    assert clock.update(3.0) == tau  # another cab clock (a new epoch)
    assert clock.update(3.05) == pytest.approx(tau + T)


def test_reset_restarts_at_rest() -> None:
    clock = TrajectoryClock()
    run(clock, 0.0, 40)
    clock.reset(2.5)
    assert clock.tau == 2.5 and clock.rate == 0.0
    assert clock.update(9.0) == 2.5


def test_invalid_parameters() -> None:
    with pytest.raises(ValueError):
        TrajectoryClock(ramp_time=0.0)
    with pytest.raises(ValueError):
        TrajectoryClock(max_step=-1.0)


@given(
    st.lists(
        st.tuples(
            st.floats(-0.1, 0.6),  # dt between samples (negative: another clock)
            st.floats(0.0, 1.0),  # cap
            st.sampled_from(["none", "pause", "resume"]),
        ),
        max_size=80,
    )
)
@settings(max_examples=200, deadline=None)
def test_never_ahead_of_sample_time_never_backwards(steps) -> None:
    clock = TrajectoryClock(ramp_time=0.7, max_step=0.25)
    t = 0.0
    clock.update(t)
    for dt, cap, action in steps:
        if action == "pause":
            clock.pause(PauseReason.HOLD)
        elif action == "resume":
            clock.resume(PauseReason.HOLD)
        before, rate_before = clock.tau, clock.rate
        t += dt
        tau = clock.update(t, cap)
        assert 0.0 <= clock.rate <= 1.0
        assert clock.rate <= max(cap, 0.0) + 1e-12 or clock.paused
        counted = dt if 0.0 < dt <= 0.25 else 0.0
        assert before <= tau <= before + counted + 1e-12  # at most 1:1, never catches up
        assert clock.rate - rate_before <= counted / 0.7 + 1e-12  # the ramp limits speed-ups
        if clock.paused:
            assert tau == before
