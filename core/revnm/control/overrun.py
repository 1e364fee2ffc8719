"""When a late tick is a fault: the shell's overrun policy (sans-IO).

The daemon measures each tick from the state's arrival to the command's send. On a general
purpose kernel a single tick can be preempted past its budget by an unrelated process (the
campaign saw 25-250 ms on a loaded 2-core bench machine) while the command still leaves
inside the period, fresher than anything the cab's watchdog would act on. Latching a fault on
every such tick stopped healthy runs; ignoring overruns would hide a controller that no
longer keeps up (a model too slow for the machine, a starved CPU). So, like a loop-stall
failsafe (PX4, ArduPilot), the policy faults on a *stall* or on *repeated* overruns:

- a tick longer than ``stall`` s (default: the sampling period) faults at once: the next state
  was already due, the loop did not keep its rate;
- ``limit`` overruns of ``budget`` s within the last ``window`` ticks fault;
- any other overrun is counted and reported, not a fault.

:meth:`OverrunMonitor.observe` returns the :class:`~revnm.control.supervisor.TickOverrun`
to feed the supervisor, or None. Real-time path: a deque append and a comparison.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from revnm.control.supervisor import TickOverrun

__all__ = ["OverrunMonitor", "OverrunPolicy", "OverrunVerdict"]


@dataclass(frozen=True, slots=True)
class OverrunPolicy:
    """budget: s of tick time beyond which a tick is an overrun; stall: s beyond which one tick
    is a fault by itself (at least ``budget``); limit: overruns within ``window`` ticks that
    are a fault (1: every overrun is)."""

    budget: float = 0.02
    stall: float = 0.05
    limit: int = 3
    window: int = 20

    def __post_init__(self) -> None:
        if not 0.0 < self.budget <= self.stall:
            raise ValueError(f"need 0 < budget <= stall, got {self.budget}, {self.stall}")
        if not 1 <= self.limit <= self.window:
            raise ValueError(f"need 1 <= limit <= window, got {self.limit}, {self.window}")


@dataclass(frozen=True, slots=True)
class OverrunVerdict:
    """One observed tick: overrun (beyond the budget), and the fault to report, if any."""

    overrun: bool
    fault: TickOverrun | None = None


_ON_TIME = OverrunVerdict(overrun=False)


class OverrunMonitor:
    """Applies an :class:`OverrunPolicy` to the tick durations, one call per tick."""

    def __init__(self, policy: OverrunPolicy) -> None:
        self.policy = policy
        self._recent: deque[bool] = deque(maxlen=policy.window)
        self._count = 0  # overruns in _recent

    def observe(self, duration: float) -> OverrunVerdict:
        """Account one tick that took `duration` s."""
        policy = self.policy
        overrun = duration > policy.budget
        if len(self._recent) == policy.window:
            self._count -= self._recent[0]
        self._recent.append(overrun)
        self._count += overrun
        if not overrun:
            return _ON_TIME
        if duration > policy.stall:
            return OverrunVerdict(True, TickOverrun(duration, policy.stall))
        if self._count >= policy.limit:
            return OverrunVerdict(
                True, TickOverrun(duration, policy.budget, self._count, policy.window)
            )
        return OverrunVerdict(True)

    def reset(self) -> None:
        """Forget the recent ticks (a fault was reset: the count starts again)."""
        self._recent.clear()
        self._count = 0
