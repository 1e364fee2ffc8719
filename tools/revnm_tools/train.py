"""Training of the per-joint RevNMs (issue 5, "Model"; paper, "Training").

One :class:`~revnm_tools.revnm_model.JointRevNM` per joint, trained on the normalised train
split with Adam on LossY + LossX (:func:`~revnm_tools.revnm_model.bidirectional_losses`: the
forward and the inverse direction from the same weights), mini-batches drawn by a seeded
permutation each epoch, the best weights on the validation split (LossY + LossX over the
whole split after every epoch) restored. The loop, its learning-rate schedules and where the
time goes: :mod:`revnm_tools.fitting`. The CLI's recipe: the model trained through the
standardising maps of :class:`~revnm_tools.revnm_model.Preconditioned` (folded back into its
weights: the exported model and its inputs are the same), a cosine schedule fitted to the
time budget, batches of 2048 at lr 1e-2, the joints side by side in single-threaded worker
processes (``--jobs``, one per core), the validation eta recorded per epoch (history
``val_eta``). ``--no-precondition --schedule plateau --batch-size 512 --lr 1e-3 --jobs 1``
is the earlier recipe (lr halved on a plateau, early stopping after ``--patience``).

Deterministic from ``seed`` without a time budget: ``torch.manual_seed`` and a seeded
generator for the batch order per joint, a fixed number of CPU threads per worker
(``threads``, default 1); the same data, seed and settings give the same weights bit for bit
on the same machine and torch build, in worker processes or not.

Checkpoints (:func:`save_checkpoint`, a ``.pt`` file loadable with ``weights_only=True``):
the state dicts, the feature count and clamp per joint, the training set's meta, normaliser
and content hash, the training configuration and the loss history.

CLI (``tools/train.py``): the data are either recorded closed-loop telemetry
(``--telemetry DIR --machine FILE``: :func:`revnm_tools.collect.load_collection`, cut into
blocks of ``--block-seconds`` for the split) or, on the bench, emulated excitation runs
(:mod:`revnm_tools.excitation`, ``--runs``/``--duration``, default machine excavator-39t).
It builds the training set (default ``--form discrete``, the default :class:`StateSet`, the
machine's command directions), trains and writes ``<out>.pt``, ``<out>.losses.png``,
``<out>.eta.png``, ``<out>.prediction.png`` (the forecast against the actual angle change on
a held-out unit, like the paper's Fig. "prediction") and ``<out>.json`` (eta per joint on the
held-out test units, also at other small-|dx| thresholds and over forecast horizons of 1-20
periods, and the wall times). ``--ceiling`` also computes the predictability reference
(:mod:`revnm_tools.eta_ceiling`) on the same data, split and threshold.

eta's small-|dx| threshold is ``--quanta`` times the angle sensors' resolution per joint
(:func:`angle_resolution`): from ``--angle-resolution``, else the commissioning file
(``--commissioning``, :func:`revnm.control.derived.derive_defaults`), else, for emulated
data only, the emulator's own sensor quantum; telemetry needs one of the first two.

The checkpoint records the machine (:mod:`revnm_tools.provenance`) and a ``report`` the
exporter writes into the model's metadata (:mod:`revnm_tools.export`): ``eta`` and
``eta_ceiling`` ({joint: value} on the test units), ``eta_min_change`` ({joint: rad}),
``data_hours``, ``training_set_hash``, ``angle_resolution`` and where it came from.

Measured on the 2-core workstation (torch 2.13 CPU, 2 threads), 2026-12-15, the shipped
recipe (``scripts/train_default_model.sh``: ``--runs 2000 --duration 18 --seed 1
--time-budget 480``; 10 simulated hours, :data:`revnm_tools.dataset.DEFAULT_STATE_SET`,
targets at 2.5 Hz, discrete form): 6 s generation, 3 s training set, 480 s training (boom 35
epochs, arm 39, both stopped by the budget), eta on the test runs with |dx| below 4 quanta
excluded: **boom 0.851, arm 0.822** against the measured angle change (0.748 / 0.767 against
the emulator's noise-free angle, which keeps the 2-6 Hz hydraulic motion the 2.5 Hz target
leaves out); at 8 quanta 0.891 / 0.857. The paper reports 0.95 / 0.90; the issue's goal of
0.97 is not met. The motion set alone (every term on the same 12 columns, ``--t1-lags 0``,
the previous default) gives 0.673 / 0.675; T1 with pressures and pump as well
(``--t1-pressures all --t1-pump``) 0.891 / 0.863, but its measured pressures reach the hybrid
controller's feedforward through T1: simulation circle 2.6 / 4.9 cm path / trajectory RMSE
against 1.1 / 2.2 with the same gains (``tools/evaluate.py``), so it is not the default.

Where the rest goes, measured rather than argued:
  * The target is not the limit. A predictor that knew the true (noise-free, equally
    filtered) change scores 0.977 / 0.981 against the measured target: its noise costs 2 %.
  * Causal information is. The best causal predictor found on the same data, split, target
    and threshold, a generic 3 x 256 MLP on every channel the cab sends with 12 periods of
    history (angles, rates, accelerations, all pressures, pump, both joints' past commands:
    :mod:`revnm_tools.eta_ceiling`, ``tools/eta_ceiling.py --runs 2000 --duration 18 --seed 1
    --time-budget 420``), reaches 0.934 / 0.913 in 7 minutes: about the paper's figures, and
    short of 0.97. A linear regression on 12 periods of raw angles and commands gives
    0.75 / 0.74 (0.81 / 0.76 with noise-free angles).
  * The state set trades prediction for the inverse the hybrid controller needs: past
    commands or pressures in T3 and S make the inverse incremental, u_k = u_k-1 + a
    correction, and the loop chatter (:class:`revnm_tools.dataset.StateSet`); pressures in
    T1 close a loop through the hydraulics (above).
  * Longer horizons do not help: forecasts over 2-20 periods (:mod:`revnm_tools.forecast`,
    the model's integrator chain rolled with the recorded commands) score 0.53-0.77, since
    the predicted x3 drifts; the forward model is a one-period observer, not a simulator.
The first version's 0.98 had zero-phase filtered inputs (a look at samples k+1, k+2).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
import torch

from revnm.control import joint_directions
from revnm.kinematics import Kinematics
from revnm.machine import DEFAULT_MACHINE, MachineDescription, load_machine
from revnm_hil.plant import PlantParams
from revnm_tools.collect import MANIFEST, load_collection
from revnm_tools.dataset import (
    Normaliser,
    Preprocessing,
    Recording,
    StateSet,
    TrainingSet,
    build_training_set,
)
from revnm_tools.excitation import ExcitationRuns, generate
from revnm_tools.fitting import (
    ARRAYS,
    HISTORY_KEYS,  # noqa: F401 (re-exported: the history keys)
    SCHEDULES,
    EtaReference,
    FitSettings,
    JointTask,
    fit_joints,
)
from revnm_tools.forecast import forecast_changes, forecast_eta, plot_forecast
from revnm_tools.metrics import (
    EtaResult,
    default_min_change,
    plot_eta_histograms,
    prediction_accuracy,
)
from revnm_tools.provenance import machine_record
from revnm_tools.revnm_model import JointRevNM

matplotlib.use("Agg")
import matplotlib.pyplot as plt

try:
    from tqdm import tqdm
except ImportError:  # optional: a plain stderr line instead
    tqdm = None

CHECKPOINT_VERSION = 1
HORIZONS = (1, 2, 5, 10, 20)
"""Forecast horizons of the report's eta (periods of 50 ms: up to 1 s)."""
DEFAULT_EPOCHS = 200
"""Epochs per joint of the CLI without a time budget."""
UNBOUNDED_EPOCHS = 1_000_000
"""Epochs (and patience) that never end a run: the time budget or the schedule does."""
DEFAULT_BATCH_SIZE = 2048
DEFAULT_LR = 1e-2
"""The CLI's recipe with the cosine schedule (:mod:`revnm_tools.fitting`): batches of 2048
rows (a step of 512 costs 10 ms of one core, of 2048 16 ms: 2.5 times the rows per second)
at lr 1e-2 reach a lower validation loss than at 1e-3 or 3e-3 (excavator-22t telemetry,
60 epochs of the plain model, boom / arm: 2.66 / 3.43e-3 against 3.15 / 3.98e-3 at 1e-3;
40 epochs preconditioned: 2.00 / 2.57e-3 against 2.17 / 2.80e-3 at 3e-3)."""
END_RESERVE = 10.0
"""s of a time budget (at most 2 % of it) left for the end: the last validation, the
models handed back by the worker processes and their exit (9.6 s on the 2-core computer at a
load of 10, 2026-12-17), so that the training's wall time stays within the budget."""
TELEMETRY_BLOCK_SECONDS = 60.0
"""s: telemetry segments are cut into blocks this long, split independently (long sessions
would otherwise put all held-out data into one or two sessions)."""


