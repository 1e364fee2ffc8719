"""The hybrid controller: RevNM model inversion by backstepping (eq 16-21) plus PD, limited.

Per joint, with the model's x1 = q, x2 = qd, x3 = qdd (the causal estimates it was trained
on, :mod:`revnm.control.features`) and the reference's q, qd, qdd, qddd (x1_ref ... x3_ref'):

    z1   = x1 - x1_ref                                              (eq 16)
    z1'  = T1 + x2 - x2_ref                                         (eq 16)
    z1'' = T2 + x3 + T1' - x3_ref                                   (from eq 18)
    v    = x3_ref' - T2' - T1'' - R1 z1 - R2 z1' - R3 z1''          (eq 21, a jerk, rad/s^3)
    u_inv = exp(-S) (v - T3)                                        (eq 21 = eq 15 row 3)
    R1 = k1 k2 k3 + k1 + k3,  R2 = k1 k2 + k1 k3 + k2 k3 + 2,  R3 = k1 + k2 + k3

and the command u = u_inv + PD (the hybrid framework, Fig. "hybridcontroller"), optionally
through the dead-zone inverse of :class:`~revnm.control.controllers.DeadZoneCompensatedPD`
(``scale``; 0 by default).

Where the law is evaluated (``h_source``):
  * ``reference`` (default): x1, x2, x3 and h are those of the *reference* (its angles, with
    x2, x3 from the same causal estimator, so h is built as in training), pressures and pump
    as measured. Then z1 = 0 and eq 21 is the model's inverse of the desired motion, a
    feedforward, and the PD closes the loop on the measured error: the paper's division of
    labour ("PD ... for rapid convergence when the tracking error is large ... model inversion
    ... more precise compensation for the nonlinear dynamics").
  * ``state``: eq 21 on the measured state, the z terms feeding back through the model.
Why the default: at 20 Hz the command acts on x3 only after the spool lag (30 ms), the
cab's 5 ms and the pump, while the one-period inverse asks for the whole jerk correction in
the next period (a deadbeat law). On the measured state that loop chattered between the
valve limits on the emulated 39 t machine (simulation circle, in-process: 19-29 cm
trajectory / 12-16 cm path RMSE for k = 0.6-1.5, against 9.1 / 2.7 cm for PD with dead-zone
compensation); on the reference, with the same model, 3.2 / 1.6 cm. ``smoothing_time`` (a
first-order low-pass) and ``inversion_share`` soften the state form but did not make it beat
the baseline.

Physical T1, T2 from a discrete-form model (one-period differences, ``revnm.training.form``):
the model predicts the changes over the next period, dx1 = x1[k+1] - x1[k] and
dx2 = x2[k+1] - x2[k], independent of u (eq 14, rows 1 and 2). Divided by the period they
are the mean rate and acceleration over that period, so x2 + T1 := dx1 / T and
x3 + T2 := dx2 / T: T1 and T2 are the model's corrections to the causal estimates (which lag:
the acceleration by about 0.15 s), and T3, exp(S) map the command to the change of x3 over the
period: dx3 / T = T3 + exp(S) u in physical units, so the inverse asks for dx3 = v T. A
continuous-form model gives the derivatives directly.

Derivatives of T (T1', T1'', T2'): by the same causal Savitzky-Golay differentiator that
estimates x2 and x3 from q, applied to the per-tick sequences of T1 and T2 (window
``t_window``). Why not the model's Jacobian: dT/dt = dT/dh dh/dt needs the rates of every
column of h, among them x3' (never measured) and the pressures' rates, which would again be
differences of measured samples, only more of them; differencing T itself costs nothing and
is filtered like the rest of the loop. ``derivative_weight`` (0..1) scales the three terms
(0 drops them: the law without them is still eq 21 for a model whose T1, T2 vary slowly).

Limiting (paper: "limiting is necessary for the input and output data"):
  * inputs: every column of h is clipped to the training range widened by ``input_margin``
    (normalised units); a column beyond ``reject_margin`` outside it, a missing (NaN) column
    or a non-finite model output makes the tick a *model fault*;
  * output: |u_inv| beyond ``reject_command`` is a model fault; otherwise u_inv is clipped to
    +-``command_limit``.
On a model fault the inversion term is 0 in that same tick: PD alone answers, with the
integrators (joint integral, contour integral) held at their values while the fault lasts: the
error they would integrate then is the missing feedforward's, not a bias, and a windup against
it overshoots when the model returns (the reliability campaign's model item on the contour
hybrid, boom kp 30: path 1.81 cm integrating through the faults, 1.03 held, PD alone 1.14;
docs/PRECISION.md). The first tick
of each run of faults reports it in ``ControlOutput.fault`` (the loop tells the supervisor,
which logs "PD takes over") and ``notes``; every faulted tick counts in the ``model_fault``
observation (telemetry). Before the feature history is full (the first ``window`` ticks after
a start or a lost state) the inversion term is 0 too, without a fault.

Observer (paper: "this work only employs the prediction model for observation"): each tick
the forward model predicts the next angle, q[k] + dx1 (discrete form); the next tick compares
it with the measured angle. The residual (rad) goes to telemetry (``model_residual``); its
exponential mean of |residual| over ``observer_time`` s above ``observer_bound`` rad raises a
note (a warning in the daemon's log: a hydraulic fault, or a model that no longer fits), once
per excursion (it clears below half the bound).

Real-time path: :meth:`HybridController.update`. Not real-time: construction and
:meth:`HybridController.set_model`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from revnm._frozen import constructor
from revnm.control._floats import floats as _floats
from revnm.control.contour import ContourFeedback
from revnm.control.controllers import (
    ControlOutput,
    DeadZoneCompensatedPD,
    DeadZoneParams,
    PDGains,
)
from revnm.control.damping import ErrorIntegrator, PressureFeedback, ResidualObserver
from revnm.control.estimation import DerivativeEstimator, Measurement, make_measurement
from revnm.control.features import FeatureError, FeatureHistory, FeatureLayout
from revnm.control.schedule import MomentArmSchedule
from revnm.control.supply import SupplyAssist
from revnm.control.trajectory import Reference
from revnm.model_format import min_max_scale

__all__ = [
    "BacksteppingGains",
    "HybridController",
    "HybridLimits",
    "JointScales",
    "ModelMismatchError",
    "RevnmTerms",
    "backstepping_coefficients",
]

FloatArray = np.ndarray
_control_output = constructor(ControlOutput)  # (every tick's, built through its slots)


class RevnmTerms(Protocol):
    """What the controller needs of a deployed RevNM model (the daemon's ONNX model).

    ``joints``: graph order; ``meta``: the model's metadata (``inputs``, ``normalisation``,
    ``training``: form, period, preprocessing). :meth:`terms_all`: for h per joint (physical
    units, in joint order) the normalised T (J, 3) and S (J,). Real-time path.
    """

    joints: tuple[str, ...]
    meta: Mapping[str, Any]

    def terms_all(self, h: Sequence[FloatArray]) -> tuple[FloatArray, FloatArray]: ...


class ModelMismatchError(ValueError):
    """A model whose metadata the controller cannot use (reason in the message)."""


def _lo_span(norm: Mapping[str, Any], name: str) -> tuple[FloatArray, FloatArray]:
    """(lo, span) of a normalised quantity as the training set's normaliser uses them."""
    try:
        return min_max_scale(norm[name]["min"], norm[name]["max"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelMismatchError(f"normalisation of {name!r} missing or malformed: {exc}") from None


@dataclass(frozen=True)
class JointScales:
    """Min-max normalisation of one joint's model quantities (physical = lo + span * n)."""

    h_lo: FloatArray
    h_span: FloatArray
    x_lo: FloatArray  #: (3,) x1, x2, x3
    x_span: FloatArray
    dx_lo: FloatArray  #: (3,)
    dx_span: FloatArray
    u_lo: float
    u_span: float

    @classmethod
    def from_meta(cls, meta: Mapping[str, Any], joint: str) -> JointScales:
        norm = meta.get("normalisation", {})
        h = _lo_span(norm, f"{joint}.h")
        x = _lo_span(norm, f"{joint}.x")
        dx = _lo_span(norm, f"{joint}.dx")
        u = _lo_span(norm, f"{joint}.u")
        if x[0].size != 3 or dx[0].size != 3 or u[0].size != 1:
            raise ModelMismatchError(f"normalisation of joint {joint!r} has the wrong widths")
        return cls(h[0], h[1], x[0], x[1], dx[0], dx[1], float(u[0][0]), float(u[1][0]))

    def __post_init__(self) -> None:
        # the scalars of changes() and command() as Python floats: the same IEEE arithmetic
        # as on numpy scalars, without their overhead (real-time path)
        object.__setattr__(self, "_x", tuple(map(float, (*self.x_lo, *self.x_span))))
        object.__setattr__(self, "_dx", tuple(map(float, (*self.dx_lo, *self.dx_span))))

    def changes(self, t: FloatArray, x2: float, x3: float) -> tuple[float, float]:
        """Eq 14 rows 1-2 in physical units: the predicted dx1, dx2 (normalised T)."""
        x_lo1, x_lo2, x_span1, x_span2 = self._x[1], self._x[2], self._x[4], self._x[5]
        dx = self._dx
        n2 = (x2 - x_lo1) / x_span1
        n3 = (x3 - x_lo2) / x_span2
        t0, t1 = float(t[0]), float(t[1])
        return dx[0] + dx[3] * (t0 + n2), dx[1] + dx[4] * (t1 + n3)

    def change_constants(self) -> tuple[float, ...]:
        """:meth:`changes`' constants (x_lo[1:3], x_span[1:3], dx_lo[0:2], dx_span[0:2]),
        for a caller that inlines it (the hybrid's tick)."""
        x, dx = self._x, self._dx  # type: ignore[attr-defined]
        return (x[1], x[2], x[4], x[5], dx[0], dx[1], dx[3], dx[4])

    def command_constants(self) -> tuple[float, float, float, float]:
        """:meth:`command`'s constants (dx_lo[2], dx_span[2], u_lo, u_span), for a caller
        that inlines it (the hybrid's tick)."""
        dx = self._dx  # type: ignore[attr-defined]
        return (dx[2], dx[5], self.u_lo, self.u_span)

    def command(self, t3: float, s: float, dx3: float) -> float:
        """Eq 15 row 3 in physical units: the u whose predicted dx3 is ``dx3``."""
        n = (dx3 - self._dx[2]) / self._dx[5]
        return self.u_lo + self.u_span * math.exp(-s) * (n - t3)


@dataclass(frozen=True)
class BacksteppingGains:
    """k1, k2, k3 per joint (1/s; eq 17, 19, 21: each > 0 for stability, the issue's range
    > 0.5)."""

    k1: FloatArray
    k2: FloatArray
    k3: FloatArray

    def __post_init__(self) -> None:
        for name in ("k1", "k2", "k3"):
            value = np.asarray(getattr(self, name), dtype=float)
            if np.any(~np.isfinite(value)) or np.any(value <= 0.5):
                raise ValueError(f"backstepping gain {name} must be finite and > 0.5, got {value}")
            object.__setattr__(self, name, value)


def backstepping_coefficients(g: BacksteppingGains) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(R1 1/s^3, R2 1/s^2, R3 1/s) of eq 21."""
    k1, k2, k3 = g.k1, g.k2, g.k3
    return (
        k1 * k2 * k3 + k1 + k3,
        k1 * k2 + k1 * k3 + k2 * k3 + 2.0,
        k1 + k2 + k3,
    )


@dataclass(frozen=True)
class HybridLimits:
    """Limiting of the model's inputs and output; observer settings (module docstring).

    input_margin, reject_margin: normalised units beyond [0, 1]; command_limit,
    reject_command: valve command units; derivative_weight: 0..1; t_window: samples;
    observer_bound: rad; observer_time: s; h_source: ``reference`` (eq 21 evaluated on the
    reference: feedforward, the default) or ``state`` (on the measured state);
    inversion_share: 0..1, the share of u_inv in the command; smoothing_time: s, a first-order
    low-pass on u_inv (0: none); preview: s, how far ahead of the clock the reference form
    evaluates the reference (a Taylor step on q, qd, qdd, qddd): the command acts only after
    the spool lag and the low-pass (0: none; the state form ignores it).
    """

    input_margin: float = 0.05
    reject_margin: float = 0.5
    command_limit: float = 1.0
    reject_command: float = 5.0
    derivative_weight: float = 1.0
    t_window: int = 7
    observer_bound: float = 0.01
    observer_time: float = 1.0
    h_source: str = "reference"
    inversion_share: float = 1.0
    smoothing_time: float = 0.0
    preview: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.input_margin <= self.reject_margin:
            raise ValueError("need 0 <= input_margin <= reject_margin")
        if not 0.0 < self.command_limit <= self.reject_command:
            raise ValueError("need 0 < command_limit <= reject_command")
        if not 0.0 <= self.derivative_weight <= 1.0:
            raise ValueError("derivative_weight must be in [0, 1]")
        if self.t_window < 3 or self.observer_bound <= 0.0 or self.observer_time <= 0.0:
            raise ValueError("need t_window >= 3, observer_bound > 0, observer_time > 0")
        if self.h_source not in ("state", "reference"):
            raise ValueError("h_source must be 'state' or 'reference'")
        if not 0.0 <= self.inversion_share <= 1.0 or self.smoothing_time < 0.0:
            raise ValueError("need 0 <= inversion_share <= 1 and smoothing_time >= 0")
        if not 0.0 <= self.preview <= 0.5:
            raise ValueError("need 0 <= preview <= 0.5 s")


class HybridController(DeadZoneCompensatedPD):
    """Model inversion (eq 16-21) + PD (+ optional dead-zone inverse); see the module docstring.

    Components (they add up to u): ``proportional``, ``derivative``, ``feedforward``,
    ``inversion``, ``compensation``. Observations (telemetry, per joint): ``model_residual``
    (rad), ``model_fault`` (1 on a faulted tick).
    """

    component_names = (*DeadZoneCompensatedPD.component_names[:3], "inversion", "compensation")
    observation_names = ("model_residual", "model_fault")
    stage_timer: Callable[[str], None] | None = None
    """Called with ``features`` / ``model`` / ``controller`` at the end of those stages
    (:meth:`revnm.control.ControlLoop.set_stage_timer`); None: off."""

    def __init__(
        self,
        gains: PDGains,
        direction: FloatArray,
        params: DeadZoneParams,
        backstepping: BacksteppingGains,
        model: RevnmTerms,
        *,
        joints: Sequence[str],
        scale: float | FloatArray = 0.0,
        switch: float | FloatArray = 0.0,
        switch_speed: float = 0.005,
        limits: HybridLimits | None = None,
        damping: PressureFeedback | None = None,
        observer: ResidualObserver | None = None,
        integrator: ErrorIntegrator | None = None,
        contour: ContourFeedback | None = None,
        supply: SupplyAssist | None = None,
        schedule: MomentArmSchedule | None = None,
    ) -> None:
        self.observer = observer if observer is not None and observer.active else None
        super().__init__(
            gains,
            direction,
            params,
            scale=scale,
            switch=switch,
            switch_speed=switch_speed,
            damping=damping,
            integrator=integrator,
            contour=contour,
            supply=supply,
            schedule=schedule,
        )
        self.backstepping = backstepping
        self.r1, self.r2, self.r3 = backstepping_coefficients(backstepping)
        self._r = list(zip(self.r1.tolist(), self.r2.tolist(), self.r3.tolist(), strict=True))
        n = len(joints)
        # the model_fault observation's two values, shared by the ticks (read-only: a tick's
        # result is never changed afterwards)
        self._no_fault, self._all_fault = np.zeros(n), np.ones(n)
        self._no_fault.flags.writeable = self._all_fault.flags.writeable = False
        self.limits = limits or HybridLimits()
        self.joints = tuple(joints)
        self.fault_ticks = 0
        self.set_model(model)

    # --- model (not real-time) -------------------------------------------------------------

    def set_model(self, model: RevnmTerms) -> None:
        """Use ``model`` from the next tick on (after a deploy); raises :class:`ModelMismatchError`
        and keeps the previous model when its metadata do not fit. Not real-time."""
        meta = model.meta
        if tuple(model.joints) != self.joints:
            raise ModelMismatchError(f"model joints {model.joints} != machine joints {self.joints}")
        training = meta.get("training", {})
        form = training.get("form")
        if form not in ("discrete", "continuous"):
            raise ModelMismatchError(f"model training form {form!r} is not discrete or continuous")
        period = float(training.get("period", math.nan))
        if not period > 0.0:
            raise ModelMismatchError(f"model training period {period!r} s is not positive")
        pre = training.get("preprocessing", {})
        try:
            layouts = [FeatureLayout.parse(meta["inputs"][j], self.joints) for j in self.joints]
        except (KeyError, TypeError) as exc:
            raise ModelMismatchError(f"model inputs missing: {exc}") from None
        except FeatureError as exc:
            raise ModelMismatchError(str(exc)) from None
        scales = [JointScales.from_meta(meta, j) for j in self.joints]
        for j, lay, sc in zip(self.joints, layouts, scales, strict=True):
            if sc.h_lo.size != len(lay.names):
                raise ModelMismatchError(f"normalisation of {j}.h has {sc.h_lo.size} columns")
        window, degree = int(pre.get("estimator_window", 7)), int(pre.get("estimator_degree", 2))
        # the two histories' rings side by side in one buffer: one gather reads both h
        rings = np.empty((2, *FeatureHistory.ring_shape(layouts)))
        history = FeatureHistory(
            layouts, period=period, window=window, degree=degree, rows=rings[0]
        )
        ref_history = FeatureHistory(
            layouts, period=period, window=window, degree=degree, rows=rings[1]
        )
        # all checks passed: swap
        self.model = model
        self.form = form
        self.model_period = period
        self.layouts = layouts
        self.scales = scales
        # JointScales.changes' constants per joint, as _state reads them
        self._changes = [sc.change_constants() for sc in scales]
        self._commands = [sc.command_constants() for sc in scales]
        self.history = history
        self.ref_history = ref_history
        lim = self.limits
        self._h_lo = [sc.h_lo - lim.input_margin * sc.h_span for sc in scales]
        self._h_hi = [sc.h_lo + (1.0 + lim.input_margin) * sc.h_span for sc in scales]
        self._h_rej_lo = [sc.h_lo - lim.reject_margin * sc.h_span for sc in scales]
        self._h_rej_hi = [sc.h_lo + (1.0 + lim.reject_margin) * sc.h_span for sc in scales]
        # the same bounds for every joint's h at once (FeatureHistory.gather_all's order)
        self._all_lo, self._all_hi = np.concatenate(self._h_lo), np.concatenate(self._h_hi)
        self._all_rej_lo = np.concatenate(self._h_rej_lo)
        self._all_rej_hi = np.concatenate(self._h_rej_hi)
        # the measured and the reference history's h in one gather, joint by joint (each
        # joint's measured h, then its reference h: the model's batch-2 input order,
        # RevnmModel.terms_pair_flat), with the bounds in the same order
        self._rings = rings.reshape(-1)
        ring = rings[0].size
        self._pair_index = np.concatenate(
            [np.concatenate((g, g + ring)) for g in history.gather_index]
        )
        self._pair_lo, self._pair_hi = (
            np.concatenate([np.tile(b, 2) for b in bounds]) for bounds in (self._h_lo, self._h_hi)
        )
        self._pair_rej_lo, self._pair_rej_hi = (
            np.concatenate([np.tile(b, 2) for b in bounds])
            for bounds in (self._h_rej_lo, self._h_rej_hi)
        )
        ends = np.cumsum([2 * len(lay.names) for lay in layouts]).tolist()
        self._pair_splits = [
            (a, a + len(lay.names), b)
            for a, b, lay in zip([0, *ends[:-1]], ends, layouts, strict=True)
        ]
        n = len(self.joints)
        self._t_estimator = DerivativeEstimator(2 * n, period=period, window=lim.t_window)
        self.reset()

    # --- control ---------------------------------------------------------------------------

    def _option_names(self, names: tuple[str, ...]) -> tuple[str, ...]:
        """:meth:`PDController._option_names`, with the disturbance observer's component
        ``disturbance`` after ``inversion``."""
        if self.observer is not None:
            at = names.index("inversion") + 1
            names = (*names[:at], "disturbance", *names[at:])
        return super()._option_names(names)

    def reset(self) -> None:
        super().reset()
        if self.observer is not None:
            self.observer.reset()
        self.history.reset()
        self.ref_history.reset()
        n = len(self.joints)
        # the tick's own state as Python floats (update: floats on the real-time path)
        self._u_inv = [0.0] * n
        self._t_estimator.reset()
        self._predicted_q = [math.nan] * n
        self._residual_mean = [0.0] * n
        self._warned = [False] * n
        self._in_fault = False

    def update(
        self,
        reference: Reference,
        measurement: Measurement,
        dt: float,
        *,
        hold_integrators: bool = False,
    ) -> ControlOutput:
        """Real-time path. The arithmetic runs per joint on Python floats: on (n,) arrays
        each numpy operation costs about 1 us, a float one 30 ns. Each float expression is
        the array expression it replaces, the same IEEE operations in the same order, so the
        commands are the same bits; arrays are built only for what the tick hands on
        (components, observations, u), numpy kept where it computes differently (tanh, the
        estimators' BLAS products)."""
        m = measurement
        parts, v = self._pd_parts(reference, m)
        notes: list[str] = []
        q = _floats(m.q)  # (once: for the observer and the inversion)
        residual = self._observe(m, q, dt, notes)
        inversion, fault = self._inversion(reference, m, q)
        fault_flag = self._no_fault
        reported = None
        if fault is not None:
            self.fault_ticks += 1
            fault_flag = self._all_fault
            inversion = [0.0] * len(self.joints)
            if not self._in_fault:
                reported = fault
                notes.append(f"model fault, PD alone: {fault}")
            self._in_fault = True
        else:
            self._in_fault = False
        parts["inversion"] = None  # (its place among the components; the array below)
        v = [a + b for a, b in zip(v, inversion, strict=True)]
        hold = hold_integrators or fault is not None  # no windup against a missing feedforward
        v = self._integrated(v, parts, reference, m, dt, hold)
        residual_array = None
        if self.observer is not None:  # the model's unpredicted rate, fed back (damping.py)
            residual_array = np.array(residual)
            parts["disturbance"] = w = self.direction * self.observer.update(residual_array, dt)
            v = [a + b for a, b in zip(v, w.tolist(), strict=True)]
        u = self._damped(self._output(v, parts, reference), parts, reference, m, dt)
        # the arrays the tick hands on as the rows (views) of one: one build instead of three
        rows = np.array((inversion, residual, u))
        parts["inversion"] = rows[0]
        observations = {
            "model_residual": rows[1] if residual_array is None else residual_array,
            "model_fault": fault_flag,
        }
        # = ControlOutput(u, components, fault, observations, notes)
        return _control_output(rows[2], parts, reported, observations, tuple(notes))

    def _observe(self, m: Measurement, q: list[float], dt: float, notes: list[str]) -> list[float]:
        """The residual of last tick's one-period prediction of q (rad; ``q``: ``m.q`` as
        floats); NaN when there is none (no prediction, or the tick is not one period after
        it). Real-time path."""
        lim = self.limits
        n = len(self.joints)
        if abs(dt - self.model_period) > 0.25 * self.model_period:
            residual = [math.nan] * n
        else:
            residual = [a - b for a, b in zip(q, self._predicted_q, strict=True)]
        self._predicted_q = [math.nan] * n
        alpha = min(1.0, dt / lim.observer_time)
        means = self._residual_mean
        for i, r in enumerate(residual):
            if not math.isfinite(r):
                continue
            means[i] += alpha * (abs(r) - means[i])
            mean = means[i]
            if mean > lim.observer_bound and not self._warned[i]:
                self._warned[i] = True
                notes.append(
                    f"model residual {self.joints[i]}: mean |q - q_predicted| {mean:.4f} rad "
                    f"over {lim.observer_time:g} s > {lim.observer_bound:g} rad"
                )
            elif mean < 0.5 * lim.observer_bound:
                self._warned[i] = False
        return residual

    def _model_inputs(self, history: FeatureHistory) -> tuple[list[FloatArray], str | None]:
        """h per joint clipped to the training range, or the reason they are unusable.

        Real-time path: every joint's h checked and clipped at once (one gather, the
        bounds concatenated); only inputs that fail the check are looked at per joint, in
        joint order, for the reason."""
        h, splits = history.gather_all()
        inside = (h >= self._all_rej_lo) & (h <= self._all_rej_hi)  # NaN fails
        if np.count_nonzero(inside) == inside.size:
            clipped = np.minimum(np.maximum(h, self._all_lo), self._all_hi)  # = clip
            return [clipped[a:b] for a, b in splits], None
        hs: list[FloatArray] = []
        for i, joint in enumerate(self.joints):
            h = history.gather(i)
            if ((h >= self._h_rej_lo[i]) & (h <= self._h_rej_hi[i])).all():
                hs.append(np.minimum(np.maximum(h, self._h_lo[i]), self._h_hi[i]))
                continue
            bad = ~np.isfinite(h)
            if bad.any():
                return hs, f"{joint}: input {self.layouts[i].names[np.flatnonzero(bad)[0]]} missing"
            bad = (h < self._h_rej_lo[i]) | (h > self._h_rej_hi[i])
            if bad.any():
                name = self.layouts[i].names[np.flatnonzero(bad)[0]]
                return hs, f"{joint}: input {name} out of range"
            hs.append(np.clip(h, self._h_lo[i], self._h_hi[i]))
        return hs, None

    def _predict(self, history: FeatureHistory) -> tuple[Any, str | None]:
        """(T (J, 3), S (J,), x2, x3, dx1, dx2) at the history's newest sample, physical units
        except T and S, as lists of floats per joint; or None and the reason the model could
        not be used."""
        mark = self.stage_timer
        hs, fault = self._model_inputs(history)
        if mark is not None:
            mark("features")
        if fault is not None:
            return None, fault
        try:
            t, s = self.model.terms_all(hs)
        except Exception as exc:  # any model error: PD answers, the tick goes on
            return None, f"model error: {type(exc).__name__}: {exc}"
        if mark is not None:
            mark("model")
        return self._state(history, np.asarray(t).tolist(), np.asarray(s).tolist())

    def _state(
        self, history: FeatureHistory, t_rows: list[list[float]], s_values: list[float]
    ) -> tuple[Any, str | None]:
        """:meth:`_predict` from the model's T (J, 3) and S (J,) for ``history`` (as
        floats). Real-time path: plain loops (a generator costs a frame switch per item),
        :meth:`JointScales.changes` inlined from its constants (:attr:`_changes`)."""
        isfinite = math.isfinite
        for row in t_rows:
            for x in row:
                if not isfinite(x):
                    return None, "model output not finite"
        for x in s_values:
            if not isfinite(x):
                return None, "model output not finite"
        x2, x3, d1, d2 = [], [], [], []
        for (x_lo1, x_lo2, x_span1, x_span2, dx0, dx1, dx3, dx4), ti, (_, a, b) in zip(
            self._changes, t_rows, history.newest_states().tolist(), strict=True
        ):
            x2.append(a)
            x3.append(b)
            # JointScales.changes: eq 14 rows 1-2 in physical units (its operations, in order)
            d1.append(dx0 + dx3 * (ti[0] + (a - x_lo1) / x_span1))
            d2.append(dx1 + dx4 * (ti[1] + (b - x_lo2) / x_span2))
        return (t_rows, s_values, x2, x3, d1, d2), None

    def _predict_both(self, on_reference: bool) -> tuple[Any, str | None, Any]:
        """:meth:`_predict` of the measured history, and with ``on_reference`` that of the
        reference history from the same model run when the model can (``terms_pair``: one
        run instead of two); else None for it (the caller predicts it). Results and faults
        are those of one run each, in the same order. Real-time path."""
        model = self.model
        # the flat floats form when the model has it (the same values, one input copy and no
        # float64 output copies), else the pair of lists of h
        flat = getattr(model, "terms_pair_flat", None)
        pair = None if flat is not None else getattr(model, "terms_pair", None)
        if (flat is None and pair is None) or not on_reference:
            return (*self._predict(self.history), None)
        hs, hs_ref, both = self._pair_inputs()
        if hs_ref is None:  # an input's fault: found and named as _predict finds it
            return (*self._predict(self.history), None)
        mark = self.stage_timer
        if mark is not None:
            mark("features")
        try:
            t_pair, s_pair = flat(both) if flat is not None else pair(hs, hs_ref)
        except Exception as exc:  # any model error: PD answers, the tick goes on
            return None, f"model error: {type(exc).__name__}: {exc}", None
        if mark is not None:
            mark("model")
        if type(t_pair) is not list:
            t_pair, s_pair = np.asarray(t_pair).tolist(), np.asarray(s_pair).tolist()
        (t, t_ref), (s, s_ref) = t_pair, s_pair
        return (*self._state(self.history, t, s), self._state(self.ref_history, t_ref, s_ref))

    def _pair_inputs(self) -> tuple[list[FloatArray], list[FloatArray] | None, FloatArray]:
        """:meth:`_model_inputs` of the measured and the reference history, both checked and
        clipped in one pass: one gather from their rings, joint by joint (each joint's
        measured h, then its reference h); (_, None, _) when an input is unusable. Also that
        array as gathered (the model's flat input, ``terms_pair_flat``). Real-time path."""
        both = self._rings[self._pair_index]  # a fresh array
        inside = (both >= self._pair_rej_lo) & (both <= self._pair_rej_hi)  # NaN fails
        if np.count_nonzero(inside) != inside.size:
            return [], None, both
        np.maximum(both, self._pair_lo, out=both)  # = clip
        np.minimum(both, self._pair_hi, out=both)
        splits = self._pair_splits
        return [both[a:m] for a, m, _ in splits], [both[m:b] for _, m, b in splits], both

    def _inversion(
        self, ref: Reference, m: Measurement, q: list[float]
    ) -> tuple[list[float], str | None]:
        """u_inv per joint (valve units) and None, or zeros and the fault's reason (``q``:
        ``m.q`` as floats). Real-time path (floats: see :meth:`update`)."""
        n = len(self.joints)
        zero = [0.0] * n
        lim = self.limits
        if self.stage_timer is not None:
            self.stage_timer("controller")
        self.history.push(m)
        on_reference = lim.h_source == "reference"
        # the reference per joint as floats: q, qd, qdd, qddd (made with it when it was)
        f = ref.as_floats
        if f is None:
            f = _floats(ref.q), _floats(ref.qd), _floats(ref.qdd), _floats(ref.qddd)
        rq, rqd, rqdd, rqddd = f
        if on_reference and lim.preview > 0.0:
            rq, rqd, rqdd = _ahead(rq, rqd, rqdd, rqddd, lim.preview)
        if on_reference:  # the model along the reference: x1 = q_ref, the rest as measured
            self.ref_history.push(
                make_measurement(  # = Measurement(t, q, qd, qdd, u_applied, pressures, ...)
                    m.t,
                    rq,
                    rqd,
                    rqdd,
                    self._u_inv,
                    m.pressures,
                    m.supply_pressure,
                    m.displacement,
                )
            )
        if self.stage_timer is not None:
            self.stage_timer("features")
        if not self.history.ready or (on_reference and not self.ref_history.ready):
            return zero, None
        state, fault, on_ref = self._predict_both(on_reference)
        if fault is not None:
            return zero, fault
        per_period = self.form == "discrete"
        if per_period:
            self._predicted_q = [a + b for a, b in zip(q, state[4], strict=True)]
        else:
            period = self.model_period
            self._predicted_q = [a + b * period for a, b in zip(q, state[4], strict=True)]
        if on_reference:
            used, fault = self._predict(self.ref_history) if on_ref is None else on_ref
            if fault is not None:
                return zero, fault
            x1 = rq
        else:
            used, x1 = state, q
        t, s, x2, x3, d1, d2 = used
        step = self.model_period if per_period else 1.0
        rate, accel, t1, t2 = [], [], [], []
        for a, b, c, d in zip(d1, d2, x2, x3, strict=True):
            r, acc = a / step, b / step
            rate.append(r)
            accel.append(acc)
            t1.append(r - c)
            t2.append(acc - d)
        d_first, d_second = self._t_estimator.estimate(m.t, t1 + t2).tolist()
        w = lim.derivative_weight
        u = []
        exp = math.exp
        for i, ((r1, r2, r3), (dx_lo, dx_span, u_lo, u_span)) in enumerate(
            zip(self._r, self._commands, strict=True)
        ):
            t1_dot, t1_ddot, t2_dot = w * d_first[i], w * d_second[i], w * d_first[n + i]
            z1 = x1[i] - rq[i]  # eq 16
            z1_dot = rate[i] - rqd[i]  # = T1 + x2 - x2_ref
            z1_ddot = accel[i] + t1_dot - rqdd[i]  # = T2 + x3 + T1' - x3_ref
            jerk = rqddd[i] - t2_dot - t1_ddot - r1 * z1 - r2 * z1_dot - r3 * z1_ddot
            # eq 21 (JointScales.command inlined: its operations, in order)
            u.append(u_lo + u_span * exp(-s[i]) * ((jerk * step - dx_lo) / dx_span - t[i][2]))
        if not all(map(math.isfinite, u)):
            return zero, "model command not finite"
        reject = lim.reject_command
        for x in u:
            if abs(x) > reject:
                i = max(range(n), key=lambda k: abs(u[k]))  # the first largest, as np.argmax
                return zero, f"{self.joints[i]}: model command {u[i]:.2f} beyond +-{reject}"
        limit, share = lim.command_limit, lim.inversion_share
        kept, shared = [], []
        if lim.smoothing_time > 0.0:  # first-order low-pass: the one-period inverse is deadbeat
            a = self.model_period / (lim.smoothing_time + self.model_period)
            for p, x in zip(self._u_inv, u, strict=True):
                y = p + a * (min(max(x, -limit), limit) - p)  # (the clip: np.clip of finite)
                kept.append(y)
                shared.append(share * y)
        else:
            for x in u:
                y = min(max(x, -limit), limit)
                kept.append(y)
                shared.append(share * y)
        self._u_inv = kept
        return shared, None


def _ahead(
    q: list[float], qd: list[float], qdd: list[float], qddd: list[float], dt: float
) -> tuple[list[float], list[float], list[float]]:
    """The reference's q, qd, qdd `dt` s later, by a third-order Taylor step (jerk held; per
    joint in floats, the array formulas' operations in their order). Real-time path."""
    half, third = dt / 2, dt / 3
    return (
        [
            a + dt * (b + half * (c + third * d))
            for a, b, c, d in zip(q, qd, qdd, qddd, strict=True)
        ],
        [b + dt * (c + half * d) for b, c, d in zip(qd, qdd, qddd, strict=True)],
        [c + dt * d for c, d in zip(qdd, qddd, strict=True)],
    )
