"""Controllers behind one interface: the PD baseline and PD with dead-zone compensation.

Every controller maps (reference, measurement, dt) to a :class:`ControlOutput`: the valve
command ``u`` per joint (normalised spool command, positive extends the cylinder, before the
limiter of :mod:`revnm.control.limits`) and its named components, which add up to ``u``
(for telemetry). The hybrid RevNM controller (model inversion, eq 16-21, plus PD) plugs in
behind the same :class:`Controller` protocol: it gets the reference's derivatives up to
qddd (x3_ref') and the estimated qd, qdd (x2, x3) in the measurement, keeps the measured
history it needs itself, and reports a rejected model output in ``ControlOutput.fault``.

Sign convention: the PD works in joint space (a positive demand raises q); ``direction``
(+1 or -1 per joint, :func:`joint_directions`) maps it to the valve, since extending the arm
cylinder folds the arm in (q_arm decreases). The dead-zone inverse works on the valve side.

Gains from the paper: its PD gains are given for an input signal u in [-200, 200]
("The range of input signal u is [-200, 200]", Fig. experimentjoint); ours is [-1, 1], so
they are divided by 200. The paper does not give the unit of the joint error; with the error
in degrees the gains are of the size our plant's loop tolerates at 20 Hz, with radians they
would be ~57 times too small to move the machine at all (a 0.1 rad error giving u = 0.1,
inside the dead zone), so :func:`gains_from_paper` assumes degrees by default:
kp [1/rad] = kp_paper / 200 * 180 / pi, kd [s/rad] = kd_paper / 200 * 180 / pi.

Derivative term: on the error rate e' = qd_ref - qd_hat, with qd_ref the reference's exact
analytic rate and qd_hat the Savitzky-Golay estimate (:mod:`revnm.control.estimation`). Only
the measurement is differentiated (through the filter that also serves the hybrid
controller), never the reference, so there is no derivative kick from the reference and no
second filter to tune; the smooth references of :mod:`revnm.control.trajectory` have no
steps to kick on anyway.

Real-time path: ``update`` of every controller (small numpy arithmetic only).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from revnm.config import ConfigError, Section
from revnm.control._config import per_joint_pairs, per_joint_values
from revnm.control._floats import floats as _floats
from revnm.control.contour import ContourFeedback, contour_feedback_from_config
from revnm.control.damping import (
    ErrorIntegrator,
    PressureFeedback,
    error_integrator_from_config,
    pressure_feedback_from_config,
    residual_observer_from_config,
)
from revnm.control.estimation import Measurement
from revnm.control.schedule import MomentArmSchedule, moment_arm_schedule_from_config
from revnm.control.supply import SupplyAssist, supply_assist_from_config
from revnm.control.trajectory import Reference
from revnm.kinematics import Kinematics
from revnm.machine import MachineDescription

__all__ = [
    "CONTROLLER_KINDS",
    "DEFAULT_GAINS",
    "PAPER_GAINS",
    "ControlOutput",
    "Controller",
    "DeadZoneCompensatedPD",
    "DeadZoneParams",
    "PDController",
    "PDGains",
    "controller_from_config",
    "gains_from_config",
    "gains_from_paper",
    "joint_directions",
    "smooth_dead_zone_inverse",
]

FloatArray = np.ndarray

PAPER_GAINS: Mapping[str, Mapping[str, tuple[float, float]]] = {
    # co-simulation, "PD controller with compensation [b27]": boom, arm
    "simulation": {"kp": (200.0, 160.0), "kd": (0.16, 0.2)},
    # experiment, the manufacturer-provided PD: boom, arm
    "experiment": {"kp": (300.0, 200.0), "kd": (3.0, 1.8)},
}
"""The paper's PD gains in its own units (u in [-200, 200] per unit of joint error)."""

PAPER_U_RANGE = 200.0


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """One controller step.

    u: (n,) valve command before limiting (normalised; + extends the cylinder).
    components: named (n,) parts that add up to ``u`` (e.g. proportional, derivative,
        feedforward, compensation), for telemetry.
    fault: None, or why a model output was rejected (the hybrid controller: PD takes over
        and the supervisor is told, ``ModelFault``).
    observations: named (n,) values for telemetry that are not parts of ``u`` (the hybrid
        controller's model residual, rad).
    notes: events worth a log line (warnings), reported once per occurrence.
    """

    u: FloatArray
    components: Mapping[str, FloatArray]
    fault: str | None = None
    observations: Mapping[str, FloatArray] = field(default_factory=dict)
    notes: tuple[str, ...] = ()


