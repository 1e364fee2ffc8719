"""The training loop (revnm_tools.fitting): the cosine schedule fitted to the run, the joints in
worker processes bit for bit as one after the other, a time budget that ends the decay."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import torch

from revnm.machine import load_machine
from revnm_hil.plant import PlantParams
from revnm_tools.dataset import Recording, StateSet, TrainingSet, build_training_set
from revnm_tools.excitation import generate
from revnm_tools.fitting import (
    ARRAYS,
    FitSettings,
    JointTask,
    cosine_factor,
    fit_joint,
    preconditioned,
)
from revnm_tools.revnm_model import JointRevNM, Preconditioned, bidirectional_losses
from revnm_tools.train import TrainConfig, load_checkpoint, save_checkpoint, train


@pytest.fixture(scope="module")
def training_set() -> TrainingSet:
    params = PlantParams.from_machine(load_machine())
    recs = Recording.from_excitation(generate(params, 10, 6.0, seed=7))
    return build_training_set(
        recs, seed=0, form="discrete", state_set=StateSet(own_lags=1, pressures="own")
    )


def _task(ts: TrainingSet, settings: FitSettings, **bounds) -> JointTask:
    arrays = [
        {k: np.asarray(ts.normalised(s, "boom")[k], dtype=np.float32) for k in ARRAYS}
        for s in ("train", "validation")
    ]
    return JointTask(
        "boom", 0, arrays[0], arrays[1], arrays[0]["h"].shape[1], None, settings, **bounds
    )


def test_cosine_factor_warms_up_then_decays_to_the_final_lr() -> None:
    assert cosine_factor(0.0, 0.1, 0.02) == pytest.approx(0.1)
    assert cosine_factor(0.1, 0.1, 0.02) == pytest.approx(1.0)
    assert cosine_factor(1.0, 0.1, 0.02) == pytest.approx(0.02)
    assert cosine_factor(2.0, 0.1, 0.02) == pytest.approx(0.02)  # past the end: stays there
    ramp = [cosine_factor(p, 0.1, 0.02) for p in np.linspace(0.0, 0.1, 11)]
    decay = [cosine_factor(p, 0.1, 0.02) for p in np.linspace(0.1, 1.0, 50)]
    assert all(np.diff(ramp) > 0) and all(np.diff(decay) < 0)
    assert cosine_factor(0.55, 0.1, 0.02) == pytest.approx(0.02 + 0.98 * 0.5)  # the midpoint


def test_the_epoch_bound_run_ends_its_decay_at_the_last_epoch(training_set) -> None:
    settings = FitSettings(seed=2, epochs=4, batch_size=128, lr=4e-3, patience=100)
    fit = fit_joint(_task(training_set, settings))
    assert fit.stopped == "epochs" and len(fit.history["val_loss_y"]) == 4
    per_epoch = math.ceil(len(training_set.data["train"]["boom"]["u"]) / 128)
    assert fit.steps == 4 * per_epoch
    # the last step's lr: the cosine at (steps - 1) / steps of the run, close to the final lr
    last = 4e-3 * cosine_factor((fit.steps - 1) / fit.steps, 0.05, 0.02)
    assert fit.lr[-1] == pytest.approx(last) and fit.lr[-1] < 0.03 * 4e-3
    assert all(np.diff(fit.lr) < 0)  # the warm-up is over within the first epoch


def test_joints_in_worker_processes_train_bit_for_bit_as_in_one(training_set) -> None:
    settings = dict(
        seed=4, epochs=3, batch_size=256, lr=3e-3, patience=100, progress=False,
        schedule="cosine",
    )  # fmt: skip
    alone = train(training_set, jobs=1, **settings)
    side_by_side = train(training_set, jobs=2, **settings)
    assert side_by_side.config.jobs == 2 and alone.config.jobs == 1
    assert side_by_side.history == alone.history and side_by_side.steps == alone.steps
    for joint in training_set.joints:
        for a, b in zip(
            alone.models[joint].state_dict().values(),
            side_by_side.models[joint].state_dict().values(),
            strict=True,
        ):
            assert torch.equal(a, b)


def test_a_time_budget_ends_the_run_with_the_decay_completed(training_set) -> None:
    """The schedule's progress is the time used: however many steps fit into the budget,
    the run stops at its end with the lr decayed (not cut off at a high lr)."""
    settings = FitSettings(seed=1, epochs=1_000_000, batch_size=64, lr=5e-3, patience=10**6)
    fit = fit_joint(_task(training_set, settings, budget=3.0))
    assert fit.stopped == "time" and fit.steps > 10
    assert fit.lr[-1] < 0.5 * 5e-3  # past the middle of the decay at the last step
    assert fit.history["val_loss_y"][fit.best_epoch] < fit.history["val_loss_y"][0]


def test_a_deadline_already_passed_still_gives_one_step_and_a_model(training_set) -> None:
    settings = FitSettings(seed=1, epochs=50, batch_size=64, lr=5e-3)
    fit = fit_joint(_task(training_set, settings, deadline=time.monotonic() - 5.0))
    assert fit.stopped == "time" and fit.steps == 1 and len(fit.history["val_loss_x"]) == 1
    assert set(fit.state_dict) and fit.best_epoch == 0


def test_unknown_schedule_is_refused(training_set) -> None:
    with pytest.raises(ValueError, match="schedule"):
        fit_joint(_task(training_set, FitSettings(schedule="step")))


def test_checkpoint_keeps_the_schedule_and_an_old_one_reads_as_plateau(
    training_set, tmp_path
) -> None:
    r = train(
        training_set, seed=0, epochs=1, batch_size=512, progress=False, schedule="cosine", jobs=1
    )
    save_checkpoint(r, tmp_path / "m.pt")
    assert load_checkpoint(tmp_path / "m.pt").config == r.config
    payload = torch.load(tmp_path / "m.pt", weights_only=True)
    for key in ("schedule", "warmup", "final_lr", "jobs"):  # a checkpoint of before them
        del payload["config"][key]
    torch.save(payload, tmp_path / "old.pt")
    old = load_checkpoint(tmp_path / "old.pt").config
    assert old.schedule == "plateau" and old == TrainConfig(**payload["config"])


def test_preconditioned_training_folds_into_a_plain_model_with_the_same_terms() -> None:
    """The affine maps of revnm_model.Preconditioned end in the first and last layers: the
    same terms (float32 rounding), the columns a term does not read still zero, eq 15 still
    the exact inverse of eq 14."""
    torch.manual_seed(0)
    columns = {"t1": list(range(7)), "t2": [0, 1, 2], "t3": [0, 1, 2], "s": [0, 1, 2]}
    g = torch.Generator().manual_seed(3)
    d = {
        "h": 0.4 + 0.2 * torch.rand(2000, 7, generator=g),
        "x": torch.rand(2000, 3, generator=g),
        "dx": 0.1 * torch.rand(2000, 3, generator=g),
        "u": torch.rand(2000, generator=g),
    }
    wrapped = preconditioned(JointRevNM(7, 1.0, columns), d)
    assert torch.allclose(wrapped.h_scale, d["h"].std(dim=0), rtol=1e-5)
    opt = torch.optim.Adam(wrapped.parameters(), lr=1e-2)
    for _ in range(30):
        dx = d["dx"]
        loss_y, loss_x = bidirectional_losses(
            wrapped, d["h"], d["x"][:, 1], d["x"][:, 2], d["u"], (dx[:, 0], dx[:, 1], dx[:, 2])
        )
        opt.zero_grad()
        (loss_y + loss_x).backward()
        opt.step()
    plain = wrapped.fold()
    assert isinstance(plain, JointRevNM) and not isinstance(plain, Preconditioned)
    with torch.no_grad():
        for a, b in zip(wrapped.terms(d["h"]), plain.terms(d["h"]), strict=True):
            assert torch.max(torch.abs(a - b)).item() < 1e-5
        for term in ("t2", "t3", "s"):
            assert torch.all(getattr(plain, term)[0].weight[:, 3:] == 0)
        x2, x3, u = plain.inverse(d["h"], *d["dx"].unbind(1))
        again = plain(d["h"], x2, x3, u)
    for got, wanted in zip(again, d["dx"].unbind(1), strict=True):
        assert torch.max(torch.abs(got - wanted)).item() <= 1e-5


def test_preconditioned_refuses_a_zero_scale() -> None:
    with pytest.raises(ValueError, match="scales"):
        Preconditioned(JointRevNM(2), torch.zeros(2), torch.zeros(2), torch.zeros(3), torch.ones(3))
