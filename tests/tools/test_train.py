"""Training of the per-joint RevNMs: losses fall, determinism, checkpoints, eta evaluation."""

from __future__ import annotations

import json
from dataclasses import asdict

import numpy as np
import pytest
import torch

from revnm.machine import load_machine
from revnm_hil.plant import PlantParams
from revnm_tools.dataset import (
    DEFAULT_STATE_SET,
    Recording,
    StateSet,
    TrainingSet,
    build_training_set,
)
from revnm_tools.excitation import generate
from revnm_tools.revnm_model import JointRevNM, bidirectional_losses
from revnm_tools.train import (
    HISTORY_KEYS,
    default_jobs,
    evaluate_eta,
    load_checkpoint,
    main,
    one_period_changes,
    plot_losses,
    save_checkpoint,
    train,
)

SETTINGS = dict(epochs=8, batch_size=256, lr=2e-3, patience=20, progress=False)


@pytest.fixture(scope="module")
def training_set() -> TrainingSet:
    params = PlantParams.from_machine(load_machine())
    recs = Recording.from_excitation(generate(params, 12, 8.0, seed=5))
    # every kind of channel (pressures, pump, past commands): the fastest to learn on 12 runs
    full = StateSet(own_lags=1, pressures="own", pump=True, command_lags=2)
    return build_training_set(recs, seed=0, form="discrete", state_set=full)


@pytest.fixture(scope="module")
def result(training_set):
    return train(training_set, seed=3, **SETTINGS)


def test_training_reduces_both_losses(result, training_set) -> None:
    assert set(result.models) == set(training_set.joints)
    for joint in training_set.joints:
        h = result.history[joint]
        assert set(h) == set(HISTORY_KEYS) and all(len(v) == 8 for v in h.values())
        for key in ("train_loss_y", "train_loss_x"):
            assert h[key][-1] < 0.7 * h[key][0], (joint, key, h[key])
        # the validation split is one run: its best epoch against an untrained model
        val = _tensors(training_set, "validation", joint)
        torch.manual_seed(0)
        untrained = JointRevNM(val["h"].shape[1], 1.0)
        with torch.no_grad():
            y0, x0 = (float(v) for v in _val_losses(untrained, val))
        assert h["val_loss_y"][result.best_epoch[joint]] < 0.5 * y0
        assert h["val_loss_x"][result.best_epoch[joint]] < 0.5 * x0
        assert result.best_val_loss(joint) == min(
            y + x for y, x in zip(h["val_loss_y"], h["val_loss_x"], strict=True)
        )


def test_training_is_deterministic_for_a_seed(result, training_set) -> None:
    again = train(training_set, seed=3, **SETTINGS)
    assert again.history == result.history
    for joint in training_set.joints:
        for a, b in zip(
            result.models[joint].state_dict().values(),
            again.models[joint].state_dict().values(),
            strict=True,
        ):
            assert torch.equal(a, b)


def test_early_stopping_restores_the_best_weights(training_set) -> None:
    r = train(training_set, seed=1, epochs=50, batch_size=256, lr=0.05, patience=1, progress=False)
    for joint in training_set.joints:
        h = r.history[joint]
        assert r.stopped[joint] == "patience" and len(h["val_loss_y"]) < 50
        assert r.best_epoch[joint] == len(h["val_loss_y"]) - 2
        val = {
            k: torch.as_tensor(v, dtype=torch.float32)
            for k, v in training_set.normalised("validation", joint).items()
        }
        with torch.no_grad():
            y, x = (float(v) for v in _val_losses(r.models[joint], val))
        assert y + x == pytest.approx(r.best_val_loss(joint), rel=1e-4)


def _tensors(training_set, split, joint):
    norm = training_set.normalised(split, joint)
    return {k: torch.as_tensor(v, dtype=torch.float32) for k, v in norm.items()}


def _val_losses(model, d):
    dx = d["dx"]
    return bidirectional_losses(
        model, d["h"], d["x"][:, 1], d["x"][:, 2], d["u"], (dx[:, 0], dx[:, 1], dx[:, 2])
    )