@runtime_checkable
class Controller(Protocol):
    """What the control loop drives; see the module docstring.

    reset(): forget all internal state (filters, integrators, history) before running again.
    update(reference, measurement, dt, hold_integrators=False): one tick; ``dt`` is the time
        since the previous update, s; ``hold_integrators`` asks to freeze any integrating
        term (the start logic sets it while the machine has not started to move). Real-time.
    component_names: the names of ``ControlOutput.components`` (telemetry columns).
    observation_names: the names of ``ControlOutput.observations`` (telemetry columns).
    """

    component_names: tuple[str, ...]
    observation_names: tuple[str, ...]

    def reset(self) -> None: ...

    def update(
        self,
        reference: Reference,
        measurement: Measurement,
        dt: float,
        *,
        hold_integrators: bool = False,
    ) -> ControlOutput: ...


def joint_directions(kin: Kinematics) -> FloatArray:
    """sign(dq/du) per joint: +1 where extending the cylinder raises q, -1 where it lowers it.

    dq/du has the sign of dy/dq (the piston Jacobian of eq 2), checked to keep one sign over
    the whole stroke (raises ValueError otherwise: such a machine needs a different law).
    """
    lo, hi = kin.joint_limits()
    grid = np.linspace(lo, hi, 33)
    signs = np.sign(kin.piston_jacobian(grid))
    if np.any(signs != signs[0]):
        raise ValueError("a cylinder's moment arm changes sign inside its stroke")
    return signs[0].astype(float)


@dataclass(frozen=True)
class PDGains:
    """Per-joint PD gains in our units (u in [-1, 1], angles in rad).

    kp: u per rad of joint error; kd: u per rad/s of error rate; kff: u per rad/s of reference
    rate (a velocity feedforward; 0 in the paper's baselines).
    """

    kp: FloatArray
    kd: FloatArray
    kff: FloatArray = field(default_factory=lambda: np.zeros(2))

    def __post_init__(self) -> None:
        for name in ("kp", "kd", "kff"):
            value = np.asarray(getattr(self, name), dtype=float)
            if np.any(~np.isfinite(value)) or np.any(value < 0.0):
                raise ValueError(f"PD gain {name} must be finite and >= 0, got {value}")
            object.__setattr__(self, name, value)


def gains_from_paper(
    kp: Sequence[float], kd: Sequence[float], *, error_unit: str = "deg"
) -> PDGains:
    """The paper's gains (u in [-200, 200]) in ours: divided by 200, and per rad.

    ``error_unit`` is the unit the paper's joint error is assumed to be in (``deg`` or
    ``rad``; see the module docstring for why ``deg``).
    """
    if error_unit not in ("deg", "rad"):
        raise ValueError(f"error_unit must be 'deg' or 'rad', got {error_unit!r}")
    per_rad = 180.0 / math.pi if error_unit == "deg" else 1.0
    scale = per_rad / PAPER_U_RANGE
    kp_a, kd_a = np.asarray(kp, float) * scale, np.asarray(kd, float) * scale
    return PDGains(kp_a, kd_a, np.zeros_like(kp_a))


DEFAULT_GAINS = PDGains(kp=np.array([20.0, 15.0]), kd=np.array([0.2, 0.1]), kff=np.zeros(2))
"""Boom, arm: tuned on the emulated excavator-39t with both circles of the paper (in the
paper's units, kp = 70 and 52 per degree). The boom tracks better up to kp = 30 on the
simulation circle, but with dead-zone compensation it limit-cycles at kp >= 25 on the
experiment circle (boom raised, slow); the arm limit-cycles above about 15. kd hardly matters
on this plant (the cylinders integrate flow, so the loop is nearly first order) and mostly
passes rate-estimate noise on, so it is kept small."""


