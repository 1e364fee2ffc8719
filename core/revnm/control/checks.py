"""Plausibility checks of each measurement: the supervisor's ``SensorFault`` input.

The codec already refuses NaN and infinity on the wire (PROTOCOL.md, Encoding), but "sensor
values are only checked to be finite: plausibility ... is for the supervisor to judge"
(:class:`revnm.protocol.messages.StateMessage`). This is that judgement. A state fails when:

===================  ============================================================================
check                fails when
===================  ============================================================================
finite               any q, u, pressure or pump value is NaN or infinite (in-process callers)
joint range          q is outside the cylinder-stroke joint limits by more than ``angle_tolerance``
joint jump           q changed faster than ``max_joint_rate`` rad/s since the previous good state
                     (over at least one nominal period; a joint of this machine cannot move that
                     fast: a spike or a swapped channel)
applied command      the cab's ``u`` is outside [-1, 1] (beyond ``u_tolerance``)
pressures            a chamber or supply pressure is outside ``pressure_range`` (Pa, gauge)
displacement         the pump displacement is outside [0, 1] by more than ``u_tolerance``
sample time          t did not increase since the previous state of the same stream
===================  ============================================================================

Call :meth:`SensorChecker.reset` when a new stream starts (another cab clock, no history).
Real-time path: :meth:`SensorChecker.check` (a few vector comparisons; the message strings
are built only when a check fails).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from revnm.config import Section
from revnm.control.estimation import Measurement
from revnm.kinematics import Kinematics

__all__ = ["CheckLimits", "SensorChecker"]

FloatArray = np.ndarray


@dataclass(frozen=True)
class CheckLimits:
    """angle_tolerance: rad beyond the stroke limits; max_joint_rate: rad/s (the emulated
    machine's arm peaks near 0.6 rad/s); pressure_range: (low, high) Pa; u_tolerance: command
    units / displacement fraction.

    The low end of ``pressure_range``: a chamber cannot go below vacuum, -1 bar gauge, but a
    chamber near vacuum (a falling load outrunning its make-up) read by a sensor with 1 bar
    of noise reads down to about -5 bar (4 standard deviations); -2 bar tripped the bench rig
    about once per simulated hour of closed-loop data collection. A broken sensor (open loop
    current: far below) is still caught. These are the 39 t bench's defaults; the daemon
    derives ``pressure_range`` from the machine's ``hydraulics`` section and
    ``max_joint_rate`` from its commissioning file (:mod:`revnm.control.derived`)."""

    angle_tolerance: float = 0.05
    max_joint_rate: float = 2.0
    pressure_range: tuple[float, float] = (-5.0e5, 4.5e7)
    u_tolerance: float = 0.01

    @classmethod
    def from_config(cls, sec: Section, defaults: CheckLimits | None = None) -> CheckLimits:
        """Read the section; keys left out keep `defaults` (the machine's derived values,
        :func:`revnm.control.derived.derive_defaults`; None: this class's defaults)."""
        d = defaults or cls()
        out = cls(
            angle_tolerance=sec.number("angle_tolerance", d.angle_tolerance, ge=0.0),
            max_joint_rate=sec.number("max_joint_rate", d.max_joint_rate, gt=0.0),
            pressure_range=sec.number_pair("pressure_range", d.pressure_range),
            u_tolerance=sec.number("u_tolerance", d.u_tolerance, ge=0.0),
        )
        if not out.pressure_range[0] < out.pressure_range[1]:
            raise sec.error("pressure_range", "must be [low, high] with low < high")
        sec.done()
        return out


class SensorChecker:
    """See the module docstring; ``joints`` name the joints in the messages it returns."""

    def __init__(
        self,
        kin: Kinematics,
        joints: Sequence[str],
        limits: CheckLimits | None = None,
        *,
        period: float = 0.05,
    ) -> None:
        self.limits = limits or CheckLimits()
        self.period = period
        lo, hi = kin.joint_limits()
        self._q_low = lo - self.limits.angle_tolerance
        self._q_high = hi + self.limits.angle_tolerance
        self._q_low_f = self._q_low.tolist()
        self._q_high_f = self._q_high.tolist()
        self.joints = tuple(joints)
        self.reset()

    def reset(self) -> None:
        """Forget the previous sample (a new stream: another cab clock)."""
        self._t_last: float | None = None
        self._q_last: FloatArray | None = None
        self._q_last_floats: list[float] | None = None  # (the same as floats)

    def check(self, m: Measurement, q_floats: list[float] | None = None) -> tuple[str, ...]:
        """Problems with ``m`` as short texts; empty when plausible. Real-time path
        (``q_floats``: ``m.q`` as floats when the caller has them).

        A failing sample is not kept as the reference for the next jump and time checks.
        """
        lim = self.limits
        q, u = m.q, m.u_applied
        q_list = m.q.tolist() if q_floats is None else q_floats
        if self._plausible(m, q_list):  # the fast path: one pass of scalar comparisons
            self._t_last, self._q_last, self._q_last_floats = m.t, q, q_list
            return ()
        issues: list[str] = []
        if not (math.isfinite(m.t) and np.all(np.isfinite(q)) and np.all(np.isfinite(u))):
            issues.append(f"not finite: t={m.t}, q={q.tolist()}, u={u.tolist()}")
            return tuple(issues)
        for i in np.flatnonzero((q < self._q_low) | (q > self._q_high)):
            issues.append(
                f"q[{self.joints[i]}] = {q[i]:.4f} rad outside "
                f"[{self._q_low[i]:.4f}, {self._q_high[i]:.4f}]"
            )
        if self._t_last is not None and self._q_last is not None:
            if not m.t > self._t_last:
                issues.append(f"t = {m.t} s did not increase (previous {self._t_last} s)")
            step = lim.max_joint_rate * max(m.t - self._t_last, self.period)
            for i in np.flatnonzero(np.abs(q - self._q_last) > step):
                issues.append(
                    f"q[{self.joints[i]}] jumped {q[i] - self._q_last[i]:+.4f} rad "
                    f"in {m.t - self._t_last:.3f} s"
                )
        bound = 1.0 + lim.u_tolerance
        for i in np.flatnonzero(np.abs(u) > bound):
            issues.append(f"u[{self.joints[i]}] = {u[i]:.4f} outside [-1, 1]")
        p_lo, p_hi = lim.pressure_range
        if m.pressures is not None:
            p = m.pressures
            reported = ~np.isnan(p)  # NaN marks a joint without pressure sensors
            bad = reported & (~np.isfinite(p) | (p < p_lo) | (p > p_hi))
            for i, side in zip(*np.nonzero(bad), strict=True):
                name = ("cap", "rod")[side]
                issues.append(f"p[{self.joints[i]}].{name} = {p[i, side]:.4g} Pa implausible")
        if m.supply_pressure is not None and not p_lo <= m.supply_pressure <= p_hi:
            issues.append(f"pump.p = {m.supply_pressure:.4g} Pa implausible")
        if m.displacement is not None and not (
            -lim.u_tolerance <= m.displacement <= 1.0 + lim.u_tolerance
        ):
            issues.append(f"pump.disp = {m.displacement:.4f} outside [0, 1]")
        if not issues:
            self._t_last, self._q_last, self._q_last_floats = m.t, q, q_list
        return tuple(issues)

    def _plausible(self, m: Measurement, q: list[float]) -> bool:
        """True when every check passes (no messages built). Real-time path.

        Written as comparisons that NaN fails, so non-finite values fall to the slow path.
        """
        lim = self.limits
        bound = 1.0 + lim.u_tolerance
        p_lo, p_hi = lim.pressure_range
        ok = m.t > self._t_last if self._t_last is not None else math.isfinite(m.t)
        q_last = self._q_last_floats
        step = math.inf
        if ok and self._t_last is not None:
            step = lim.max_joint_rate * max(m.t - self._t_last, self.period)
        for i, (qi, ui) in enumerate(zip(q, m.u_applied.tolist(), strict=True)):
            ok = ok and self._q_low_f[i] <= qi <= self._q_high_f[i] and -bound <= ui <= bound
            ok = ok and (q_last is None or abs(qi - q_last[i]) <= step)
        if ok and m.pressures is not None:
            isnan = math.isnan
            for v in m.pressures.ravel().tolist():  # (a loop: no generator frame per value)
                if not (p_lo <= v <= p_hi or isnan(v)):  # NaN: a joint without sensors
                    ok = False
                    break
        if ok and m.supply_pressure is not None:
            ok = p_lo <= m.supply_pressure <= p_hi
        if ok and m.displacement is not None:
            ok = -lim.u_tolerance <= m.displacement <= 1.0 + lim.u_tolerance
        return bool(ok)