@dataclass(frozen=True)
class TrainConfig:
    """The training's settings (:func:`train`; the loop and the schedules:
    :mod:`revnm_tools.fitting`)."""

    seed: int = 0
    epochs: int = 100
    batch_size: int = 512
    lr: float = 1e-3
    patience: int = 10
    clamp: float = 1.0
    time_budget: float | None = None  #: s of wall time for all joints together
    lr_plateau: int | None = 3  #: "plateau": halve lr after this many epochs without a best
    threads: int = 1  #: per worker
    device: str = "cpu"
    schedule: str = "plateau"  #: "cosine" or "plateau" (checkpoints before it: "plateau")
    warmup: float = 0.05  #: "cosine": fraction of the run
    final_lr: float = 0.02  #: "cosine": the last lr over lr
    jobs: int = 1  #: joints trained side by side in worker processes
    select: str = "loss"  #: the epoch kept: best validation "loss" or "eta"
    precondition: bool = False  #: trained through revnm_model.Preconditioned


@dataclass
class TrainResult:
    """``models[joint]`` (best weights, eval mode); ``history[joint][key]`` per epoch for
    ``HISTORY_KEYS`` (mean over the epoch's batches for train, the whole split for val);
    ``best_epoch[joint]`` (0-based); ``stopped[joint]``: "epochs", "patience" or "time";
    ``seconds[joint]``: wall time of training; ``steps[joint]``: optimiser steps."""

    models: dict[str, JointRevNM]
    history: dict[str, dict[str, list[float]]]
    best_epoch: dict[str, int]
    stopped: dict[str, str]
    seconds: dict[str, float]
    config: TrainConfig
    meta: dict[str, Any] = field(default_factory=dict)
    normaliser: Normaliser | None = None
    content_hash: str = ""
    machine: dict[str, str] | None = None  #: :func:`revnm_tools.provenance.machine_record`
    report: dict[str, Any] = field(default_factory=dict)  #: for the export (module docstring)
    steps: dict[str, int] = field(default_factory=dict)

    def best_val_loss(self, joint: str) -> float:
        h, e = self.history[joint], self.best_epoch[joint]
        return h["val_loss_y"][e] + h["val_loss_x"][e]


