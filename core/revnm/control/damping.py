"""Damping of the hydraulic response, beyond the paper: pressure feedback and a model observer.

The path error left by the paper's controllers is a broadband 0.2-3 Hz hydraulic response
(the oil column's spring with the links' inertia, issue 14) that neither the feedforward of
eq 16-21 nor the PD damps: the PD acts on the angle error, which the oscillation reaches only
after it has built up, and its derivative term on a filtered rate. Two options act earlier.
Both are off by default, add a named component to the command (telemetry), and go through
the same limiter, start logic, monitor and PD fallback as every other part of ``u``.

**Dynamic pressure feedback** (:class:`PressureFeedback`, every controller kind). Per joint
the load pressure p_L = p_cap - (A_rod / A_cap) p_rod (Pa: the cylinder's net force over its
cap area, areas from the machine description's cylinder geometry) is high-passed and fed back
on the spool command:

    u_pf = -gain * HP(p_L) / P_REF,   HP(s) = tau s / (tau s + 1),  tau = 1 / (2 pi cutoff)

Why it damps (Merritt, Hydraulic Control Systems, ch. 5 and 7): the valve's flow is
Q = K_q u - K_c p_L; feeding p_L back adds K_q * gain / P_REF to the flow-pressure
coefficient K_c, and the damping ratio of the valve-cylinder-mass resonance grows in
proportion to that coefficient. The high pass (corner ``cutoff``, Hz) keeps the static load
out of the feedback: plain pressure feedback would trade the cylinder's static stiffness
against load (the angle error under a constant load grows by gain * p_L), the high-passed
one only opposes pressure *changes*, which carry the oscillation. Pressures come from the
chamber transducers the cab already reports; a joint without both pressures in a state gets
no feedback and restarts its filter. Valve side (after the dead-zone inverse): a closed valve
(inside the dead zone) passes no flow, so a feedback smaller than the dead zone does nothing
there instead of being amplified by the compensation's step.

**Model disturbance observer** (:class:`ResidualObserver`, the hybrid controller only: it
needs the RevNM forward model). The paper uses the forward model "only for observation";
here the observation is fed back. The one-period residual r = q[k] - q_predicted[k] (rad,
the forward model's prediction of q made a period before, eq 14 row 1) divided by the period
is the rate the model did not predict: the unmodelled load's effect and the oscillation the
model does not carry. Low-passed over ``disturbance_cutoff`` (Hz) it is the disturbance
estimate d (rad/s), and the correction in joint space is

    w_obs = -disturbance_gain * d     (u s/rad, on the PD's side: through the dead-zone inverse)

A tick without a residual (no prediction: model fault, start, lost state) holds d and decays
it over the filter's time constant.

**Integral action** (:class:`ErrorIntegrator`, every kind). The slow part of the path error
(below 0.2 Hz: the feedforward's mismatch with a load that changes over the path, a valve
that runs slow in one direction) is what a PD leaves as a standing error. The classical
remedy, an integral of the joint error, in joint space beside the PD (through the dead-zone
inverse like it):

    w_i = ki * integral(q_ref - q) dt,   |w_i| <= integral_limit

with anti-windup: the integral is frozen while the start logic holds integrators (the
machine has not started to move: its error is the swashplate's delay, not a disturbance)
and across a gap of lost states, and clamped so its share of the command stays within
``integral_limit``.

Real-time path: :meth:`PressureFeedback.update` and :meth:`ResidualObserver.update` (a few
numpy operations on (n,) arrays, no allocation beyond their results).
"""

from __future__ import annotations

import math

import numpy as np

from revnm.config import Section
from revnm.control._config import checked_gains, per_joint_values
from revnm.machine import MachineDescription

__all__ = [
    "DAMPING_KEYS",
    "P_REF",
    "ErrorIntegrator",
    "PressureFeedback",
    "ResidualObserver",
    "error_integrator_from_config",
    "high_pass_coefficient",
    "pressure_feedback_from_config",
    "residual_observer_from_config",
]

FloatArray = np.ndarray

P_REF = 1.0e7
"""Pa (100 bar): the pressure unit of ``pressure_gain`` (command per 100 bar of high-passed
load pressure)."""

MAX_GAP_PERIODS = 3.0
"""A tick more than this many nominal periods after the previous one restarts the filters
(a lost stretch of states: the pressure step across it is not a change to damp)."""

DAMPING_KEYS = {
    "pressure_gain": "command per 100 bar of high-passed load pressure (0: off), per joint",
    "pressure_cutoff": "Hz, the high pass's corner (0: plain pressure feedback), per joint",
    "disturbance_gain": "u s/rad on the model's unpredicted rate (hybrid only; 0: off), per joint",
    "disturbance_cutoff": "Hz, the disturbance estimate's low-pass corner (hybrid only)",
    "ki": "u per rad s of integrated joint error (0: off), per joint",
    "integral_limit": "command units, the bound of the integral's share of u, per joint",
}
"""The controller section's damping keys (module docstring)."""