class PDController:
    """The manufacturer's baseline: PD on the joint error, per joint.

    w = kp (q_ref - q) + kd (qd_ref - qd_hat) + kff qd_ref   (joint space, + raises q)
    u = direction * w

    Components: ``proportional``, ``derivative``, ``feedforward`` (they add up to u).
    """

    component_names: tuple[str, ...] = ("proportional", "derivative", "feedforward")
    observation_names: tuple[str, ...] = ()

    def __init__(
        self,
        gains: PDGains,
        direction: FloatArray,
        *,
        damping: PressureFeedback | None = None,
        integrator: ErrorIntegrator | None = None,
        contour: ContourFeedback | None = None,
        supply: SupplyAssist | None = None,
        schedule: MomentArmSchedule | None = None,
    ) -> None:
        self.gains = gains
        self.direction = np.asarray(direction, dtype=float)
        self.integrator = integrator if integrator is not None and integrator.active else None
        self.contour = contour if contour is not None and contour.active else None
        self.damping = damping if damping is not None and damping.active else None
        self.supply = supply if supply is not None and supply.active else None
        self.schedule = schedule if schedule is not None and schedule.active else None
        self._feedback_scale: list[float] | None = None  # this tick's schedule factors
        self.component_names = self._option_names(type(self).component_names)
        # direction * gain per joint as Python floats, the product numpy forms first in
        # d * kp * (q_ref - q): the tick's PD in floats gives the same bits (see _pd)
        self._dkp = (self.direction * gains.kp).tolist()
        self._dkd = (self.direction * gains.kd).tolist()
        self._dkff = (self.direction * gains.kff).tolist()
        self._direction = self.direction.tolist()

    def _option_names(self, names: tuple[str, ...]) -> tuple[str, ...]:
        """``names`` plus the components of the options in use (:mod:`revnm.control.damping`,
        :mod:`revnm.control.contour`, :mod:`revnm.control.supply`): ``integral`` with the
        integrator, ``contour`` with the contour feedback, ``damping`` with the pressure
        feedback, ``supply`` with the supply-deficit feedforward."""
        names = (*names, "integral") if self.integrator is not None else names
        names = (*names, "contour") if self.contour is not None else names
        names = (*names, "damping") if self.damping is not None else names
        return (*names, "supply") if self.supply is not None else names

    @classmethod
    def from_machine(cls, machine: MachineDescription, gains: PDGains) -> PDController:
        return cls(gains, joint_directions(Kinematics.from_machine(machine)))

    def reset(self) -> None:
        """Forget the damping filter; the PD itself is static (the rate estimate lives in the
        measurement)."""
        if self.damping is not None:
            self.damping.reset()
        if self.integrator is not None:
            self.integrator.reset()
        if self.contour is not None:
            self.contour.reset()

    def _pd(self, ref: Reference, m: Measurement) -> dict[str, FloatArray]:
        """The PD's components (fresh arrays, for telemetry). Real-time path."""
        return self._pd_parts(ref, m)[0]

    def _pd_parts(
        self, ref: Reference, m: Measurement
    ) -> tuple[dict[str, FloatArray], list[float]]:
        """The PD's components (arrays, for telemetry) and their sum v per joint.

        Real-time path, in Python floats: on (n,) arrays every numpy operation costs about
        1 us, a float one 30 ns. The same IEEE operations in the same order as the array
        form ``d * kp * (q_ref - q)`` etc. and ``(p + d) + ff``, so the same bits."""
        rq, rqd = _floats(ref.q), _floats(ref.qd)
        p = [a * (r - q) for a, r, q in zip(self._dkp, rq, _floats(m.q), strict=True)]
        d = [a * (r - q) for a, r, q in zip(self._dkd, rqd, _floats(m.qd), strict=True)]
        if self.schedule is not None:  # the moment-arm schedule of the feedback (schedule.py)
            self._feedback_scale = g = self.schedule.factors(rq)
            p = [a * b for a, b in zip(g, p, strict=True)]
            d = [a * b for a, b in zip(g, d, strict=True)]
        f = [a * r for a, r in zip(self._dkff, rqd, strict=True)]
        rows = np.array((p, d, f))  # one build, the components as its rows (views)
        parts = {"proportional": rows[0], "derivative": rows[1], "feedforward": rows[2]}
        return parts, [a + b + c for a, b, c in zip(p, d, f, strict=True)]

    def update(
        self,
        reference: Reference,
        measurement: Measurement,
        dt: float,
        *,
        hold_integrators: bool = False,
    ) -> ControlOutput:
        """Real-time path."""
        parts, v = self._pd_parts(reference, measurement)
        v = self._integrated(v, parts, reference, measurement, dt, hold_integrators)
        u = self._damped(self._output(v, parts, reference), parts, reference, measurement, dt)
        return ControlOutput(np.array(u), parts)

    def _integrated(
        self,
        v: list[float],
        parts: dict[str, FloatArray],
        ref: Reference,
        m: Measurement,
        dt: float,
        hold: bool,
    ) -> list[float]:
        """``v`` plus the integral action and the contour feedback (valve side of the
        joint-space sum, like the PD), when configured, both scaled by this tick's moment-arm
        schedule like the PD (:meth:`_pd_parts` computed it). Real-time path (floats in and
        out, as :meth:`_pd`)."""
        g = self._feedback_scale  # None without a schedule
        if self.integrator is not None:
            w = self.integrator.update(ref.q - m.q, dt, hold=hold)
            i = self.direction * w
            if g is not None:
                i = i * np.array(g)
            parts["integral"] = i
            v = [a + b for a, b in zip(v, i.tolist(), strict=True)]
        if self.contour is not None:
            w_c = self.contour.update(_floats(m.q), ref.p, ref.pd, dt, hold=hold)
            c = [d * w for d, w in zip(self._direction, w_c, strict=True)]
            if g is not None:
                c = [a * b for a, b in zip(g, c, strict=True)]
            parts["contour"] = np.array(c)
            v = [a + b for a, b in zip(v, c, strict=True)]
        return v

    def _output(self, v: list[float], parts: dict[str, FloatArray], ref: Reference) -> list[float]:
        """The command from the PD sum ``v`` at reference ``ref`` (subclasses shape it,
        adding their parts)."""
        return v

    def _damped(
        self,
        u: list[float],
        parts: dict[str, FloatArray],
        ref: Reference,
        m: Measurement,
        dt: float,
    ) -> list[float]:
        """``u`` plus the pressure feedback and the supply-deficit feedforward (valve side,
        after any dead-zone inverse: see :mod:`revnm.control.damping` and
        :mod:`revnm.control.supply`), when configured. Real-time path (floats)."""
        if self.damping is not None:
            parts["damping"] = d = self.damping.update(m.pressures, dt)
            u = [a + b for a, b in zip(u, d.tolist(), strict=True)]
        if self.supply is not None:
            s = self.supply.update(_floats(ref.qd), m.pressures, m.supply_pressure)
            parts["supply"] = np.array(s)
            u = [a + b for a, b in zip(u, s, strict=True)]
        return u


