"""Swashplate-start logic: "commanded but not moving" when motion starts from rest.

The paper's machine (Experiments, Fig. experimentjoint, yellow zone): "no flow outputs despite
the presence of input signals, due to insufficient output flow caused by changes in the pump
swashplate angle" -- the valve spools also command the pump's displacement, so from rest a
joint moves only once the pump has stroked up. The emulator models this (negative flow
control from standby, plus the open-centre bypass that must close before a load lifts).

If the trajectory clock kept running meanwhile, the reference would run away from a machine
that cannot follow, the PD error (and any integrator) would wind up, and the joint would jump
when the flow comes. So, per tick:

- a joint is *commanded* when the valve command the cab applies (PROTOCOL.md State ``u``) is
  beyond its dead zone by ``command_margin``: u > D_r + margin or u < D_l - margin;
- it is *moving* when its estimated rate in the commanded direction exceeds
  ``rate_threshold`` rad/s (a joint sagging the other way is not moving as commanded);
- phases:

  ============  ===============================================================  ============
  phase         when                                                             clock cap
  ============  ===============================================================  ============
  AT_REST       nothing commanded (after ``rest_time`` s of that)                1
  STARTING      from rest, some commanded joint is not moving                    1 while the
                                                                                 lead is below
                                                                                 ``max_lead``,
                                                                                 then
                                                                                 creep_rate
  FOLLOWING     every commanded joint moves (until all rest for ``rest_time``)   1
  FAULT         STARTING for longer than ``timeout`` s: "commanded but never     0
                moved", a hydraulic fault (latched until :meth:`reset`)
  ============  ===============================================================  ============

While STARTING, the reference may lead a joint that is commanded but not moving by
``max_lead`` rad (the lead is |q_ref - q|, given by the caller each tick); beyond that the
clock stops (``creep_rate`` 0, the default) until the joint moves. A bounded lead rather than
an immediate stop: the command must still rise to where the joint breaks away, which can be
well beyond the valve's own dead zone (open-centre valves: the 39 t emulator's boom needs
u ~ 0.3 against its eq 10 D_r = 0.1, and the PD gets there with kp * max_lead = 20 * 0.02 =
0.4), or the start would wait for the timeout. Integrating terms are held
(``hold_integrators``). When the joint moves, the clock's rate ramps back to 1 from where it stood
(:class:`revnm.control.clock.TrajectoryClock`): the reference continues from where it paused,
without a jump, and the error to make up is at most ``max_lead``.

The defaults below are the 39 t bench's. On another machine they are derived from its
commissioning file (:mod:`revnm.control.derived`: ``command_margin`` from the measured dead
zones, ``max_lead`` so that the controller's kp reaches the measured breakaway, ``timeout``
from the measured start delays and the slew rate), and the dead zone "commanded" is judged
against is the compensator's, else the measured one.

Out of scope: a pump pre-stroke (the swashplate up before the motion starts) is not
implemented. The cab protocol has no pump command, and negative flow control strokes the pump
up only once flow leaves the centre bypass: a spool held inside its dead zone before a start
throttles the bypass and raises the supply pressure but diverts no flow, so the pump stays at
its minimum displacement (a prototype changed nothing: docs/PRECISION.md, "Starts from rest
and the supply"), and flow before the motion is motion before the reference.

Real-time path: :meth:`StartLogic.update` (small numpy arithmetic only).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from revnm._frozen import constructor
from revnm.config import Section
from revnm.control._floats import floats

__all__ = ["StartConfig", "StartLogic", "StartPhase", "StartStatus"]

FloatArray = np.ndarray


class StartPhase(StrEnum):
    AT_REST = "at_rest"
    STARTING = "starting"
    FOLLOWING = "following"
    FAULT = "fault"


@dataclass(frozen=True)
class StartConfig:
    """command_margin: command units beyond the dead zone; rate_threshold: rad/s;
    max_lead: rad; timeout: s; creep_rate: clock rate past max_lead while starting (0..1);
    rest_time: s."""

    command_margin: float = 0.05
    rate_threshold: float = 0.01
    max_lead: float = 0.02
    timeout: float = 3.0
    creep_rate: float = 0.0
    rest_time: float = 0.5

    def __post_init__(self) -> None:
        if not (
            self.command_margin >= 0.0
            and self.rate_threshold > 0.0
            and self.max_lead >= 0.0
            and self.timeout > 0.0
            and 0.0 <= self.creep_rate <= 1.0
            and self.rest_time >= 0.0
        ):
            raise ValueError(f"invalid start logic configuration {self}")

    @classmethod
    def from_config(cls, sec: Section, defaults: StartConfig | None = None) -> StartConfig:
        """Read the section; keys left out keep `defaults` (the machine's derived values,
        :func:`revnm.control.derived.derive_defaults`; None: this class's defaults)."""
        d = defaults or cls()
        out = cls(
            command_margin=sec.number("command_margin", d.command_margin, ge=0.0),
            rate_threshold=sec.number("rate_threshold", d.rate_threshold, gt=0.0),
            max_lead=sec.number("max_lead", d.max_lead, ge=0.0),
            timeout=sec.number("timeout", d.timeout, gt=0.0),
            creep_rate=sec.number("creep_rate", d.creep_rate, ge=0.0, le=1.0),
            rest_time=sec.number("rest_time", d.rest_time, ge=0.0),
        )
        sec.done()
        return out


@dataclass(frozen=True, slots=True)
class StartStatus:
    """One tick of the start logic, for the loop and telemetry.

    phase; time_in_phase: s (in FAULT: since the start began); clock_cap: the trajectory
    clock's rate cap (0..1);
    hold_integrators: freeze integrating terms; waiting: (n,) bool, commanded and not moving;
    timed_out: True on the tick the phase became FAULT (tell the supervisor: StartTimeout).
    """

    phase: StartPhase
    time_in_phase: float
    clock_cap: float
    hold_integrators: bool
    waiting: FloatArray
    timed_out: bool = False


_start_status = constructor(StartStatus)  # (every tick's status, built through its slots)


class StartLogic:
    """See the module docstring.

    Parameters:
        dead_zone: (n, 2) per joint (D_l, D_r), command units (the compensator's values).
        direction: (n,) sign(dq/du) per joint (:func:`revnm.control.controllers.joint_directions`).
        config: thresholds and times.
    """

    def __init__(
        self, dead_zone: FloatArray, direction: FloatArray, config: StartConfig | None = None
    ) -> None:
        dz = np.asarray(dead_zone, dtype=float).reshape(-1, 2)
        self.config = config or StartConfig()
        self._low = dz[:, 0] - self.config.command_margin
        self._high = dz[:, 1] + self.config.command_margin
        self.direction = np.asarray(direction, dtype=float)
        # per joint (low, high, direction) as Python floats for update's scalar loop
        self._joints = tuple(
            zip(self._low.tolist(), self._high.tolist(), self.direction.tolist(), strict=True)
        )
        self.reset()

    def reset(self) -> None:
        """Back to AT_REST (after any hold: the pump may have gone back to standby)."""
        self._phase = StartPhase.AT_REST
        self._since: float | None = None
        self._quiet_since: float | None = None

    @property
    def phase(self) -> StartPhase:
        return self._phase

    def update(
        self, t: float, u_applied: FloatArray, qd: FloatArray, lead: FloatArray | None = None
    ) -> StartStatus:
        """One tick at sample time t (s) with the cab's applied command, the estimated joint
        rates (rad/s) and the reference's lead q_ref - q (rad; None: treated as beyond
        ``max_lead``). Real-time path."""
        cfg = self.config
        threshold = cfg.rate_threshold
        # per joint in Python floats: the array formulas (u > high) | (u < low) and
        # direction * sign(u) * qd > rate_threshold, without a numpy call per operation
        commanded, waiting = [], []
        u_list, qd_list = floats(u_applied), floats(qd)
        for ui, rate, (low, high, direction) in zip(u_list, qd_list, self._joints, strict=True):
            on = ui > high or ui < low
            sign = 1.0 if ui > 0.0 else -1.0 if ui < 0.0 else ui  # np.sign (0 and NaN kept)
            commanded.append(on)
            waiting.append(on and not direction * sign * rate > threshold)
        any_commanded, any_waiting = any(commanded), any(waiting)
        if self._since is None:
            self._since = t
        phase, timed_out = self._phase, False

        if phase is StartPhase.AT_REST:
            if any_commanded:
                phase = StartPhase.STARTING if any_waiting else StartPhase.FOLLOWING
        elif phase is StartPhase.STARTING:
            if not any_commanded:
                phase = StartPhase.AT_REST
            elif not any_waiting:
                phase = StartPhase.FOLLOWING
            elif t - self._since > cfg.timeout:
                phase, timed_out = StartPhase.FAULT, True
        elif phase is StartPhase.FOLLOWING:
            if any_commanded:
                self._quiet_since = None
            else:
                self._quiet_since = t if self._quiet_since is None else self._quiet_since
                if t - self._quiet_since >= cfg.rest_time:
                    phase = StartPhase.AT_REST

        if phase is not self._phase:
            if phase is not StartPhase.FAULT:  # (FAULT counts from the start of the start)
                self._since = t
            self._phase, self._quiet_since = phase, None
        if phase is StartPhase.STARTING:
            led = lead is not None and all(
                abs(x) < cfg.max_lead for x, w in zip(floats(lead), waiting, strict=True) if w
            )
            cap = 1.0 if led else cfg.creep_rate
        else:
            cap = 0.0 if phase is StartPhase.FAULT else 1.0
        return _start_status(  # = StartStatus(phase, time_in_phase, ...), its field order
            phase,
            t - self._since,
            cap,
            phase in (StartPhase.STARTING, StartPhase.FAULT),
            np.array(waiting, dtype=bool),
            timed_out,
        )