def _period(period: float) -> float:
    if not period > 0.0:
        raise ValueError(f"period must be > 0 s, got {period}")
    return period


def high_pass_coefficient(dt: float, cutoff: FloatArray) -> FloatArray:
    """a of the discrete first-order high pass y[k] = a (y[k-1] + x[k] - x[k-1]) of
    tau s / (tau s + 1): a = exp(-dt / tau), tau = 1 / (2 pi cutoff), exact for an input that
    steps at the samples (backward Euler, tau / (tau + dt), decays 16 % slow over 2 tau at
    0.5 Hz and 20 Hz). A cutoff of 0 gives a = 1 (the caller passes x through: plain
    feedback). ``dt`` in s, ``cutoff`` in Hz."""
    return np.exp(-2.0 * math.pi * cutoff * dt)


class PressureFeedback:
    """Dynamic (high-passed) load-pressure feedback per joint, valve side (module docstring).

    gain: (n,) command per :data:`P_REF` Pa; cutoff: (n,) Hz (0: no high pass);
    area_ratio: (n,) A_rod / A_cap; period: s, the nominal sampling period (gap detection).
    """

    def __init__(
        self, gain: FloatArray, cutoff: FloatArray, area_ratio: FloatArray, *, period: float
    ) -> None:
        self.gain = checked_gains("pressure_gain", gain)
        self.cutoff = checked_gains("pressure_cutoff", cutoff)
        self.area_ratio = checked_gains("area_ratio", area_ratio)
        self.period = _period(period)
        self._plain = self.cutoff <= 0.0
        # update's per-joint constants as Python floats (the same arithmetic as on arrays)
        self._plain_flags = np.broadcast_to(self._plain, self.gain.shape).tolist()
        self._ratio = np.broadcast_to(self.area_ratio, self.gain.shape).tolist()
        self._negative_gain = (-self.gain).tolist()
        self._coefficients: dict[float, list[float]] = {}  # dt -> high_pass_coefficient
        self.reset()

    @property
    def active(self) -> bool:
        return bool(np.any(self.gain > 0.0))

    def reset(self) -> None:
        """Forget the filters (before a run, after a lost stretch)."""
        n = self.gain.size
        self._last_p = [math.nan] * n  # previous load pressure, Pa
        self._y = [0.0] * n  # high-passed load pressure, Pa

    def load_pressure(self, pressures: FloatArray | None) -> FloatArray:
        """p_L = p_cap - (A_rod / A_cap) p_rod per joint (Pa; NaN without both pressures)."""
        n = self.gain.size
        if pressures is None:
            return np.full(n, np.nan)
        return pressures[:, 0] - self.area_ratio * pressures[:, 1]

    def update(self, pressures: FloatArray | None, dt: float) -> FloatArray:
        """The feedback command (n,) for this tick's [cap, rod] pressures (Pa, (n, 2) or None)
        ``dt`` s after the previous tick. Real-time path."""
        n = self.gain.size
        if pressures is None:
            p = [math.nan] * n
        else:  # load_pressure per joint
            sides = np.asarray(pressures, dtype=float).tolist()
            p = [cap - r * rod for (cap, rod), r in zip(sides, self._ratio, strict=True)]
        if not (0.0 < dt <= MAX_GAP_PERIODS * self.period):
            self._last_p = [math.nan] * n
        a = self._coefficient(dt if dt > 0.0 else self.period)
        y = []
        isfinite = math.isfinite
        for ai, pi, previous, last, plain in zip(
            a, p, self._y, self._last_p, self._plain_flags, strict=True
        ):
            if not isfinite(pi):  # no pressure for the joint: no feedback
                y.append(0.0)
            elif plain:
                y.append(pi)
            elif not isfinite(last):  # the first sample of a joint: no change yet
                y.append(0.0)
            else:
                y.append(ai * (previous + pi - last))
        self._y = y
        self._last_p = p
        return np.array([g * yi / P_REF for g, yi in zip(self._negative_gain, y, strict=True)])

    def _coefficient(self, dt: float) -> list[float]:
        """:func:`high_pass_coefficient` per joint for ``dt`` (kept for the few dt values a
        stream has: the tick's dt repeats, numpy's exp costs microseconds)."""
        a = self._coefficients.get(dt)
        if a is None:
            if len(self._coefficients) >= 64:
                self._coefficients.clear()
            a = high_pass_coefficient(dt, self.cutoff)
            a = self._coefficients[dt] = np.broadcast_to(a, self.gain.shape).tolist()
        return a