def smooth_dead_zone_inverse(
    v: FloatArray,
    d_left: FloatArray,
    d_right: FloatArray,
    half_width: FloatArray,
    smoothing: FloatArray,
) -> FloatArray:
    """The smooth dead-zone (and hysteresis) inverse, after Deng, Yao and Ma (2017).

    For the valve nonlinearity of eq 10 (a dead zone [D_l, D_r], D_l <= 0 <= D_r, followed by
    a play of total width D_w = 2 ``half_width``), the command that makes the valve signal
    sigma equal to the wanted ``v`` is u = v + D_r + D_w/2 for v > 0 (rising) and
    u = v + D_l - D_w/2 for v < 0. The switch between the two is smoothed:

        u = v + (D_r + D_w/2) phi_r(v) + (D_l - D_w/2) phi_l(v),
        phi_r(v) = (1 + tanh(v / eps)) / 2,  phi_l = 1 - phi_r

    (Deng et al.'s phi_r = e^(v/eps) / (e^(v/eps) + e^(-v/eps)) is the same function). At
    v = 0, u = (D_l + D_r) / 2, inside the dead zone, and |u - exact inverse| <= (D_r - D_l +
    D_w) / (1 + e^(2|v|/eps)). The hysteresis part is exact while the command keeps its
    direction and over-compensates by up to D_w right after a reversal. Element-wise.
    """
    phi_r = 0.5 * (1.0 + np.tanh(v / smoothing))
    return v + (d_right + half_width) * phi_r + (d_left - half_width) * (1.0 - phi_r)