def test_checkpoint_round_trip(result, training_set, tmp_path) -> None:
    path = tmp_path / "model.pt"
    save_checkpoint(result, path)
    loaded = load_checkpoint(path)
    assert loaded.content_hash == training_set.content_hash
    assert loaded.meta == training_set.meta and loaded.config == result.config
    assert loaded.history == result.history and loaded.best_epoch == result.best_epoch
    assert loaded.normaliser.to_dict() == training_set.normaliser.to_dict()
    for joint in training_set.joints:
        for a, b in zip(
            result.models[joint].state_dict().values(),
            loaded.models[joint].state_dict().values(),
            strict=True,
        ):
            assert torch.equal(a, b)
    a = evaluate_eta(result.models, training_set, "test")
    b = evaluate_eta(loaded.models, training_set, "test")
    assert {j: r.eta for j, r in a.items()} == {j: r.eta for j, r in b.items()}


def test_eta_of_trained_model_is_sane_and_uses_the_angle_change(result, training_set) -> None:
    etas = evaluate_eta(result.models, training_set, "test", min_change=7e-4)
    for joint, r in etas.items():
        assert 0.0 <= r.eta <= 1.0 and r.used > 0
        dx_hat, dx = one_period_changes(result.models[joint], training_set, "test", joint)
        # the change of the zero-phase filtered angle: the raw angle's change minus its noise
        # and 1.75e-4 rad quanta (about 12 % RMS of the change on these short runs)
        x1 = training_set.data["test"][joint]["x"][:, 0]
        run = training_set.data["test"][joint]["run"]
        same = run[1:] == run[:-1]
        raw = (x1[1:] - x1[:-1])[same]
        assert np.sqrt(np.mean((dx[:-1][same] - raw) ** 2)) < 0.25 * np.sqrt(np.mean(raw**2))
        assert np.isfinite(dx_hat).all()


def test_loss_png(result, tmp_path) -> None:
    plot_losses(result.history, tmp_path / "loss.png")
    assert (tmp_path / "loss.png").stat().st_size > 1000


def test_cli_writes_checkpoint_report_and_pngs(tmp_path) -> None:
    out = tmp_path / "m"
    main(["--runs", "6", "--duration", "5", "--epochs", "2", "--quiet", "--out", str(out)])
    rep = json.loads(out.with_suffix(".json").read_text())
    assert set(rep["eta_test"]) == {"boom", "arm"}
    assert rep["form"] == "discrete" and rep["wall_seconds"]["train"] > 0
    assert rep["state_set"] == asdict(DEFAULT_STATE_SET)  # the CLI's default is the shipped set
    # the CLI's recipe (revnm_tools.fitting): preconditioned, cosine, joints side by side
    config = rep["config"]
    assert config["schedule"] == "cosine" and config["precondition"]
    assert config["jobs"] == default_jobs(2)
    assert config["batch_size"] == 2048 and rep["train_steps"]["boom"] > 0
    assert all(0.0 <= rep["val_eta_at_best"][j] <= 1.0 for j in ("boom", "arm"))
    ckpt = load_checkpoint(out.with_suffix(".pt"))
    assert ckpt.content_hash == rep["content_hash"]
    # emulated data: eta's threshold from the emulator's own angle sensors (the bench
    # default, as before), the machine recorded for the export
    machine = load_machine()
    quantum = machine.plant.sensors.angle_quantum
    assert rep["angle_resolution"] == {"boom": quantum, "arm": quantum}
    assert rep["eta_test"]["boom"]["min_change"] == pytest.approx(4 * quantum)
    assert ckpt.machine["digest"] == machine.digest and ckpt.report["eta"] == {
        j: r["eta"] for j, r in rep["eta_test"].items()
    }
    assert ckpt.report["data_hours"] == pytest.approx(6 * 5.0 / 3600)
    for png in (".losses.png", ".eta.png", ".prediction.png"):
        assert out.with_suffix(png).stat().st_size > 1000
    assert set(rep["eta_test_by_horizon"]) == {
        "1 periods",
        "2 periods",
        "5 periods",
        "10 periods",
        "20 periods",
    }
