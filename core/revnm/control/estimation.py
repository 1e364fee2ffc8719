"""Joint rate and acceleration estimates from the sampled angles, and the :class:`Measurement`.

The cab sends angles only (inclinometers, PROTOCOL.md State); the PD's derivative term and the
third-order controller (eq 16-21: x2 = qd, x3 = qdd) need rates and accelerations. They come
from a causal Savitzky-Golay filter: at each sample, a least-squares polynomial of degree
``degree`` through the last ``window`` samples, differentiated at the newest sample.

Why this filter: for signals that are locally polynomial of degree <= ``degree`` it has no lag
and no bias (a ramp or a parabola is differentiated exactly), it needs no tuning beyond the
window, and with a window of 7 samples (0.3 s at 20 Hz) and degree 2 its noise gain is small:
for white angle noise of std s the rate noise is 0.68 s / T and the acceleration noise
0.22 s / T^2 (T the period; checked in the tests). With the default inclinometers
(0.02 deg = 3.5e-4 rad; the arm angle is a difference of two, sqrt(2) more) that is about
0.005 rad/s and 0.03 rad/s^2 for the boom. The price: a bias from the third derivative,
which the quadratic cannot follow; the rate is still within 0.3 % on the paper's
0.1 Hz circle, while the acceleration (the fit's curvature) lags by about half the window,
0.15 s.

Irregular sample times (a lost state) are handled by fitting on the actual times; a gap over
``max_gap`` s, or time going backwards (a new cab epoch), restarts the history. With fewer
samples than ``degree + 1`` the degree drops (1 sample: rate 0).

Real-time path: :meth:`DerivativeEstimator.update` and :meth:`MeasurementFilter.update` run
every tick (the uniform-spacing case uses precomputed weights; a fresh least-squares fit only
after a lost sample).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from revnm._frozen import constructor
from revnm.config import Section
from revnm.protocol.messages import StateMessage

__all__ = [
    "DerivativeEstimator",
    "Measurement",
    "MeasurementFilter",
    "make_measurement",
    "uniform_weights",
]

FloatArray = np.ndarray
_NO_PRESSURE = (math.nan, math.nan)  # a joint the state has no pressures for


@dataclass(frozen=True, slots=True)
class Measurement:
    """What the controller knows at one sample instant (joint order of the machine).

    | field          | shape      | unit                                                    |
    | -------------- | ---------- | ------------------------------------------------------- |
    | t              | scalar     | s, the state's sample instant (cab clock)               |
    | q              | (n,)       | rad, measured joint angles                              |
    | qd             | (n,)       | rad/s, estimated (:class:`DerivativeEstimator`)         |
    | qdd            | (n,)       | rad/s^2, estimated                                      |
    | u_applied      | (n,)       | the valve command the cab applies now, -1..1            |
    | pressures      | (n, 2)     | Pa, [cap, rod] per joint; NaN where not reported; None  |
    |                |            | when the state has no pressures                         |
    | supply_pressure| scalar     | Pa, pump supply pressure, None when not reported        |
    | displacement   | scalar     | pump displacement fraction 0..1, None when not reported |

    The measured history the hybrid RevNM controller needs (its h of Fig. "RevNM": lagged
    x1, x2, x3) is kept by that controller from the measurements it is handed each tick.
    """

    t: float
    q: FloatArray
    qd: FloatArray
    qdd: FloatArray
    u_applied: FloatArray
    pressures: FloatArray | None = None
    supply_pressure: float | None = None
    displacement: float | None = None


make_measurement = constructor(Measurement)
"""``Measurement(t, q, qd, qdd, u_applied, pressures, supply_pressure, displacement)``, every
field given, built through its slots (:func:`revnm._frozen.constructor`: the tick's)."""


def _weights(offsets: FloatArray, degree: int) -> FloatArray:
    """Rows (d/dt, d^2/dt^2) of the least-squares fit at offset 0, shape (2, len(offsets))."""
    v = np.vander(offsets, degree + 1, increasing=True)  # columns 1, x, x^2, ...
    pinv = np.linalg.pinv(v)
    out = np.zeros((2, offsets.size))
    if degree >= 1:
        out[0] = pinv[1]
    if degree >= 2:
        out[1] = 2.0 * pinv[2]
    return out


def uniform_weights(samples: int, period: float, degree: int) -> FloatArray:
    """(2, samples) weights of the fit through ``samples`` uniformly spaced samples (oldest
    first, ``period`` s apart) at the newest one: rows d/dt and d^2/dt^2. The degree drops to
    ``samples - 1`` when there are too few samples for it."""
    return _weights(np.arange(-(samples - 1), 1) * period, min(degree, samples - 1))


class DerivativeEstimator:
    """Causal Savitzky-Golay rate and acceleration estimates (see the module docstring).

    Parameters:
        n_joints: number of joints.
        period: nominal sampling period, s (0.05).
        window: samples in the fit (>= 2; default 7).
        degree: polynomial degree (1 or 2; default 2; below 2 the acceleration is 0).
        max_gap: s; a longer gap between samples restarts the history (default 0.3 s).
    """

    def __init__(
        self,
        n_joints: int,
        *,
        period: float = 0.05,
        window: int = 7,
        degree: int = 2,
        max_gap: float = 0.3,
    ) -> None:
        if window < 2 or degree not in (1, 2) or degree >= window:
            raise ValueError(f"need window >= 2 and degree 1 or 2 below it, got {window}, {degree}")
        self.n_joints = n_joints
        self.period = period
        self.window = window
        self.degree = degree
        self.max_gap = max_gap
        self._t = [0.0] * window  # sample times, newest last (floats: cheap to compare)
        self._q = np.zeros((window, n_joints))
        self._count = 0
        self._uniform_run = 0  # newest samples in a row on the uniform grid (1: just one)
        # weights for k samples on the uniform grid, newest last: offsets -(k-1)T .. 0
        self._uniform = {k: uniform_weights(k, period, degree) for k in range(2, window + 1)}

    @classmethod
    def from_config(cls, sec: Section, n_joints: int, period: float) -> DerivativeEstimator:
        """Keys (optional): ``window`` (samples), ``degree`` (1 or 2), ``max_gap`` (s)."""
        out = cls(
            n_joints,
            period=period,
            window=sec.integer("window", 7, ge=2, le=50),
            degree=sec.integer("degree", 2, ge=1, le=2),
            max_gap=sec.number("max_gap", 0.3, gt=0.0),
        )
        sec.done()
        return out

    def reset(self) -> None:
        self._count = 0
        self._uniform_run = 0

    def update(self, t: float, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Add the sample (t s, q rad); return (qd rad/s, qdd rad/s^2) at t. Real-time path."""
        est = self.estimate(t, q)
        return est[0], est[1]

    def estimate(self, t: float, q: FloatArray | list[float]) -> FloatArray:
        """:meth:`update` as one (2, n) array, rows qd and qdd (a caller that wants floats
        takes both with one ``tolist``). Real-time path."""
        if type(t) is not float:
            t = float(t)
        times = self._t
        count = self._count
        run = 1
        if count:
            step = t - times[-1]
            if not 0.0 < step <= self.max_gap:
                count = 0
            # the grid test of the newest interval only: the older ones were tested on arrival
            elif abs(step - self.period) <= 0.01 * self.period:
                run = self._uniform_run + 1
        self._uniform_run = run
        # shift the history by one (window is small: a copy is cheaper than index juggling)
        del times[0]
        times.append(t)
        history = self._q
        history[:-1] = history[1:]
        history[-1] = q
        window = self.window
        k = count + 1 if count < window else window
        self._count = k
        if k < 2:
            return np.zeros((2, self.n_joints))
        if run >= k:  # the last k samples on the grid
            w = self._uniform[k]
        else:  # a lost sample: fit on the actual times
            w = _weights(np.array(times[-k:]) - t, min(self.degree, k - 1))
        # (a full window is the whole history: the same product without a slice; ndarray.dot
        # is the same BLAS gemm as @ on these 2-D float64 arrays, without matmul's ufunc
        # dispatch: a third of the cost)
        return w.dot(history if k == window else history[-k:])


class MeasurementFilter:
    """Turns accepted states into :class:`Measurement` objects (joint order ``joints``)."""

    def __init__(self, joints: Sequence[str], estimator: DerivativeEstimator) -> None:
        self.joints = tuple(joints)
        self.estimator = estimator

    def reset(self) -> None:
        self.estimator.reset()

    def update(
        self,
        t: float,
        q: FloatArray,
        u_applied: FloatArray,
        pressures: FloatArray | None = None,
        supply_pressure: float | None = None,
        displacement: float | None = None,
    ) -> Measurement:
        """One sample from arrays (rad, -1..1, Pa, fraction). Real-time path."""
        return self._measure(
            float(t),
            np.array(q, dtype=float),
            np.array(u_applied, dtype=float),
            pressures,
            supply_pressure,
            displacement,
        )

    def _measure(
        self,
        t: float,
        q: FloatArray,
        u_applied: FloatArray,
        pressures: FloatArray | None,
        supply_pressure: float | None,
        displacement: float | None,
    ) -> Measurement:
        """:meth:`update` on arrays of its own (nothing else refers to them). Real-time path."""
        qd, qdd = self.estimator.update(t, q)
        return make_measurement(t, q, qd, qdd, u_applied, pressures, supply_pressure, displacement)

    def update_from_state(self, state: StateMessage) -> Measurement:
        """One sample from an accepted state message. Real-time path."""
        joints = self.joints
        n = len(joints)
        sq, su, p = state.q, state.u, state.p
        # angles, commands and pressures (cap, rod per joint) as views of one array built from
        # one flat list of floats: one build instead of two, no nested sequences to read
        values = [sq[j] for j in joints]
        values += [su[j] for j in joints]
        if p is not None:
            for j in joints:
                values += p.get(j, _NO_PRESSURE)
        flat = np.array(values, dtype=float)
        q, u = flat[:n], flat[n : 2 * n]
        pressures = None if p is None else flat[2 * n :].reshape(n, 2)
        supply = displacement = None
        if state.pump is not None:
            supply, displacement = float(state.pump.p), float(state.pump.disp)
        return self._measure(float(state.t), q, u, pressures, supply, displacement)