@dataclass(frozen=True)
class DeadZoneParams:
    """Valve nonlinearity to compensate, per joint: dead_zone (n, 2) of (D_l, D_r), the
    hysteresis width D_w (n,) (all in command units), and the smoothing eps (n,)."""

    dead_zone: FloatArray
    hysteresis: FloatArray
    smoothing: FloatArray

    def __post_init__(self) -> None:
        dz = np.asarray(self.dead_zone, float).reshape(-1, 2)
        hw = np.asarray(self.hysteresis, float)
        eps = np.asarray(self.smoothing, float)
        if np.any(dz[:, 0] > 0.0) or np.any(dz[:, 1] < 0.0) or np.any(np.abs(dz) >= 1.0):
            raise ValueError(f"dead zones must satisfy -1 < D_l <= 0 <= D_r < 1, got {dz}")
        if np.any(hw < 0.0) or np.any(~(eps > 0.0)):
            raise ValueError("hysteresis must be >= 0 and smoothing > 0")
        object.__setattr__(self, "dead_zone", dz)
        object.__setattr__(self, "hysteresis", hw)
        object.__setattr__(self, "smoothing", eps)

    @classmethod
    def from_machine(cls, machine: MachineDescription, smoothing: float = 0.05) -> DeadZoneParams:
        """The eq 10 parameters the description tells from the valve's data sheet
        (``hydraulics.valves.<joint>.dead_zone`` and ``hysteresis``). Without them the dead
        zones must be measured (``revnm-identify``) or given explicitly."""
        valves = machine.hydraulics.valves if machine.hydraulics is not None else None
        if valves is None:
            raise ConfigError(
                machine.source,
                "hydraulics.valves",
                "not given: identify the dead zones (revnm-identify) or give them explicitly",
            )
        return cls(
            np.array([v.dead_zone for v in valves], float),
            np.array([v.hysteresis for v in valves], float),
            np.full(len(valves), smoothing),
        )


class DeadZoneCompensatedPD(PDController):
    """PD plus the smooth dead-zone inverse: u = inverse(direction * w) (the paper's
    "PD controller with compensation [b27]"; see :func:`smooth_dead_zone_inverse`).

    ``scale`` (0..1, per joint or one number) compensates that fraction of the dead zone and
    hysteresis (1: all). On the emulated excavator the arm does best at 0.5: its load
    overruns (the meter-out edge lets it fall under gravity), so below the nominal dead zone
    it already moves and full compensation makes it limit-cycle around small commands.

    Which side of the dead zone the inverse adds is decided by the PD sum v (the paper's
    compensator: phi = (1 + tanh(v / eps)) / 2). ``switch`` (0..1 per joint, default 0) moves
    that decision onto the direction the reference moves: the tanh's argument becomes
    (1 - w) v / eps + w d qd_ref / ``switch_speed`` (d the joint's valve direction,
    ``switch_speed`` rad/s). Beyond the paper (issue 14): on a slow, steady joint motion
    (the boom of a grading stroke, the arm of a wall) v is a small error of either sign, so
    the paper's inverse adds the dead zone one tick and takes it away the next and the joint
    sticks, while the reference's direction is steady and free of sensor noise; at a
    reversal the command crosses the dead zone within ``switch_speed`` / |qdd_ref| s. With
    w = 1 a standing reference gets the mean of the two sides (nothing, for a symmetric dead
    zone) and the PD alone holds the joint.
    Components: ``proportional``, ``derivative``, ``feedforward``, ``compensation`` (u - v).
    """

    component_names = (*PDController.component_names, "compensation")

    def __init__(
        self,
        gains: PDGains,
        direction: FloatArray,
        params: DeadZoneParams,
        *,
        scale: float | FloatArray = 1.0,
        switch: float | FloatArray = 0.0,
        switch_speed: float = 0.005,
        damping: PressureFeedback | None = None,
        integrator: ErrorIntegrator | None = None,
        contour: ContourFeedback | None = None,
        supply: SupplyAssist | None = None,
        schedule: MomentArmSchedule | None = None,
    ) -> None:
        super().__init__(
            gains,
            direction,
            damping=damping,
            integrator=integrator,
            contour=contour,
            supply=supply,
            schedule=schedule,
        )
        scale = np.broadcast_to(np.asarray(scale, dtype=float), self.direction.shape).copy()
        if np.any(~((scale >= 0.0) & (scale <= 1.0))):
            raise ValueError(f"scale must be in [0, 1], got {scale}")
        switch = np.broadcast_to(np.asarray(switch, dtype=float), self.direction.shape).copy()
        if np.any(~((switch >= 0.0) & (switch <= 1.0))):
            raise ValueError(f"switch must be in [0, 1], got {switch}")
        if not switch_speed > 0.0:
            raise ValueError(f"switch_speed must be > 0 rad/s, got {switch_speed}")
        self.switch = switch
        self.switch_speed = float(switch_speed)
        # (1 - w) / eps on v, w d / speed on qd_ref; None: the paper's switch on v alone
        self._switch_floats = (
            None
            if not np.any(switch)
            else list(
                zip(
                    ((1.0 - switch) / params.smoothing).tolist(),
                    (switch * self.direction / self.switch_speed).tolist(),
                    strict=True,
                )
            )
        )
        self.params = params
        self.scale = scale
        self._d_left = scale * params.dead_zone[:, 0]
        self._d_right = scale * params.dead_zone[:, 1]
        self._half = scale * 0.5 * params.hysteresis
        self._eps = params.smoothing
        # smooth_dead_zone_inverse's sums of constants, as floats for the tick (_output)
        self._right_floats = (self._d_right + self._half).tolist()
        self._left_floats = (self._d_left - self._half).tolist()
        self._eps_floats = np.broadcast_to(self._eps, self.direction.shape).tolist()

    @classmethod
    def from_machine(  # type: ignore[override]
        cls, machine: MachineDescription, gains: PDGains, params: DeadZoneParams | None = None
    ) -> DeadZoneCompensatedPD:
        return cls(
            gains,
            joint_directions(Kinematics.from_machine(machine)),
            params or DeadZoneParams.from_machine(machine),
        )

    def _output(self, v: list[float], parts: dict[str, FloatArray], ref: Reference) -> list[float]:
        """The smooth dead-zone inverse of the PD sum: :func:`smooth_dead_zone_inverse` in
        floats, the same operations in the same order (numpy's tanh on the array of
        v / eps: math.tanh differs from it in the last bit); with ``switch``, its argument
        blended with the reference's direction (the class docstring). Real-time path."""
        if self._switch_floats is None:
            scaled = [a / e for a, e in zip(v, self._eps_floats, strict=True)]
        else:
            scaled = [
                a * wv + r * wr
                for a, r, (wv, wr) in zip(v, _floats(ref.qd), self._switch_floats, strict=True)
            ]
        u = [
            a + r * (phi := 0.5 * (1.0 + th)) + lft * (1.0 - phi)
            for a, th, r, lft in zip(
                v, np.tanh(np.array(scaled)).tolist(), self._right_floats, self._left_floats,
                strict=True,
            )
        ]  # fmt: skip
        parts["compensation"] = np.array([a - b for a, b in zip(u, v, strict=True)])
        return u