class _Progress:
    """tqdm when installed, else one self-overwriting stderr line."""

    def __init__(self, total: int | None, desc: str, enabled: bool, position: int = 0) -> None:
        self.enabled, self.total, self.desc, self.n = enabled, total, desc, 0
        self.bar = None
        if enabled and tqdm is not None:
            self.bar = tqdm(total=total, desc=desc, unit="epoch", position=position)

    def update(self, text: str) -> None:
        self.n += 1
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.set_postfix_str(text)
            self.bar.update(1)
        else:
            of = "" if self.total is None else f"/{self.total}"
            print(f"\r{self.desc}: epoch {self.n}{of} {text}   ", end="", file=sys.stderr)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        elif self.enabled:
            print(file=sys.stderr)


def _tensors(ts: TrainingSet, split: str, joint: str, device: str) -> dict[str, torch.Tensor]:
    d = ts.normalised(split, joint)
    return {
        n: torch.as_tensor(d[n], dtype=torch.float32, device=device) for n in ("h", "u", "x", "dx")
    }


def _eta_reference(ts: TrainingSet, joint: str, min_change: float) -> EtaReference:
    """The validation split's dx1 for eta (as :func:`one_period_changes` judges the test
    split: the continuous form's dx1 is a rate, so its threshold is per second)."""
    lo, span = ts.normaliser.scale(f"{joint}.dx")
    scale = ts.period if ts.meta["form"] == "continuous" else 1.0
    dx1 = ts.data["validation"][joint]["dx"][:, 0].astype(np.float64)
    return EtaReference(dx1, float(lo[0]), float(span[0]), min_change / scale)


