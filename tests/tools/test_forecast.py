"""Multi-period forecasts with the forward model: one period is the one-period prediction,
nothing measured after the start enters, and eta over a horizon is computed from them."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from revnm.machine import load_machine
from revnm_hil.plant import PlantParams
from revnm_tools.dataset import Recording, StateSet, TrainingSet, build_training_set
from revnm_tools.excitation import generate
from revnm_tools.forecast import evaluate_eta_horizons, forecast_changes
from revnm_tools.train import one_period_changes, train


@pytest.fixture(scope="module")
def recordings() -> list[Recording]:
    params = PlantParams.from_machine(load_machine())
    return Recording.from_excitation(generate(params, 10, 6.0, seed=7))


@pytest.fixture(scope="module", params=["motion", "full"])
def case(request, recordings) -> tuple[TrainingSet, dict]:
    # the default motion set, and one with every channel kind (pressures and pump are held
    # at the start, past commands are the recorded ones)
    state_set = (
        StateSet()
        if request.param == "motion"
        else StateSet(own_lags=1, pressures="own", pump=True, command_lags=2)
    )
    ts = build_training_set(recordings, seed=0, form="discrete", state_set=state_set)
    result = train(ts, seed=1, epochs=3, batch_size=256, lr=2e-3, patience=20, progress=False)
    return ts, result.models


def test_one_period_forecast_is_the_one_period_prediction(case, recordings) -> None:
    ts, models = case
    f = forecast_changes(models, ts, recordings, 1)
    rows = ts.data["test"][ts.joints[0]]
    assert len(f.k0) == len(rows["k"])  # every row has itself one period ahead
    order = np.lexsort((rows["k"], rows["run"]))
    assert (f.unit == rows["run"][order]).all() and (f.k0 == rows["k"][order]).all()
    for joint in ts.joints:
        dx_hat, dx = one_period_changes(models[joint], ts, "test", joint)
        np.testing.assert_allclose(f.dq_hat[joint], dx_hat[order], rtol=0, atol=1e-6)
        np.testing.assert_allclose(f.dq[joint], dx[order], rtol=0, atol=1e-6)


def test_a_forecast_reads_no_measurement_after_its_start(case, recordings) -> None:
    ts, models = case
    horizon, cut = 10, 60
    # every angle and pressure after sample `cut` replaced by nonsense; commands untouched
    changed = []
    for r in recordings:
        q, p = r.q.copy(), r.pressures.copy()
        q[cut + 1 :] += 0.3
        p[cut + 1 :] *= 0.2
        changed.append(dataclasses.replace(r, q=q, pressures=p))
    a = forecast_changes(models, ts, recordings, horizon)
    b = forecast_changes(models, ts, changed, horizon)
    before = a.k0 <= cut
    assert before.any() and (~before).any()
    for joint in ts.joints:
        np.testing.assert_array_equal(a.dq_hat[joint][before], b.dq_hat[joint][before])
        assert not np.allclose(a.dq_hat[joint][~before], b.dq_hat[joint][~before])
    # ... but the commands over the horizon are its input signal
    u = [dataclasses.replace(r, u_applied=-r.u_applied) for r in recordings]
    c = forecast_changes(models, ts, u, horizon)
    for joint in ts.joints:
        assert not np.allclose(a.dq_hat[joint], c.dq_hat[joint])


def test_forecasts_span_the_horizon_within_one_unit(case, recordings) -> None:
    ts, models = case
    f = forecast_changes(models, ts, recordings, 20)
    rows = ts.data["test"][ts.joints[0]]
    for unit in np.unique(f.unit):
        ks = rows["k"][rows["run"] == unit]
        starts = f.k0[f.unit == unit]
        assert starts.max() + 19 <= ks.max() and starts.min() >= ks.min()
    with pytest.raises(ValueError, match="horizon"):
        forecast_changes(models, ts, recordings, 0)
    with pytest.raises(KeyError, match="no recording"):
        forecast_changes(models, ts, recordings[:1], 5)


def test_eta_over_horizons(case, recordings) -> None:
    ts, models = case
    etas = evaluate_eta_horizons(models, ts, recordings, [1, 5], min_change=7e-4)
    assert set(etas) == {1, 5}
    for by_joint in etas.values():
        assert set(by_joint) == set(ts.joints)
        for r in by_joint.values():
            assert 0.0 <= r.eta <= 1.0 and r.used > 0
    # fewer changes are below the threshold over five periods than over one
    for joint in ts.joints:
        share = {
            h: etas[h][joint].excluded / (etas[h][joint].used + etas[h][joint].excluded)
            for h in etas
        }
        assert share[5] < share[1]
