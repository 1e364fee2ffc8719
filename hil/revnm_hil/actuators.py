"""Actuator faults applied around `plant.advance`: a stuck valve spool and a failed pump.

Stuck spool. The plant has no "frozen spool" input, so the rig freezes it from outside, once
per period, through the valve's own model (eq 9-10): it sets the spool to the frozen position
``s`` and the hysteresis memory sigma to ``s / k_v``, and feeds that valve the command whose
dead-zone output is exactly sigma (``u = sigma + D_r`` for sigma > 0, ``sigma + D_l`` for
sigma < 0, 0 for s = 0). The play operator then holds sigma, the spool target is ``s`` and the
spool stays at ``s`` through all integration steps of the period: the freeze is exact with a
single `advance` call. Where no command in [-1, 1] produces that sigma (|sigma| below half
the hysteresis width, or past the dead-zone-shifted end of travel) the period is integrated
one step at a time with the spool reset before each step; the spool then drifts towards its
target by at most one step of its lag (8 % of the gap, < 0.01 of travel) before each reset.

Pump failure: the plant runs with ``max_flow = 0`` (no flow from the pump; the supply node
still has its relief and the open-centre bypass to tank).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from revnm_hil.faults import Component, FaultSpec, Scenario
from revnm_hil.plant import PlantParams, PlantState, advance

__all__ = ["Actuators"]

_EXACT_TOLERANCE = 1e-9


class Actuators:
    """Advances the plant one period with the scenario's valve and pump faults applied.

    The nominal path (no active actuator fault) is a single `plant.advance` call.
    """

    def __init__(self, params: PlantParams, scenario: Scenario) -> None:
        self.params = params
        # Built once, warm: a fault starting mid-run must not compute anything on the tick.
        self.failed_pump = params.with_changes(max_flow=0.0)
        _ = params.kernel_params, self.failed_pump.kernel_params
        self._scenario = scenario
        self._valves: Sequence[FaultSpec] = scenario.of(Component.VALVE)
        self._pumps: Sequence[FaultSpec] = scenario.of(Component.PUMP)
        self._frozen: dict[int, float] = {}  # fault index -> frozen spool position
        self._inexact_steps = 0  # integration steps done one by one (see module docstring)

    def warm_up(self, state: PlantState) -> None:
        """Load (or compile) the integrator before the first tick, on a throwaway copy."""
        u = np.zeros(state.q.shape[-1])
        advance(self.params, state, u)
        advance(self.failed_pump, state, u, steps=1)

    @property
    def stuck_mask(self) -> int:
        """Bit j set while joint j's spool is stuck in the current period."""
        active = self._scenario.active
        return sum({1 << f.joint for f in self._valves if active[f.index]})

    @property
    def inexact_periods(self) -> float:
        """Periods integrated step by step (a split period counts by its share)."""
        return self._inexact_steps / self.params.steps_per_period

    @property
    def pump_failed(self) -> bool:
        """A pump failure is active in the current period."""
        return any(self._scenario.active[f.index] for f in self._pumps)

    def advance(self, state: PlantState, u: np.ndarray, steps: int | None = None) -> PlantState:
        """The plant state one period (or ``steps`` integration steps) later with valve
        command `u` (2,) held. Real-time path."""
        active = self._scenario.active
        params = self.failed_pump if self.pump_failed else self.params
        stuck: dict[int, float] = {}
        for fault in self._valves:
            if not active[fault.index]:
                self._frozen.pop(fault.index, None)
                continue
            if fault.index not in self._frozen:  # just started: freeze here (or as told)
                here = float(state.spool[0, fault.joint])
                self._frozen[fault.index] = fault.params.get("position", here)
            stuck[fault.joint] = self._frozen[fault.index]
        n = params.steps_per_period if steps is None else steps
        if not stuck:
            return advance(params, state, u, steps=n)

        u = np.array(u, dtype=float)
        spool = np.array(state.spool[0])
        sigma = np.array(state.sigma[0])
        exact = True
        for joint, position in stuck.items():
            spool[joint] = position
            sigma[joint], u[joint], joint_exact = self._hold_command(joint, position)
            exact = exact and joint_exact
        frozen = state.with_values(spool=spool, sigma=sigma)
        if exact:
            return advance(params, frozen, u, steps=n)
        self._inexact_steps += n
        for _ in range(n):
            frozen = advance(params, frozen, u, steps=1)
            values = np.array(frozen.spool[0])
            values[list(stuck)] = list(stuck.values())
            frozen = frozen.with_values(spool=values)
        return frozen

    def _hold_command(self, joint: int, position: float) -> tuple[float, float, bool]:
        """(sigma, u, exact) that keep joint's spool at `position` (module docstring)."""
        p = self.params
        gain = float(p.valve_gain[joint])
        sigma = position / gain
        if abs(position) < _EXACT_TOLERANCE:
            return 0.0, 0.0, True
        if abs(sigma) < 0.5 * float(p.hysteresis_width[joint]):
            return 0.0, 0.0, False  # eq 10 forces sigma = 0 here
        shift = float(p.dead_right[joint]) if sigma > 0 else float(p.dead_left[joint])
        u = sigma + shift
        if abs(u) > 1.0:
            return sigma, float(np.clip(u, -1.0, 1.0)), False
        return sigma, u, True
