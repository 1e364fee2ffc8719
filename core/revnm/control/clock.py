"""The trajectory clock: trajectory time tau (s) advanced on the states' sample times.

DESIGN.md, Time: "The trajectory clock of the daemon runs on the state's t (the sample
instant), so a lockstep HIL can run the closed loop faster than real time". PROTOCOL.md,
Controller watchdog: on link loss the controller "stops its trajectory clock ... and never
tries to catch up with where the reference moved meanwhile".

The clock runs at a rate r in [0, 1] (trajectory seconds per sample-time second):

- named pause reasons (hold, link loss, ...) set r to 0 at once: the reference stands still;
- a per-tick cap (the start logic's creep rate while the machine has not moved yet) lowers r
  at once as well;
- when the cap rises or the last pause reason is lifted, r ramps back up linearly over
  ``ramp_time`` s, so the reference's velocity (q_tau r, see
  :meth:`revnm.control.trajectory.Reference.time_scaled`) restarts from zero instead of
  stepping to full speed.

tau advances by ``r dt`` with dt the difference of consecutive sample times, so time spent
paused is never caught up. A step larger than ``max_step`` s (a gap in the states) or a step
backwards (a new cab epoch: another clock) re-anchors the clock without advancing it.

Sans-IO: nothing here reads a clock. :meth:`TrajectoryClock.update` runs every tick
(real-time path: scalar arithmetic only).
"""

from __future__ import annotations

import math
from enum import StrEnum

__all__ = ["PauseReason", "TrajectoryClock"]


class PauseReason(StrEnum):
    """Why the clock stands still (several may hold at once)."""

    NOT_RUNNING = "not_running"
    """The supervisor is not in RUNNING: holding, link lost, fault, e-stop, done."""
    START = "start"
    """Swashplate start: commanded but not moving (a cap, see :mod:`revnm.control.start_logic`)."""
    LINK_LOST = "link_lost"
    """No states for the watchdog time (PROTOCOL.md, Controller watchdog)."""
    HOLD = "hold"
    """Any other hold the caller wants to name."""


class TrajectoryClock:
    """Trajectory time tau on sample times; see the module docstring.

    Parameters:
        ramp_time: s from rate 0 to rate 1 after a pause (> 0; default 1 s).
        max_step: s; a larger gap between two sample times is not counted (default 0.25 s,
            the controller watchdog time: a longer gap is a link loss anyway).
    """

    def __init__(self, *, ramp_time: float = 1.0, max_step: float = 0.25) -> None:
        if not (ramp_time > 0.0 and math.isfinite(ramp_time)):
            raise ValueError(f"ramp_time must be > 0 s, got {ramp_time}")
        if not (max_step > 0.0 and math.isfinite(max_step)):
            raise ValueError(f"max_step must be > 0 s, got {max_step}")
        self.ramp_time = ramp_time
        self.max_step = max_step
        self._tau = 0.0
        self._rate = 0.0
        self._rate_dot = 0.0
        self._t_last: float | None = None
        self._reasons: set[PauseReason] = set()

    # --- read-only view -------------------------------------------------------------------

    @property
    def tau(self) -> float:
        """Trajectory time, s."""
        return self._tau

    @property
    def rate(self) -> float:
        """Current rate r, trajectory s per sample-time s, in [0, 1]."""
        return self._rate

    @property
    def rate_dot(self) -> float:
        """dr/dt over the last update, 1/s (positive while ramping up, 0 otherwise)."""
        return self._rate_dot

    @property
    def paused_by(self) -> frozenset[PauseReason]:
        return frozenset(self._reasons)

    @property
    def paused(self) -> bool:
        return bool(self._reasons)

    # --- inputs ------------------------------------------------------------------------------

    def reset(self, tau: float = 0.0) -> None:
        """Restart at trajectory time ``tau`` (a new plan), at rest; pause reasons are kept."""
        self._tau = float(tau)
        self._rate = 0.0
        self._rate_dot = 0.0
        self._t_last = None

    def pause(self, reason: PauseReason) -> None:
        """Stop at once (rate 0 from the next update on) until :meth:`resume` of every reason."""
        self._reasons.add(reason)
        self._rate = 0.0
        self._rate_dot = 0.0

    def resume(self, reason: PauseReason) -> None:
        """Lift one pause reason; with none left, the rate ramps up from 0 at the next updates."""
        self._reasons.discard(reason)

    def update(self, t: float, cap: float = 1.0) -> float:
        """Advance to sample time ``t`` (s) with the rate capped at ``cap`` (0..1); return tau.

        Real-time path.
        """
        dt = 0.0 if self._t_last is None else t - self._t_last
        self._t_last = t
        if not 0.0 < dt <= self.max_step:  # first sample, a gap, or another cab clock
            dt = 0.0
        target = 0.0 if self._reasons else min(max(cap, 0.0), 1.0)
        previous = self._rate
        if target <= previous:
            self._rate = target  # slowing down is immediate: the reference only stops
        else:
            self._rate = min(target, previous + dt / self.ramp_time)
        self._rate_dot = (self._rate - previous) / dt if dt > 0.0 and self._rate > previous else 0.0
        self._tau += self._rate * dt
        return self._tau