# --- configuration ---------------------------------------------------------------------------

CONTROLLER_KINDS = ("pd", "pd_compensated", "hybrid")

HYBRID_LIMIT_KEYS = {
    # key: (bounds, as HybridLimits fields)
    "input_margin": {"ge": 0.0, "le": 1.0},
    "reject_margin": {"ge": 0.0, "le": 10.0},
    "command_limit": {"gt": 0.0, "le": 1.0},
    "reject_command": {"gt": 0.0},
    "derivative_weight": {"ge": 0.0, "le": 1.0},
    "observer_bound": {"gt": 0.0},
    "observer_time": {"gt": 0.0},
    "preview": {"ge": 0.0, "le": 0.5},
    "inversion_share": {"ge": 0.0, "le": 1.0},
    "smoothing_time": {"ge": 0.0, "le": 5.0},
}


def controller_from_config(
    data: Section | Mapping,
    machine: MachineDescription,
    *,
    source: str = "<controller>",
    model: object | None = None,
    measured: Mapping[str, tuple[float, float]] | None = None,
) -> PDController:
    """Build a controller from the daemon YAML's ``controller`` section.

    Keys: ``kind`` (``pd``, ``pd_compensated`` or ``hybrid``); gains either ``paper_gains``
    (``simulation`` or ``experiment``, with optional ``paper_error_unit``: ``deg``/``rad``)
    or ``kp`` (u/rad), ``kd`` (u s/rad), ``kff`` (u s/rad), each one number or a map joint ->
    number (defaults: :data:`DEFAULT_GAINS`). For ``pd_compensated``: optional ``dead_zone``
    (map joint -> [D_l, D_r]), ``hysteresis`` (map joint -> D_w or one number), ``smoothing``
    (eps, default 0.05), ``scale`` (0..1, one number or per joint), ``compensation_switch``
    (0..1, one number or per joint, default 0: the paper's switch on the PD sum; 1: on the
    reference's direction, :class:`DeadZoneCompensatedPD`) and ``compensation_speed``
    (rad/s, default 0.005, the reference rate of that switch); per joint, the dead zone
    and hysteresis default to `measured` (the commissioning file's dead zones, with
    hysteresis 0: the breakaway measured from rest holds its half-width), else to what the
    description tells (``hydraulics.valves``), else the key is required. For ``hybrid``
    (:mod:`revnm.control.hybrid`, ``model`` required: a
    :class:`~revnm.control.hybrid.RevnmTerms`): the PD keys above (its
    PD part), the same dead-zone keys with ``scale`` defaulting to 0, ``k1``, ``k2``, ``k3``
    (1/s, > 0.5, one number or per joint; default 0.7: on the reference the z terms carry only
    the model's own mismatch with the reference, which larger gains amplify), ``t_window``
    (samples), ``h_source`` (``reference`` or ``state``) and the limits of
    :data:`HYBRID_LIMIT_KEYS` (:class:`~revnm.control.hybrid.HybridLimits`). Damping
    (:mod:`revnm.control.damping`, :data:`~revnm.control.damping.DAMPING_KEYS`; off by
    default): ``pressure_gain`` (command per 100 bar, one number or per joint) and
    ``pressure_cutoff`` (Hz, default 0.5) for every kind; ``disturbance_gain`` (u s/rad) and
    ``disturbance_cutoff`` (Hz, default 1) for ``hybrid``; integral action for every kind:
    ``ki`` (u per rad s) and ``integral_limit`` (command units, default 0.2); contour
    feedback for every kind (:mod:`revnm.control.contour`,
    :data:`~revnm.control.contour.CONTOUR_KEYS`; off by default): ``contour_gain`` (u/rad),
    ``contour_ki`` (u per rad s), ``contour_limit`` (default 0.2), ``contour_min_speed``
    (m/s, default 0.01); the supply-deficit feedforward for every kind
    (:mod:`revnm.control.supply`, :data:`~revnm.control.supply.SUPPLY_KEYS`; off by default):
    ``supply_gain`` (command per 100 bar), ``supply_margin`` (Pa, default 1e6),
    ``supply_limit`` (default 0.3), ``supply_speed`` (rad/s, default 0.005); the moment-arm
    gain schedule of the feedback for every kind (:mod:`revnm.control.schedule`,
    :data:`~revnm.control.schedule.SCHEDULE_KEYS`; off by default): ``schedule_exponent``
    (one number or per joint, 0-4).
    """
    sec = data if isinstance(data, Section) else Section(data, source)
    joints = machine.joint_names
    kind = sec.string("kind", choices=CONTROLLER_KINDS)
    gains = gains_from_config(sec, joints)
    direction = joint_directions(Kinematics.from_machine(machine))
    period = machine.sampling_period
    damping = pressure_feedback_from_config(sec, machine, period=period)
    integrator = error_integrator_from_config(sec, machine, period=period)
    contour = contour_feedback_from_config(sec, machine, period=period)
    supply = supply_assist_from_config(sec, machine, direction)
    options: dict[str, Any] = {
        "damping": damping,
        "integrator": integrator,
        "contour": contour,
        "supply": supply,
        "schedule": moment_arm_schedule_from_config(sec, machine),
    }
    if kind == "pd":
        sec.done()
        return PDController(gains, direction, **options)
    dz0, hw0 = _dead_zone_defaults(sec, machine, kind, measured)
    try:
        params = DeadZoneParams(
            per_joint_pairs(sec, "dead_zone", joints, dz0),
            per_joint_values(sec, "hysteresis", joints, hw0, ge=0.0, lt=1.0),
            per_joint_values(sec, "smoothing", joints, np.full(len(joints), 0.05), gt=0.0),
        )
    except ValueError as exc:
        raise sec.error("dead_zone", str(exc)) from None
    scale0 = np.zeros(len(joints)) if kind == "hybrid" else np.ones(len(joints))
    options["scale"] = per_joint_values(sec, "scale", joints, scale0, ge=0.0, le=1.0)
    options["switch"] = per_joint_values(
        sec, "compensation_switch", joints, np.zeros(len(joints)), ge=0.0, le=1.0
    )
    options["switch_speed"] = sec.number("compensation_speed", 0.005, gt=0.0, le=1.0)
    if kind == "pd_compensated":
        sec.done()
        return DeadZoneCompensatedPD(gains, direction, params, **options)
    return _hybrid_from_config(sec, machine, model, gains, direction, params, options)