def default_jobs(joints: int) -> int:
    """Worker processes for ``joints`` joints: one per joint up to the CPU cores this process
    may use (:mod:`revnm_tools.fitting`: single-threaded workers side by side beat one
    multi-threaded process on a shared computer)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    return max(1, min(joints, cores))


def train(
    training_set: TrainingSet,
    *,
    seed: int = 0,
    epochs: int = 100,
    batch_size: int = 512,
    lr: float = 1e-3,
    patience: int = 10,
    clamp: float = 1.0,
    device: str = "cpu",
    progress: bool = True,
    time_budget: float | None = None,
    lr_plateau: int | None = 3,
    threads: int = 1,
    schedule: str = "plateau",
    warmup: float = 0.05,
    final_lr: float = 0.02,
    jobs: int | None = 1,
    select: str = "loss",
    precondition: bool = False,
    eta_min_change: float | Mapping[str, float] | None = None,
) -> TrainResult:
    """Train one JointRevNM per joint of ``training_set`` (module docstring; the loop and
    its schedules: :mod:`revnm_tools.fitting`).

    ``time_budget`` (s, optional) bounds the training wall time of all joints together:
    ``jobs`` joints run side by side in worker processes (None: :func:`default_jobs`), each
    round of them gets an even share of the budget, and no joint passes its end.
    ``schedule``: "cosine" (warm-up, then decay to ``final_lr`` * ``lr`` over the run, the
    run's length being ``epochs`` or the time share, whichever ends first) or "plateau"
    (``lr`` halved after ``lr_plateau`` epochs without a new best validation loss; None or 0:
    constant). ``threads``: torch threads per worker. ``device``: "cpu" only.
    ``eta_min_change`` (rad per period, one for all joints or per joint): also judge the
    validation split by eta after every epoch (history ``val_eta``), with that small-change
    threshold; ``select``: keep the epoch of the best validation "loss" or "eta" (which
    needs ``eta_min_change``): the model is judged by eta, the loss weighs large motions.
    """
    if device != "cpu":
        raise ValueError(f"device {device!r}: the trainer runs on the CPU only")
    jobs = default_jobs(len(training_set.joints)) if jobs is None else max(1, jobs)
    config = TrainConfig(
        seed=seed, epochs=epochs, batch_size=batch_size, lr=lr, patience=patience,
        clamp=clamp, time_budget=time_budget, lr_plateau=lr_plateau, threads=threads,
        device=device, schedule=schedule, warmup=warmup, final_lr=final_lr, jobs=jobs,
        select=select, precondition=precondition,
    )  # fmt: skip
    # the loop's settings are the config's fields of the same names (one source for both)
    settings = FitSettings(**{f.name: getattr(config, f.name) for f in fields(FitSettings)})
    joints = training_set.joints
    state_set = StateSet.from_dict(training_set.meta["state_set"])
    rounds = math.ceil(len(joints) / min(jobs, len(joints)))
    mc = None if eta_min_change is None else per_joint(eta_min_change, joints)
    end_reserve = 0.0 if time_budget is None else min(END_RESERVE, 0.02 * time_budget)
    start = time.monotonic()
    tasks = []
    for j, joint in enumerate(joints):
        tr, va = (training_set.normalised(s, joint) for s in ("train", "validation"))
        arrays = [{k: np.asarray(d[k], dtype=np.float32) for k in ARRAYS} for d in (tr, va)]
        task = JointTask(
            joint, j, arrays[0], arrays[1], arrays[0]["h"].shape[1],
            state_set.term_columns(joints, j), settings,
            budget=None if time_budget is None else time_budget / rounds,
            deadline=None if time_budget is None else start + time_budget - end_reserve,
            eta=None if mc is None else _eta_reference(training_set, joint, mc[joint]),
        )  # fmt: skip
        tasks.append(task)
    total = None if epochs >= UNBOUNDED_EPOCHS else epochs
    bars = {  # one line per joint: they may run side by side
        joint: _Progress(total, f"train {joint}", progress, j if jobs > 1 else 0)
        for j, joint in enumerate(joints)
    }
    fits = fit_joints(tasks, jobs, lambda joint, _, text: bars[joint].update(text))
    for bar in bars.values():
        bar.close()
    result = TrainResult(
        {}, {}, {}, {}, {}, config, dict(training_set.meta), training_set.normaliser,
        training_set.content_hash,
    )  # fmt: skip
    for task, fit in zip(tasks, fits, strict=True):
        model = JointRevNM(task.features, clamp, task.term_columns)
        model.load_state_dict(fit.state_dict)
        model.eval()
        result.models[fit.joint] = model
        result.history[fit.joint] = fit.history
        result.best_epoch[fit.joint] = fit.best_epoch
        result.stopped[fit.joint] = fit.stopped
        result.seconds[fit.joint] = fit.seconds
        result.steps[fit.joint] = fit.steps
    return result


# --------------------------------------------------------------------------- evaluation


@torch.no_grad()
def predict_dx(model: JointRevNM, ts: TrainingSet, split: str, joint: str) -> np.ndarray:
    """(N, 3) the forward model's dx (eq 14) on ``split`` in physical units."""
    d = _tensors(ts, split, joint, next(model.parameters()).device.type)
    model.eval()
    out = torch.stack(model(d["h"], d["x"][:, 1], d["x"][:, 2], d["u"]), dim=1)
    return ts.normaliser.inverse(f"{joint}.dx", out.cpu().double().numpy())


def one_period_changes(
    model: JointRevNM, ts: TrainingSet, split: str, joint: str
) -> tuple[np.ndarray, np.ndarray]:
    """(dx_hat, dx): predicted and actual one-period change of the joint angle, rad
    (discrete form: dx1 itself; continuous: period * dx1, see :mod:`revnm_tools.metrics`)."""
    dx_hat = predict_dx(model, ts, split, joint)[:, 0]
    dx = ts.data[split][joint]["dx"][:, 0].astype(np.float64)
    if ts.meta["form"] == "continuous":
        return dx_hat * ts.period, dx * ts.period
    return dx_hat, dx


def per_joint(value: float | Mapping[str, float], joints: Sequence[str]) -> dict[str, float]:
    """{joint: value}: a mapping checked to name every joint, or one number for all."""
    if isinstance(value, Mapping):
        missing = [j for j in joints if j not in value]
        if missing:
            raise ValueError(f"no value for joints {missing}")
        return {j: float(value[j]) for j in joints}
    return dict.fromkeys(joints, float(value))


def evaluate_eta(
    models: dict[str, JointRevNM],
    ts: TrainingSet,
    split: str = "test",
    min_change: float | Mapping[str, float] = 0.0,
) -> dict[str, EtaResult]:
    """eta per joint on ``split`` (one-step forward prediction of the angle change);
    ``min_change`` (rad per period) one for all joints or per joint."""
    mc = per_joint(min_change, ts.joints)
    return {
        joint: prediction_accuracy(*one_period_changes(models[joint], ts, split, joint), mc[joint])
        for joint in ts.joints
    }


def evaluate_eta_clean(
    models: dict[str, JointRevNM],
    ts: TrainingSet,
    q_clean: dict[str, np.ndarray],
    split: str = "test",
    min_change: float | Mapping[str, float] = 0.0,
) -> dict[str, EtaResult]:
    """eta per joint against the emulator's noise-free angle change (the paper's simulation
    study judged against exact simulator states). ``q_clean[run name]`` is that run's (P, J)
    noise-free angle (:attr:`ExcitationRuns.q_clean`); the prediction is the same as in
    :func:`evaluate_eta`, only the reference differs (it drops the sensor noise that the
    measured, filtered angle change still carries: about 0.8 of the angle noise std per
    period, 2.7e-4 rad for the boom, which caps eta on measured data well below 1)."""
    out = {}
    mc = per_joint(min_change, ts.joints)
    for j, joint in enumerate(ts.joints):
        dx_hat, _ = one_period_changes(models[joint], ts, split, joint)
        d = ts.data[split][joint]
        names = [ts.meta["runs"][r] for r in d["run"]]
        k = d["k"]
        dx = np.array(
            [q_clean[n][i + 1, j] - q_clean[n][i, j] for n, i in zip(names, k, strict=True)]
        )
        out[joint] = prediction_accuracy(dx_hat, dx, mc[joint])
    return out


# --------------------------------------------------------------------------- output


def plot_losses(history: dict[str, dict[str, list[float]]], path: str | Path) -> None:
    """LossX and LossY per epoch (train and validation, log scale), one panel per joint."""
    fig, axes = plt.subplots(1, len(history), figsize=(5 * len(history), 3.5), squeeze=False)
    for ax, (joint, h) in zip(axes[0], history.items(), strict=True):
        epochs = np.arange(1, len(h["train_loss_y"]) + 1)
        ax.semilogy(epochs, h["train_loss_y"], "C0-", label="LossY train")
        ax.semilogy(epochs, h["val_loss_y"], "C0--", label="LossY validation")
        ax.semilogy(epochs, h["train_loss_x"], "C1-", label="LossX train")
        ax.semilogy(epochs, h["val_loss_x"], "C1--", label="LossX validation")
        ax.set_title(joint)
        ax.set_xlabel("epoch")
        ax.set_ylabel("MSE (normalised)")
        ax.legend(fontsize=8)
        ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def save_checkpoint(result: TrainResult, path: str | Path) -> None:
    """Write the models and what is needed to use and trace them (module docstring)."""
    payload = {
        "version": CHECKPOINT_VERSION,
        "joints": list(result.models),
        "models": {
            j: {
                "features": m.features,
                "clamp": m.clamp,
                "term_columns": m.term_columns,
                "state_dict": m.state_dict(),
            }
            for j, m in result.models.items()
        },
        "config": asdict(result.config),
        "history": result.history,
        "best_epoch": result.best_epoch,
        "stopped": result.stopped,
        "seconds": result.seconds,
        "meta": result.meta,
        "normaliser": result.normaliser.to_dict() if result.normaliser is not None else None,
        "content_hash": result.content_hash,
        "machine": result.machine,
        "report": json.loads(json.dumps(result.report)),
    }
    torch.save(payload, path)


def load_checkpoint(path: str | Path, device: str = "cpu") -> TrainResult:
    """The :class:`TrainResult` of a checkpoint (models in eval mode)."""
    p = torch.load(path, map_location=device, weights_only=True)
    if p.get("version") != CHECKPOINT_VERSION:
        raise ValueError(
            f"{path}: checkpoint version {p.get('version')}, expected {CHECKPOINT_VERSION}"
        )
    models = {}
    for j in p["joints"]:
        m = JointRevNM(
            p["models"][j]["features"], p["models"][j]["clamp"], p["models"][j].get("term_columns")
        )
        m.load_state_dict(p["models"][j]["state_dict"])
        models[j] = m.to(device).eval()
    norm = Normaliser.from_dict(p["normaliser"]) if p["normaliser"] is not None else None
    return TrainResult(
        models,
        p["history"],
        p["best_epoch"],
        p["stopped"],
        p["seconds"],
        TrainConfig(**p["config"]),
        p["meta"],
        norm,
        p["content_hash"],
        p.get("machine"),
        dict(p.get("report") or {}),
    )


# --------------------------------------------------------------------------- CLI


def machine_training_set(
    recordings: list[Recording],
    machine: MachineDescription,
    *,
    seed: int,
    form: str,
    state_set: StateSet,
    preprocessing: Preprocessing,
    block_seconds: float | None = None,
    split: Mapping[str, Sequence[str]] | None = None,
) -> TrainingSet:
    """The training set of ``recordings`` of ``machine``: its command directions
    (:func:`revnm.control.joint_directions`), its joints and sampling period checked against
    the recordings' (ValueError naming both otherwise). With ``block_seconds`` (telemetry)
    validation and test get their fraction of the samples, not of the units (segments of
    any length); without (emulated runs of equal length), of the units, as always."""
    if not recordings:
        raise ValueError("no recordings")
    joints = recordings[0].joints
    if tuple(joints) != tuple(machine.joint_names):
        raise ValueError(
            f"the recordings' joints {list(joints)} are not those of machine "
            f"{machine.name!r} ({machine.source}): {list(machine.joint_names)}"
        )
    directions = joint_directions(Kinematics.from_machine(machine))
    ts = build_training_set(
        recordings,
        seed=seed,
        form=form,
        state_set=state_set,
        preprocessing=preprocessing,
        block_seconds=block_seconds,
        directions=dict(zip(machine.joint_names, directions.tolist(), strict=True)),
        split=split,
        split_by="units" if block_seconds is None else "samples",
    )
    if not math.isclose(ts.period, machine.sampling_period, rel_tol=0.01):
        raise ValueError(
            f"the recordings are sampled every {ts.period:g} s, machine {machine.name!r} "
            f"({machine.source}) every {machine.sampling_period:g} s: another machine's data?"
        )
    return ts


def excitation_training_set(
    runs: ExcitationRuns,
    machine: MachineDescription,
    *,
    seed: int,
    form: str,
    state_set: StateSet,
    preprocessing: Preprocessing,
) -> tuple[list[Recording], TrainingSet]:
    """The recordings of excitation runs and their training set, with the machine's command
    directions (what this CLI trains on; :mod:`revnm_tools.eta_ceiling` uses the same)."""
    recordings = Recording.from_excitation(runs, machine.joint_names)
    ts = machine_training_set(
        recordings, machine, seed=seed, form=form, state_set=state_set,
        preprocessing=preprocessing,
    )  # fmt: skip
    return recordings, ts


def parse_angle_resolution(text: str, joints: Sequence[str]) -> dict[str, float]:
    """``--angle-resolution``: ``1.75e-4`` (rad, every joint) or ``boom=1.75e-4,arm=2e-4``."""
    try:
        if "=" not in text:
            return per_joint(float(text), joints)
        items = [item.partition("=") for item in text.split(",")]
        return per_joint({k.strip(): float(v) for k, _, v in items}, joints)
    except ValueError as exc:
        raise ValueError(f"--angle-resolution {text!r}: {exc}") from None


def angle_resolution(
    machine: MachineDescription,
    *,
    override: Mapping[str, float] | None = None,
    commissioning: str | Path | None = None,
    emulated: bool = False,
) -> tuple[dict[str, float], str]:
    """The angle sensors' resolution per joint, rad, for eta's small-|dx| threshold, and
    where it came from: ``override`` (``--angle-resolution``), else the commissioning file's
    (:func:`revnm.control.derived.derive_defaults`), else for data the emulator generated
    (``emulated``) that emulator's own sensor quantum (``plant.sensors.angle_quantum``). Real
    telemetry without either is refused (ValueError): its resolution is measured
    (``revnm-identify``) or known, never assumed."""
    joints = machine.joint_names
    if override is not None:
        res, source = per_joint(override, joints), "--angle-resolution"
    elif commissioning is not None:
        try:
            from revnm.commissioning import load_commissioning  # noqa: PLC0415
            from revnm.control.derived import derive_defaults  # noqa: PLC0415
        except ImportError as exc:  # the commissioning API (issue 12) not in this tree
            raise ValueError(f"{commissioning}: cannot read commissioning files: {exc}") from None
        derived = derive_defaults(machine, load_commissioning(commissioning, machine))
        try:
            res = per_joint(derived.angle_resolution, joints)
        except ValueError as exc:
            raise ValueError(f"{commissioning}: angle resolution: {exc}") from None
        source = f"commissioning {commissioning}"
    elif emulated:
        quantum = machine.require_plant().sensors.angle_quantum
        res, source = per_joint(quantum, joints), f"emulated sensors of {machine.source}"
    else:
        raise ValueError(
            "eta needs the angle sensors' resolution of the recorded machine: pass "
            "--commissioning FILE (written by revnm-identify) or --angle-resolution RAD"
        )
    bad = {j: r for j, r in res.items() if not (math.isfinite(r) and r > 0.0)}
    if bad:
        raise ValueError(f"{source}: angle resolution must be > 0 rad, got {bad}")
    return res, source


def _state_set(a: argparse.Namespace) -> StateSet:
    return StateSet(
        own_lags=a.own_lags,
        other_lags=None if a.other_lags < 0 else a.other_lags,
        pressures=a.pressures,
        pump=a.pump,
        command_lags=a.command_lags,
        t1=None
        if a.t1_lags <= 0
        else StateSet(
            own_lags=a.t1_lags,
            other_lags=a.t1_lags,
            pressures=a.t1_pressures,
            pump=a.t1_pump,
            command_lags=a.t1_lags,
            other_commands=True,
        ),
    )


def add_data_arguments(ap: argparse.ArgumentParser) -> None:
    """The data options the training and the eta-ceiling CLIs share."""
    ap.add_argument(
        "--telemetry",
        type=Path,
        default=None,
        help="folder of recorded closed-loop telemetry (telemetry-*.csv, revnm-collect); "
        "without it, emulated excitation runs of the bench machine",
    )
    ap.add_argument(
        "--machine",
        default=None,
        help="machine description: shipped name or YAML path (required with --telemetry; "
        f"default for emulated data: {DEFAULT_MACHINE})",
    )
    ap.add_argument(
        "--commissioning",
        default=None,
        help="commissioning file (revnm-identify): the angle resolution for eta",
    )
    ap.add_argument(
        "--angle-resolution",
        default=None,
        help="rad, for eta instead of the commissioning file's: one value or boom=R,arm=R",
    )
    ap.add_argument(
        "--accept-machine-change",
        action="store_true",
        help="telemetry: train although the collection's manifest names another digest of "
        "the same machine (its description was corrected since)",
    )
    ap.add_argument(
        "--block-seconds",
        type=float,
        default=TELEMETRY_BLOCK_SECONDS,
        help="telemetry: s per block of the held-out split",
    )
    ap.add_argument("--runs", type=int, default=2000, help="emulated: excitation runs")
    ap.add_argument("--duration", type=float, default=18.0, help="emulated: s per run")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--quanta", type=float, default=4.0, help="eta: exclude |dx| < quanta*res")


@dataclass
class Data:
    """What the CLIs train and judge on: the machine, the recordings, the angle resolution
    and, for emulated runs, the runs themselves (their noise-free angles)."""

    machine: MachineDescription
    recordings: list[Recording]
    resolution: dict[str, float]
    resolution_source: str
    source: dict[str, Any]  #: the report's description of the data
    runs: ExcitationRuns | None = None


def check_collection_machine(
    folder: str | Path, machine: MachineDescription, accept_change: bool = False
) -> dict[str, str] | None:
    """The machine a collection's manifest (:data:`revnm_tools.collect.MANIFEST`, when there
    is one) names ({name, digest}); ValueError naming both when it is another machine, or
    the same name with another description digest (the description was edited since the
    collection) unless ``accept_change``."""
    path = Path(folder) / MANIFEST
    if not path.is_file():
        return None  # e.g. sessions run by hand from --write-configs: nothing to check against
    try:
        recorded = json.loads(path.read_text(encoding="utf-8"))["settings"]["machine"]
        name, digest = str(recorded["name"]), str(recorded["digest"])
    except (ValueError, KeyError, TypeError):
        raise ValueError(f"{path}: settings.machine: no name and digest") from None
    if digest == machine.digest or (accept_change and name == machine.name):
        return {"name": name, "digest": digest}
    hint = (
        " (the description changed since the collection: recollect, or pass "
        "--accept-machine-change if it is a correction of the same machine)"
        if name == machine.name
        else ""
    )
    raise ValueError(
        f"{path}: the telemetry was collected on machine {name!r} (digest {digest[:12]}...), "
        f"not {machine.name!r} ({machine.source}, digest {machine.digest[:12]}...){hint}"
    )


def load_data(a: argparse.Namespace, progress: bool = False) -> Data:
    """Machine, recordings and resolution from the shared options (:func:`add_data_arguments`).
    Bad input raises ValueError (or OSError) naming the file and the reason."""
    if a.telemetry is not None and a.machine is None:
        raise ValueError(
            "--telemetry needs --machine (the description of the machine that recorded it)"
        )
    machine = load_machine(a.machine or DEFAULT_MACHINE)
    override = (
        None
        if a.angle_resolution is None
        else parse_angle_resolution(a.angle_resolution, machine.joint_names)
    )
    resolution, where = angle_resolution(
        machine,
        override=override,
        commissioning=a.commissioning,
        emulated=a.telemetry is None,
    )
    if a.telemetry is not None:
        collected_on = check_collection_machine(a.telemetry, machine, a.accept_machine_change)
        recordings = load_collection(a.telemetry)
        if not recordings:
            raise ValueError(f"{a.telemetry}: no valid telemetry rows")
        source = {
            "kind": "telemetry",
            "folder": str(a.telemetry),
            "segments": len(recordings),
            "collected_on": collected_on,
        }
        return Data(machine, recordings, resolution, where, source)

    def report(done: int) -> None:
        if progress:
            print(f"\rexcitation: {done}/{a.runs} runs", end="", file=sys.stderr)

    runs = generate(PlantParams.from_machine(machine), a.runs, a.duration, a.seed, progress=report)
    if progress:
        print(file=sys.stderr)
    recordings = Recording.from_excitation(runs, machine.joint_names)
    source = {
        "kind": "excitation",
        "runs": a.runs,
        "duration": a.duration,
        "simulated_hours": runs.simulated_hours,
    }
    return Data(machine, recordings, resolution, where, source, runs)


def main(argv: list[str] | None = None) -> int:
    """Load or generate the data, build the training set, train, write checkpoint/PNG/JSON.
    Exit 2 (a message naming the file and the reason) for bad input."""
    ap = argparse.ArgumentParser(
        prog="train.py",
        description="Train the per-joint RevNMs on recorded telemetry (--telemetry DIR "
        "--machine FILE) or on the bench's emulated excitation runs; writes the checkpoint "
        "(with its machine and report), plots and a JSON report.",
        epilog="Details: revnm_tools.train (module docstring).",
    )
    add_data_arguments(ap)
    ap.add_argument("--form", choices=("continuous", "discrete"), default="discrete")
    ap.add_argument("--own-lags", type=int, default=2)
    ap.add_argument("--other-lags", type=int, default=0, help="-1: no other-joint states")
    ap.add_argument("--pressures", choices=("none", "own", "all"), default="none")
    ap.add_argument("--pump", action="store_true", help="add supply pressure, displacement")
    ap.add_argument("--command-lags", type=int, default=0)
    ap.add_argument(
        "--t1-lags",
        type=int,
        default=4,
        help="T1 alone also reads both joints' states and past commands this far back "
        "(0: every term reads the same set; default: DEFAULT_STATE_SET)",
    )
    ap.add_argument("--t1-pressures", choices=("none", "own", "all"), default="none")
    ap.add_argument("--t1-pump", action="store_true")
    ap.add_argument(
        "--cutoff", type=float, default=Preprocessing().cutoff_hz, help="target low-pass, Hz"
    )
    ap.add_argument(
        "--epochs",
        type=int,
        default=None,
        help=f"epochs per joint (default: {DEFAULT_EPOCHS}; with --time-budget, the budget alone)",
    )
    ap.add_argument("--batch-size", type=int, default=DEFAULT_BATCH_SIZE)
    ap.add_argument("--lr", type=float, default=DEFAULT_LR)
    ap.add_argument(
        "--patience",
        type=int,
        default=None,
        help="stop after this many epochs without a new best validation loss (0: never; "
        "default: 10 with --schedule plateau, never with cosine, whose decay ends the run)",
    )
    ap.add_argument("--clamp", type=float, default=1.0)
    ap.add_argument("--lr-plateau", type=int, default=3, help="0: constant learning rate")
    ap.add_argument(
        "--schedule",
        choices=SCHEDULES,
        default="cosine",
        help="cosine: warm-up and decay over the run (its length: --epochs or the time "
        "budget); plateau: lr halved after --lr-plateau epochs without a new best",
    )
    ap.add_argument("--warmup", type=float, default=0.05, help="cosine: fraction of the run")
    ap.add_argument("--final-lr", type=float, default=0.02, help="cosine: last lr / --lr")
    ap.add_argument(
        "--jobs",
        type=int,
        default=None,
        help="joints trained side by side in worker processes (default: one per joint up "
        "to the CPU cores)",
    )
    ap.add_argument("--threads", type=int, default=1, help="torch threads per worker")
    ap.add_argument(
        "--no-precondition",
        dest="precondition",
        action="store_false",
        help="train the plain model, without the standardising maps (revnm_model.Preconditioned)",
    )
    ap.add_argument(
        "--select",
        choices=("loss", "eta"),
        default="loss",
        help="the epoch kept: best validation loss or best validation eta",
    )
    ap.add_argument("--time-budget", type=float, default=None, help="s of training, all joints")
    ap.add_argument(
        "--ceiling",
        action="store_true",
        help="also the predictability reference on the same data (revnm_tools.eta_ceiling)",
    )
    ap.add_argument("--ceiling-lags", type=int, default=12, help="periods of history")
    ap.add_argument("--ceiling-width", type=int, default=256)
    ap.add_argument(
        "--ceiling-budget",
        type=float,
        default=None,
        help="s of the ceiling's training, all joints (default: --time-budget, else 420)",
    )
    ap.add_argument("--out", default="out/model", help="output prefix")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)

    out = Path(a.out)
    walls: dict[str, float] = {}
    state_set = _state_set(a)
    try:
        t0 = time.perf_counter()
        data = load_data(a, progress=not a.quiet)
        walls["generate" if data.runs is not None else "load"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        ts = machine_training_set(
            data.recordings, data.machine, seed=a.seed, form=a.form, state_set=state_set,
            preprocessing=Preprocessing(cutoff_hz=a.cutoff),
            block_seconds=None if data.runs is not None else a.block_seconds,
        )  # fmt: skip
        walls["build_training_set"] = time.perf_counter() - t0
    except (ValueError, OSError) as exc:  # ConfigError is a ValueError
        print(f"train.py: error: {exc}", file=sys.stderr)
        return 2
    machine, recordings = data.machine, data.recordings
    out.parent.mkdir(parents=True, exist_ok=True)

    t0 = time.perf_counter()
    if a.epochs is None:
        a.epochs = DEFAULT_EPOCHS if a.time_budget is None else UNBOUNDED_EPOCHS
    res = data.resolution
    min_change = {j: default_min_change(res[j], a.quanta) for j in ts.joints}
    if a.patience is None:
        a.patience = 10 if a.schedule == "plateau" else 0
    result = train(
        ts,
        seed=a.seed,
        epochs=a.epochs,
        batch_size=a.batch_size,
        lr=a.lr,
        patience=a.patience or UNBOUNDED_EPOCHS,
        clamp=a.clamp,
        progress=not a.quiet,
        time_budget=a.time_budget,
        lr_plateau=a.lr_plateau or None,
        schedule=a.schedule,
        warmup=a.warmup,
        final_lr=a.final_lr,
        jobs=a.jobs,
        threads=a.threads,
        precondition=a.precondition,
        select=a.select,
        eta_min_change=min_change,
    )
    walls["train"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    etas = evaluate_eta(result.models, ts, "test", min_change)
    etas_clean = None
    if data.runs is not None:
        clean = {f"excitation/{r}": data.runs.q_clean[r].astype(np.float64) for r in range(a.runs)}
        etas_clean = evaluate_eta_clean(result.models, ts, clean, "test", min_change)
    forecasts = {h: forecast_changes(result.models, ts, recordings, h) for h in HORIZONS}
    etas_ahead = {
        h: {j: forecast_eta(f, min_change[j])[j] for j in ts.joints} for h, f in forecasts.items()
    }
    walls["evaluate"] = time.perf_counter() - t0

    ceiling = None
    if a.ceiling:
        from revnm_tools.eta_ceiling import ceiling_like  # noqa: PLC0415 (it imports this)

        t0 = time.perf_counter()
        ceiling = ceiling_like(
            recordings, ts, machine, min_change=min_change, lags=a.ceiling_lags,
            seed=a.seed, width=a.ceiling_width,
            time_budget=a.ceiling_budget or a.time_budget or 420.0,
        )  # fmt: skip
        walls["ceiling"] = time.perf_counter() - t0

    result.machine = machine_record(machine)
    result.report = {
        "eta": {j: r.eta for j, r in etas.items()},
        "eta_ceiling": None if ceiling is None else ceiling["eta"],
        "eta_min_change": min_change,
        "quanta": a.quanta,
        "angle_resolution": res,
        "angle_resolution_source": data.resolution_source,
        "data_hours": ts.meta["data_hours"],
        "training_set_hash": ts.content_hash,
        "data": data.source,
    }
    save_checkpoint(result, out.with_suffix(".pt"))
    plot_losses(result.history, out.with_suffix(".losses.png"))
    plot_eta_histograms(etas, str(out.with_suffix(".eta.png")))
    plot_forecast(forecasts[1], ts.period, out.with_suffix(".prediction.png"))
    rep = {
        "command": " ".join(sys.argv) if argv is None else " ".join(argv),
        "machine": machine.name,
        "machine_digest": machine.digest,
        "machine_source": machine.source,
        "data": data.source,
        "data_hours": ts.meta["data_hours"],
        "form": a.form,
        "state_set": asdict(state_set),
        "samples": {s: len(ts.data[s][ts.joints[0]]["u"]) for s in ts.data},
        "units": {s: len(v) for s, v in ts.meta["splits"].items()},
        "test_units": ts.split_units()["test"],
        "skipped": ts.meta["skipped"],  # recordings too short for the filter and the lags
        "content_hash": ts.content_hash,
        "config": asdict(result.config),
        "best_epoch": result.best_epoch,
        "epochs_run": {j: len(h["train_loss_y"]) for j, h in result.history.items()},
        "stopped": result.stopped,
        "best_val_loss": {j: result.best_val_loss(j) for j in ts.joints},
        "val_eta_at_best": {  # the validation split's eta of the kept epoch
            j: h["val_eta"][result.best_epoch[j]] if h.get("val_eta") else None
            for j, h in result.history.items()
        },
        "angle_resolution": res,
        "angle_resolution_source": data.resolution_source,
        "eta_test": {j: r.to_dict() for j, r in etas.items()},
        "eta_test_by_threshold": {  # sensitivity to the small-|dx| exclusion
            f"{q:g} quanta": {
                j: {"eta": r.eta, "excluded": r.excluded}
                for j, r in evaluate_eta(
                    result.models,
                    ts,
                    "test",
                    {j: default_min_change(res[j], q) for j in ts.joints},
                ).items()
            }
            for q in (0.5, 1.0, 2.0, 4.0, 8.0)
        },
        "eta_test_by_horizon": {  # forecasts over several periods (revnm_tools.forecast)
            f"{h} periods": {j: {"eta": r.eta, "excluded": r.excluded} for j, r in e.items()}
            for h, e in etas_ahead.items()
        },
        "wall_seconds": walls,
        "train_seconds_per_joint": result.seconds,
        "train_steps": result.steps,
        "threads": result.config.threads,  # per worker
        "jobs": result.config.jobs,
    }
    if data.runs is not None:  # the emulator's noise-free angle exists only on the bench
        rep["runs"], rep["duration"] = a.runs, a.duration
        rep["simulated_hours"] = data.runs.simulated_hours
        rep["eta_test_noise_free"] = {j: r.to_dict() for j, r in etas_clean.items()}
    if ceiling is not None:
        rep["eta_ceiling"] = ceiling
    out.with_suffix(".json").write_text(json.dumps(rep, indent=2))
    summary = ", ".join(f"{j} {r.eta:.4f} (excl {r.excluded})" for j, r in etas.items())
    extra = ""
    if etas_clean is not None:
        extra += "; against the noise-free angle: " + ", ".join(
            f"{j} {r.eta:.4f}" for j, r in etas_clean.items()
        )
    if ceiling is not None:
        extra += "; ceiling: " + ", ".join(f"{j} {v:.4f}" for j, v in ceiling["eta"].items())
    print(
        f"eta on test, measured: {summary}{extra}; train {walls['train']:.0f} s; "
        f"wrote {out}.pt/.json/.png"
    )
    return 0