class ResidualObserver:
    """Disturbance estimate from the forward model's one-period residual (module docstring).

    gain: (n,) u s/rad; cutoff: (n,) Hz (> 0); period: s, the model's period (the residual
    over it is a rate)."""

    def __init__(self, gain: FloatArray, cutoff: FloatArray, *, period: float) -> None:
        self.gain = checked_gains("disturbance_gain", gain)
        self.cutoff = checked_gains("disturbance_cutoff", cutoff, positive=True)
        self.period = _period(period)
        self._tau = 1.0 / (2.0 * math.pi * self.cutoff)
        self.reset()

    @property
    def active(self) -> bool:
        return bool(np.any(self.gain > 0.0))

    def reset(self) -> None:
        self.estimate = np.zeros(self.gain.size)  #: d, rad/s

    def update(self, residual: FloatArray, dt: float) -> FloatArray:
        """The joint-space correction (n,) (u, + raises q) from this tick's residual (rad; NaN
        where there is none: the estimate decays towards 0). Real-time path."""
        step = dt if dt > 0.0 else self.period
        alpha = step / (self._tau + step)
        seen = np.isfinite(residual)
        target = np.where(seen, residual / self.period, 0.0)
        self.estimate = self.estimate + alpha * (target - self.estimate)
        return -self.gain * self.estimate


class ErrorIntegrator:
    """The integral of the joint error with anti-windup (module docstring).

    ki: (n,) u per rad s; limit: (n,) command units; period: s, the nominal sampling period
    (a longer gap than :data:`MAX_GAP_PERIODS` periods is not integrated)."""

    def __init__(self, ki: FloatArray, limit: FloatArray, *, period: float) -> None:
        self.ki = checked_gains("ki", ki)
        self.limit = checked_gains("integral_limit", limit, positive=True)
        self.period = _period(period)
        self.reset()

    @property
    def active(self) -> bool:
        return bool(np.any(self.ki > 0.0))

    def reset(self) -> None:
        self.output = np.zeros(self.ki.size)  #: w_i, u (joint space)

    def update(self, error: FloatArray, dt: float, *, hold: bool = False) -> FloatArray:
        """w_i (n,) (u, joint space, + raises q) after integrating ``error`` (rad, q_ref - q)
        over ``dt`` s, unless ``hold`` or a gap. Real-time path."""
        if not hold and 0.0 < dt <= MAX_GAP_PERIODS * self.period:
            step = np.where(np.isfinite(error), self.ki * error * dt, 0.0)
            self.output = np.clip(self.output + step, -self.limit, self.limit)
        return self.output


def error_integrator_from_config(
    sec: Section, machine: MachineDescription, *, period: float
) -> ErrorIntegrator | None:
    """The controller section's ``ki`` / ``integral_limit`` (defaults 0 and 0.2), or None
    when ki is 0 for every joint."""
    joints = machine.joint_names
    n = len(joints)
    ki = per_joint_values(sec, "ki", joints, np.zeros(n), ge=0.0, le=1000.0)
    limit = per_joint_values(sec, "integral_limit", joints, np.full(n, 0.2), gt=0.0, le=1.0)
    if not np.any(ki > 0.0):
        return None
    return ErrorIntegrator(ki, limit, period=period)


def _area_ratio(machine: MachineDescription) -> FloatArray:
    return np.array([j.cylinder.rod_area / j.cylinder.cap_area for j in machine.joints], float)


def pressure_feedback_from_config(
    sec: Section, machine: MachineDescription, *, period: float
) -> PressureFeedback | None:
    """The controller section's ``pressure_gain`` / ``pressure_cutoff`` (defaults 0 and
    0.5 Hz), or None when the gain is 0 for every joint."""
    joints = machine.joint_names
    n = len(joints)
    gain = per_joint_values(sec, "pressure_gain", joints, np.zeros(n), ge=0.0, le=10.0)
    cutoff = per_joint_values(sec, "pressure_cutoff", joints, np.full(n, 0.5), ge=0.0, le=10.0)
    if not np.any(gain > 0.0):
        return None
    return PressureFeedback(gain, cutoff, _area_ratio(machine), period=period)


def residual_observer_from_config(
    sec: Section, machine: MachineDescription, *, period: float
) -> ResidualObserver | None:
    """The controller section's ``disturbance_gain`` / ``disturbance_cutoff`` (defaults 0 and
    1 Hz), or None when the gain is 0 for every joint."""
    joints = machine.joint_names
    n = len(joints)
    gain = per_joint_values(sec, "disturbance_gain", joints, np.zeros(n), ge=0.0, le=10.0)
    cutoff = per_joint_values(sec, "disturbance_cutoff", joints, np.ones(n), gt=0.0, le=10.0)
    if not np.any(gain > 0.0):
        return None
    return ResidualObserver(gain, cutoff, period=period)