def gains_from_config(sec: Section, joints: Sequence[str]) -> PDGains:
    """The PD gains of a ``controller`` section (``paper_gains``, ``kp``, ``kd``, ``kff``:
    :func:`controller_from_config`), :data:`DEFAULT_GAINS` where it gives none."""
    base = DEFAULT_GAINS
    if sec.has("paper_gains"):
        preset = PAPER_GAINS[sec.string("paper_gains", choices=tuple(PAPER_GAINS))]
        unit = sec.string("paper_error_unit", "deg", choices=("deg", "rad"))
        base = gains_from_paper(preset["kp"], preset["kd"], error_unit=unit)
    return PDGains(
        per_joint_values(sec, "kp", joints, base.kp, ge=0.0),
        per_joint_values(sec, "kd", joints, base.kd, ge=0.0),
        per_joint_values(sec, "kff", joints, base.kff, ge=0.0),
    )


def _dead_zone_defaults(
    sec: Section,
    machine: MachineDescription,
    kind: str,
    measured: Mapping[str, tuple[float, float]] | None,
) -> tuple[FloatArray, FloatArray]:
    """The (n, 2) dead zones and (n,) hysteresis widths (command units) under the section's
    ``dead_zone`` / ``hysteresis`` keys, per joint: `measured` (commissioning; hysteresis 0),
    else the description's ``hydraulics.valves`` (told). A joint the section does not give
    and neither source knows is refused: the compensator cannot guess its valve."""
    joints = machine.joint_names
    told = machine.hydraulics.valves if machine.hydraulics is not None else None
    given = sec.raw("dead_zone", None)
    explicit = {str(j) for j in given} if isinstance(given, Mapping) else set()
    dz0, hw0 = np.zeros((len(joints), 2)), np.zeros(len(joints))
    unknown = []
    for i, j in enumerate(joints):
        if j not in explicit and measured and j in measured:
            dz0[i] = measured[j]  # hysteresis 0: the measured breakaway holds it (eq 10)
        elif told is not None:
            dz0[i], hw0[i] = told[i].dead_zone, told[i].hysteresis
        elif j not in explicit:
            unknown.append(j)
    if unknown:
        raise sec.error(
            "dead_zone",
            f"required for {kind}: no dead zone known for {', '.join(unknown)} (no commissioning "
            "file, no hydraulics.valves in the machine description): run revnm-identify and "
            "give the daemon its file (key commissioning), or give the dead zones here",
        )
    return dz0, hw0


