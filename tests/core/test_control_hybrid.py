"""The hybrid controller (revnm.control.hybrid): eq 16-21 against a model whose truth is known.

The fake model is exact for a chain of integrators per joint, q''' = b u (continuous form,
identity normalisation): T1 = T2 = T3 = 0 and S = log b. Faults are injected through it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from revnm.config import ConfigError
from revnm.control.controllers import (
    DeadZoneParams,
    PDController,
    PDGains,
    controller_from_config,
    joint_directions,
)
from revnm.control.estimation import Measurement
from revnm.control.hybrid import (
    BacksteppingGains,
    HybridController,
    HybridLimits,
    ModelMismatchError,
    backstepping_coefficients,
)
from revnm.control.trajectory import Reference
from revnm.kinematics import Kinematics
from revnm.machine import load_machine

MACHINE = load_machine()
JOINTS = MACHINE.joint_names
DIRECTION = joint_directions(Kinematics.from_machine(MACHINE))
T = 0.05
B = np.array([4.0, 6.0])  # rad/s^3 per unit command (sign: the valve direction)
H_RANGE = {"min": [-3.0, -2.0, -10.0], "max": [2.0, 2.0, 10.0]}  # trained range of x1, x2, x3


class ChainModel:
    """RevnmTerms for q''' = b u, the inputs x1, x2, x3 of the joint, identity scaling."""

    def __init__(self, b: np.ndarray = B * DIRECTION, form: str = "continuous") -> None:
        self.joints = JOINTS
        unit = {"min": [0.0, 0.0, 0.0], "max": [1.0, 1.0, 1.0]}
        norm = {}
        for j, gain in zip(JOINTS, b, strict=True):
            norm |= {f"{j}.h": H_RANGE, f"{j}.x": unit, f"{j}.dx": unit}
            # exp(S) > 0: a joint whose command lowers q has its command range reversed
            norm[f"{j}.u"] = {"min": [0.0], "max": [1.0 if gain > 0 else -1.0]}
        self.meta = {
            "inputs": {j: [f"{j}.x1[k]", f"{j}.x2[k]", f"{j}.x3[k]"] for j in JOINTS},
            "normalisation": norm,
            "training": {
                "form": form,
                "period": T,
                "preprocessing": {"estimator_window": 7, "estimator_degree": 2},
            },
        }
        self.s = np.log(np.abs(b))
        self.calls: list[list[np.ndarray]] = []
        self.fail: str | None = None

    def terms_all(self, h):
        self.calls.append([np.array(x) for x in h])
        if self.fail == "nan":
            return np.full((2, 3), np.nan), self.s
        if self.fail == "raise":
            raise RuntimeError("session broken")
        return np.zeros((2, 3)), self.s.copy()


def hybrid(model: ChainModel, k: float = 2.0, kp: float = 0.0, **limits) -> HybridController:
    limits.setdefault("h_source", "state")
    gains = PDGains(np.full(2, kp), np.zeros(2))
    dz = DeadZoneParams(np.zeros((2, 2)), np.zeros(2), np.full(2, 0.05))
    return HybridController(
        gains,
        DIRECTION,
        dz,
        BacksteppingGains(np.full(2, k), np.full(2, k), np.full(2, k)),
        model,
        joints=JOINTS,
        limits=HybridLimits(**limits),
    )


def measurement(t: float, q: np.ndarray, u: np.ndarray | None = None) -> Measurement:
    zero = np.zeros(2)
    return Measurement(
        t=t, q=np.asarray(q, float), qd=zero, qdd=zero, u_applied=u if u is not None else zero
    )


def reference(t: float, amp: float = 0.2, w: float = 1.0) -> Reference:
    s, c = math.sin(w * t), math.cos(w * t)
    q = np.array([0.3 + amp * s, -1.5 + amp * s])
    return Reference(
        q=q,
        qd=np.full(2, amp * w * c),
        qdd=np.full(2, -amp * w * w * s),
        qddd=np.full(2, -amp * w**3 * c),
    )


def simulate(controller, seconds: float = 20.0, b: np.ndarray = B, sub: int = 50):
    """The chain of integrators per joint (true b; command applied over the period, as the
    cab holds it), starting on the reference; returns the joint errors per tick, rad."""
    x = np.zeros((2, 3))
    r0 = reference(0.0)
    x[:, 0], x[:, 1], x[:, 2] = r0.q, r0.qd, r0.qdd
    u = np.zeros(2)
    errors = []
    controller.reset()
    for k in range(round(seconds / T)):
        t = k * T
        ref = reference(t)
        out = controller.update(ref, measurement(t, x[:, 0], u), T)
        u = np.clip(out.u, -1, 1)
        errors.append(x[:, 0] - ref.q)
        h = T / sub
        for _ in range(sub):  # exact enough for a smooth chain
            jerk = b * DIRECTION * u
            x[:, 0] += h * x[:, 1] + h * h / 2 * x[:, 2]
            x[:, 1] += h * x[:, 2]
            x[:, 2] += h * jerk
    return np.array(errors)


def test_eq21_coefficients() -> None:
    g = BacksteppingGains(np.array([1.0, 2.0]), np.array([3.0, 1.0]), np.array([2.0, 1.0]))
    r1, r2, r3 = backstepping_coefficients(g)
    np.testing.assert_allclose(r1, [1 * 3 * 2 + 1 + 2, 2 * 1 * 1 + 2 + 1])
    np.testing.assert_allclose(r2, [3 + 2 + 6 + 2, 2 + 2 + 1 + 2])
    np.testing.assert_allclose(r3, [6, 4])
    with pytest.raises(ValueError, match=r"> 0\.5"):
        BacksteppingGains(np.array([0.5, 1.0]), np.ones(2), np.ones(2))


def test_exact_model_tracks_far_better_than_the_same_pd_alone() -> None:
    errors = simulate(hybrid(ChainModel(), k=2.0, kp=0.5))
    pd_errors = simulate(PDController(PDGains(np.full(2, 0.5), np.zeros(2)), DIRECTION))
    late = slice(len(errors) // 2, None)
    rms = np.sqrt(np.mean(errors[late] ** 2, axis=0))
    pd_rms = np.sqrt(np.mean(pd_errors[late] ** 2, axis=0))
    assert np.all(rms < 0.01), rms  # rad, on a 0.2 rad, 1 rad/s sine
    assert np.all(rms < 0.2 * pd_rms), (rms, pd_rms)


def test_on_the_reference_eq21_is_a_feedforward_and_the_state_only_feeds_the_observer() -> None:
    """h_source=reference: the model sees the reference (x1 = q_ref), so the inversion term
    is the same whatever the machine does; the measured state goes to the observer."""
    outs = {}
    for offset in (0.0, 0.05):
        model = ChainModel()
        c = hybrid(model, kp=1.0, h_source="reference")
        for k in range(12):
            ref = reference(k * T)
            out = c.update(ref, measurement(k * T, ref.q + offset), T)
        outs[offset] = out
        state_h, ref_h = model.calls[-2], model.calls[-1]  # observer first, then inversion
        np.testing.assert_allclose(ref_h[0][0], ref.q[0])
        np.testing.assert_allclose(state_h[0][0], ref.q[0] + offset)
    np.testing.assert_allclose(
        outs[0.0].components["inversion"], outs[0.05].components["inversion"], atol=1e-12
    )
    assert not np.allclose(outs[0.0].u, outs[0.05].u)  # the PD answers the offset


def test_a_wrong_gain_still_converges_through_the_feedback() -> None:
    errors = simulate(hybrid(ChainModel(b=B * DIRECTION * 1.5), k=2.0, kp=0.5))
    late = slice(len(errors) // 2, None)
    assert np.all(np.sqrt(np.mean(errors[late] ** 2, axis=0)) < 0.03)


def test_no_inversion_until_the_history_is_full_then_eq21() -> None:
    model = ChainModel()
    c = hybrid(model)
    for k in range(6):  # window 7: samples 0..5 are not enough
        out = c.update(reference(0.0), measurement(k * T, [0.3, -1.5]), T)
        assert np.all(out.components["inversion"] == 0.0) and out.fault is None
    assert not model.calls
    out = c.update(reference(0.0), measurement(6 * T, [0.3, -1.5]), T)
    assert model.calls and out.fault is None
    # at rest, on the reference except for a 0.01 rad offset: u = e^-S (-R1 z1) (T = 0)
    c.reset()
    for k in range(8):
        out = c.update(
            Reference.at_rest(np.array([0.3, -1.5])), measurement(k * T, [0.31, -1.5]), T
        )
    r1, _, _ = backstepping_coefficients(c.backstepping)
    expected = DIRECTION * np.exp(-model.s) * (-r1 * np.array([0.01, 0.0]))
    np.testing.assert_allclose(out.components["inversion"], expected, atol=1e-9)


@pytest.mark.parametrize("fail", ["nan", "raise"])
def test_model_fault_pd_alone_in_the_same_tick_reported_once(fail: str) -> None:
    model = ChainModel()
    c = hybrid(model, kp=3.0)
    for k in range(8):
        c.update(reference(k * T), measurement(k * T, [0.3, -1.5]), T)
    model.fail = fail
    outs = [c.update(reference(k * T), measurement(k * T, [0.3, -1.5]), T) for k in range(8, 12)]
    for out in outs:
        assert np.all(out.components["inversion"] == 0.0)
        np.testing.assert_allclose(
            out.u, out.components["proportional"] + out.components["derivative"]
        )
        assert np.all(out.observations["model_fault"] == 1.0)
    assert outs[0].fault is not None and all(o.fault is None for o in outs[1:])
    assert outs[0].notes and not outs[1].notes
    assert c.fault_ticks == 4
    model.fail = None
    out = c.update(reference(12 * T), measurement(12 * T, [0.3, -1.5]), T)
    assert out.fault is None and np.all(out.observations["model_fault"] == 0.0)


def test_a_model_fault_holds_the_integrators_until_the_model_answers_again() -> None:
    """While PD alone answers, the joint integral stands still (no windup against the missing
    feedforward); before and after the fault it integrates."""
    model = ChainModel()
    c = controller_from_config({"kind": "hybrid", "kp": 3.0, "ki": 2.0}, MACHINE, model=model)

    def tick(k: int):
        ref = reference(k * T)
        return c.update(ref, measurement(k * T, ref.q - 0.01), T)  # 10 mrad behind

    integral = [tick(k).components["integral"].copy() for k in range(10)]
    assert np.all(np.abs(integral[-1]) > np.abs(integral[-2]))  # integrating
    model.fail = "nan"
    held = [tick(k) for k in range(10, 14)]
    for out in held:
        assert np.all(out.observations["model_fault"] == 1.0)
        np.testing.assert_array_equal(out.components["integral"], integral[-1])
    model.fail = None
    after = [tick(k).components["integral"] for k in range(14, 16)]
    assert np.all(np.abs(after[-1]) > np.abs(integral[-1]))


def test_inputs_are_clipped_to_the_training_range_and_far_outside_is_a_fault() -> None:
    model = ChainModel()
    c = hybrid(model, input_margin=0.05, reject_margin=0.5)
    for k in range(8):  # x1 = 2.5: outside [-3, 2] by 0.1 of the range, inside the reject margin
        out = c.update(reference(0.0), measurement(k * T, [2.5, 0.5]), T)
    assert out.fault is None
    assert model.calls[-1][0][0] == pytest.approx(2.25)  # clipped at 2 + 0.05 * 5
    c.reset()
    for k in range(8):
        out = c.update(reference(0.0), measurement(k * T, [5.0, 0.5]), T)
        if out.fault:
            break
    assert "out of range" in out.fault and "boom.x1[k]" in out.fault


def test_output_beyond_the_reject_bound_is_a_fault_and_within_it_is_clipped() -> None:
    model = ChainModel(b=np.array([1e-3, 1e-3]))  # tiny gain: the inverse asks for huge u
    c = hybrid(model, reject_command=5.0)
    faults = [
        c.update(reference(k * T), measurement(k * T, [0.0, -1.0]), T).fault for k in range(8)
    ]
    assert any(f and "beyond" in f for f in faults)
    c = hybrid(ChainModel(), command_limit=0.3, reject_command=1e9)
    for k in range(8):
        out = c.update(reference(k * T), measurement(k * T, [0.0, -1.0]), T)
    assert np.all(np.abs(out.components["inversion"]) <= 0.3 + 1e-12)


def test_observer_residual_and_warning_once_per_excursion() -> None:
    model = ChainModel(form="discrete")  # predicts dx1 = x2 + T1 = x2 per period
    c = hybrid(model, observer_bound=0.005, observer_time=0.5)
    q = np.array([0.3, -1.5])
    notes = []
    for k in range(40):  # standing still: predictions exact
        out = c.update(Reference.at_rest(q), measurement(k * T, q), T)
        notes += out.notes
    assert not notes and np.nanmax(np.abs(out.observations["model_residual"])) < 1e-12
    for k in range(40, 80):  # the boom creeps 0.01 rad per period the model does not expect
        q = q + np.array([0.01, 0.0])
        out = c.update(Reference.at_rest(q), measurement(k * T, q), T)
        notes += out.notes
    assert len([n for n in notes if "residual boom" in n]) == 1
    assert not [n for n in notes if "residual arm" in n]


def test_set_model_checks_and_keeps_the_previous_model() -> None:
    model = ChainModel()
    c = hybrid(model)
    other = ChainModel()
    other.joints = ("arm", "boom")
    with pytest.raises(ModelMismatchError, match="joints"):
        c.set_model(other)
    bad = ChainModel()
    bad.meta["inputs"]["boom"] = ["boom.u[k]"]
    with pytest.raises(ModelMismatchError, match="u\\[k\\]"):
        c.set_model(bad)
    assert c.model is model
    new = ChainModel()
    c.set_model(new)
    assert c.model is new


def test_config_needs_a_model_and_reads_the_gains() -> None:
    section = {"kind": "hybrid", "kp": 5.0, "k1": {"boom": 1.5, "arm": 2.5}, "k2": 2, "k3": 3}
    with pytest.raises(ConfigError, match="needs the RevNM model"):
        controller_from_config(section, MACHINE)
    c = controller_from_config(section, MACHINE, model=ChainModel())
    assert isinstance(c, HybridController)
    np.testing.assert_allclose(c.backstepping.k1, [1.5, 2.5])
    np.testing.assert_allclose(c.scale, [0.0, 0.0])  # no dead-zone inverse unless asked
    assert c.limits.h_source == "reference"  # the default form (module docstring)
    np.testing.assert_allclose(c.backstepping.k3, [3.0, 3.0])
    default = controller_from_config({"kind": "hybrid"}, MACHINE, model=ChainModel())
    np.testing.assert_allclose(default.backstepping.k1, [0.7, 0.7])
    with pytest.raises(ConfigError, match="k1"):
        controller_from_config(dict(section, k1=0.4), MACHINE, model=ChainModel())
    with pytest.raises(ConfigError, match=r"gain_x"):
        controller_from_config(dict(section, gain_x=1), MACHINE, model=ChainModel())


def test_preview_feeds_the_model_the_reference_ahead_and_leaves_the_pd_alone() -> None:
    """preview > 0: the reference form's h is the reference `preview` s later (Taylor step);
    the PD still answers the error to the reference now."""
    model = ChainModel()
    c = hybrid(model, kp=1.0, h_source="reference", preview=0.1)
    for k in range(12):
        ref = reference(k * T)
        out = c.update(ref, measurement(k * T, ref.q), T)
    ahead = reference(11 * T + 0.1)
    np.testing.assert_allclose(model.calls[-1][0][0], ahead.q[0], atol=2e-6)  # 4th order
    assert out.components["proportional"] == pytest.approx(np.zeros(2), abs=1e-12)
    no_preview = controller_from_config({"kind": "hybrid"}, MACHINE, model=ChainModel())
    assert no_preview.limits.preview == 0.0
    with pytest.raises(ConfigError, match="preview"):
        controller_from_config({"kind": "hybrid", "preview": 0.8}, MACHINE, model=ChainModel())
