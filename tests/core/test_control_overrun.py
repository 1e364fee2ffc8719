"""The overrun policy: a stall faults at once, repeated overruns fault, a lone one is counted."""

from __future__ import annotations

import pytest

from revnm.control import OverrunMonitor, OverrunPolicy, TickOverrun

POLICY = OverrunPolicy(budget=0.02, stall=0.05, limit=3, window=20)
LATE, ON_TIME = 0.025, 0.001


def _faults(durations: list[float], policy: OverrunPolicy = POLICY) -> list[TickOverrun | None]:
    monitor = OverrunMonitor(policy)
    return [monitor.observe(d).fault for d in durations]


def test_a_lone_overrun_is_counted_not_a_fault() -> None:
    monitor = OverrunMonitor(POLICY)
    verdicts = [monitor.observe(d) for d in [ON_TIME] * 5 + [LATE] + [ON_TIME] * 5]
    assert [v.overrun for v in verdicts].count(True) == 1
    assert all(v.fault is None for v in verdicts)


def test_a_tick_longer_than_the_stall_time_faults_at_once() -> None:
    (fault,) = _faults([0.06])
    assert fault == TickOverrun(0.06, 0.05)


def test_the_third_overrun_within_the_window_faults() -> None:
    durations = [LATE, *[ON_TIME] * 8, LATE, *[ON_TIME] * 9, LATE]  # 3 in 20 ticks
    faults = _faults(durations)
    assert faults[:-1] == [None] * 19
    assert faults[-1] == TickOverrun(LATE, 0.02, 3, 20)


def test_overruns_further_apart_than_the_window_never_fault() -> None:
    durations = ([LATE] + [ON_TIME] * 9) * 10  # one in 10 ticks: 2 per window at most
    assert _faults(durations) == [None] * 100


def test_reset_forgets_the_recent_overruns() -> None:
    monitor = OverrunMonitor(POLICY)
    for d in (LATE, LATE):
        monitor.observe(d)
    monitor.reset()
    assert monitor.observe(LATE).fault is None
    assert monitor.observe(LATE).fault is None
    assert monitor.observe(LATE).fault is not None


def test_limit_one_is_the_strict_policy() -> None:
    assert _faults([LATE, ON_TIME, LATE], OverrunPolicy(limit=1, window=1)) == [
        TickOverrun(LATE, 0.02, 1, 1),
        None,
        TickOverrun(LATE, 0.02, 1, 1),
    ]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"budget": 0.0}, "budget <= stall"),
        ({"budget": 0.06}, "budget <= stall"),
        ({"limit": 0}, "limit <= window"),
        ({"limit": 21}, "limit <= window"),
    ],
)
def test_an_inconsistent_policy_is_refused(kwargs: dict[str, float], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        OverrunPolicy(**kwargs)