def _hybrid_from_config(
    sec: Section,
    machine: MachineDescription,
    model: object | None,
    gains: PDGains,
    direction: FloatArray,
    params: DeadZoneParams,
    options: Mapping[str, Any],
) -> PDController:
    from revnm.control import hybrid  # noqa: PLC0415 (hybrid builds on this module)

    joints = machine.joint_names
    k = {
        name: per_joint_values(sec, name, joints, np.full(len(joints), 0.7), gt=0.5)
        for name in ("k1", "k2", "k3")
    }
    values: dict[str, float] = {
        key: sec.number(key, getattr(hybrid.HybridLimits, key), **bounds)
        for key, bounds in HYBRID_LIMIT_KEYS.items()
    }
    t_window = sec.integer("t_window", hybrid.HybridLimits.t_window, ge=3, le=50)
    h_source = sec.string("h_source", hybrid.HybridLimits.h_source, choices=("state", "reference"))
    try:
        limits = hybrid.HybridLimits(**values, t_window=t_window, h_source=h_source)
    except ValueError as exc:
        raise sec.error("reject_margin", str(exc)) from None
    observer = residual_observer_from_config(sec, machine, period=machine.sampling_period)
    sec.done()
    if model is None:
        raise sec.error("kind", "hybrid needs the RevNM model (the daemon's `model` key)")
    try:
        return hybrid.HybridController(
            gains,
            direction,
            params,
            hybrid.BacksteppingGains(k["k1"], k["k2"], k["k3"]),
            model,  # type: ignore[arg-type]
            joints=joints,
            limits=limits,
            observer=observer,
            **options,  # type: ignore[arg-type]
        )
    except hybrid.ModelMismatchError as exc:
        source = getattr(model, "path", None)  # the daemon's model names its file
        named = f"the model {source}" if source is not None else "the model"
        raise sec.error("kind", f"{named} does not fit the hybrid controller: {exc}") from None
