"""The optimisation of one joint's RevNM (:func:`fit_joint`) and of several joints side by side
in worker processes (:func:`fit_joints`): the loop behind :func:`revnm_tools.train.train`.

Kept apart from :mod:`revnm_tools.train` so that a worker process imports only torch, numpy
and the model (about half the start-up of the trainer's module with its plots and data tools).

Loop: Adam on LossY + LossX (:func:`revnm_tools.revnm_model.bidirectional_losses`), the
train split shuffled by a seeded permutation each epoch, the whole validation split judged
after every epoch and at the end, the best validation weights kept.

Optionally (``precondition``) the model is trained through the affine maps of
:class:`~revnm_tools.revnm_model.Preconditioned` and folded into a plain
:class:`~revnm_tools.revnm_model.JointRevNM` for every kept epoch; optionally
(:class:`EtaReference`) the validation split is also judged by eta after every epoch
(history ``val_eta``) and the epoch kept may be the best by eta (``select``).

Learning-rate schedules (``schedule``):
  * ``"cosine"``: linear warm-up from 0.1 lr over the first ``warmup`` of the run, then a
    cosine decay to ``final_lr`` * lr at its end. The run's progress is the larger of the
    steps done over ``epochs`` epochs and, with a time budget, the wall time used over the
    joint's share of it: a time-bound run always completes its decay (a computer that is
    busier than expected does fewer steps, not a truncated schedule) and stops at its end.
  * ``"plateau"``: the earlier recipe, lr halved after ``lr_plateau`` epochs without a new
    best validation loss (``torch.optim.lr_scheduler.ReduceLROnPlateau``), constant otherwise.

Where the time went (excavator-22t telemetry, 118 k training rows, 38 features, the flow's
300 s budget, 2026-12-17): 20 s per epoch, 8 epochs per joint. Two causes, both in the loop,
not in the data (loading and the training set take 5 s and 1 s, once):
  * two OpenMP threads on two cores that other processes share: each of the many small
    kernels of a 64-wide MLP waits at a barrier for a descheduled thread. The same step took
    196 ms with 2 threads and 22 ms with 1 on the busy machine (batch 512). So every worker
    is single-threaded (``threads``, default 1) and the joints run in parallel processes
    (``jobs``): two cores, no barrier, each joint the whole budget instead of half of it.
  * the forward and the inverse evaluated the four MLPs twice per step (now once: 15 ms to
    10 ms of CPU per step of 512).
With batches of 2048 a 118 k-row epoch takes about 1 s of one core.

What limited the model was not the number of epochs but the coordinates: 123 epochs of the
plain model (batches of 2048, lr 1e-2, cosine) reached no better test eta than 8 (boom /
arm 0.813 / 0.840 against 0.770 / 0.788), though their validation loss fell by a third.
A generic 3 x 256 MLP on the same 38 inputs reached 0.879 / 0.869 in 2 minutes, so the
information was there. Training through :class:`~revnm_tools.revnm_model.Preconditioned`
(``precondition``: inputs standardised, the terms scaled to their targets, folded back into
the weights afterwards) gave 0.864 / 0.870 after 40 epochs (lr 1e-2; 0.851 / 0.863 at
3e-3), against the ceiling's 0.903 / 0.893. The flow's training step at 540 s
(``tools/train.py --telemetry ... --time-budget 540 --seed 0``, defaults otherwise):
0.877 / 0.880 in 533 s of wall time (274 / 283 epochs, 2026-12-17).

Deterministic without a time budget: the same data, seed and settings give the same weights
bit for bit on the same machine and torch build, whether the joints run in worker processes
or one after the other (each worker single-threaded, seeded per joint).
"""

from __future__ import annotations

import math
import multiprocessing as mp
import queue
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from revnm_tools.revnm_model import JointRevNM, Preconditioned, bidirectional_losses

HISTORY_KEYS = ("train_loss_y", "train_loss_x", "val_loss_y", "val_loss_x")
SCHEDULES = ("cosine", "plateau")
SELECTIONS = ("loss", "eta")
ARRAYS = ("h", "u", "x", "dx")


@dataclass(frozen=True)
class FitSettings:
    """The optimiser's settings (module docstring). ``budget``: s of wall time for this
    joint (None: ``epochs`` alone bound the run)."""

    seed: int = 0
    epochs: int = 100
    batch_size: int = 512
    lr: float = 1e-3
    patience: int = 10
    clamp: float = 1.0
    schedule: str = "cosine"
    warmup: float = 0.05
    final_lr: float = 0.02
    lr_plateau: int | None = 3
    threads: int = 1
    select: str = "loss"  #: the epoch kept: best validation "loss" or "eta" (EtaReference)
    precondition: bool = False  #: train through revnm_model.Preconditioned (then folded)


@dataclass
class EtaReference:
    """What judging the validation split by eta needs (:func:`revnm_tools.metrics`): the
    actual change dx1 per row in physical units, the normalisation of dx1 (physical = lo +
    span * normalised) and the small-change threshold in the same units as dx1."""

    dx1: np.ndarray
    lo: float
    span: float
    min_change: float


@dataclass
class JointTask:
    """One joint's work: its normalised train and validation arrays (float32, ``ARRAYS``),
    the model's shape, the settings, its time budget (s of wall time from its start) and a
    wall-clock end it never passes (``time.monotonic()`` s: the same clock in every process
    on one computer, so a worker's start-up counts against it); None: no such bound."""

    joint: str
    index: int  #: the joint's index (its seed is seed * 1000 + index)
    train: dict[str, np.ndarray]
    validation: dict[str, np.ndarray]
    features: int
    term_columns: dict[str, list[int]] | None
    settings: FitSettings
    budget: float | None = None
    deadline: float | None = None
    eta: EtaReference | None = None  #: validation eta per epoch (history "val_eta")


@dataclass
class JointFit:
    """What :func:`fit_joint` returns: the best weights, the history per epoch
    (``HISTORY_KEYS``; the lr at the epoch's end in ``lr``), the best epoch (0-based), why it
    stopped ("epochs", "patience" or "time"), the wall seconds and the optimiser steps."""

    joint: str
    state_dict: dict[str, torch.Tensor]
    history: dict[str, list[float]]
    best_epoch: int
    stopped: str
    seconds: float
    steps: int
    lr: list[float] = field(default_factory=list)


def cosine_factor(progress: float, warmup: float, final: float) -> float:
    """The ``"cosine"`` schedule's lr factor at ``progress`` in [0, 1] of the run."""
    p = min(max(progress, 0.0), 1.0)
    if warmup > 0.0 and p < warmup:
        return 0.1 + 0.9 * p / warmup
    q = (p - warmup) / (1.0 - warmup) if warmup < 1.0 else 1.0
    return final + (1.0 - final) * 0.5 * (1.0 + math.cos(math.pi * q))


def preconditioned(model: JointRevNM, d: dict[str, torch.Tensor]) -> Preconditioned:
    """``model`` behind the affine maps of :class:`Preconditioned` fitted to the train
    arrays ``d``: h standardised per column, T1 and T2 scaled and shifted to their targets'
    std and mean (dx1 - x2, dx2 - x3, eq 14), T3 to dx3's std and the mean of dx3 - u."""
    h, x, dx, u = d["h"].double(), d["x"].double(), d["dx"].double(), d["u"].double()
    sd = h.std(dim=0)
    targets = torch.stack((dx[:, 0] - x[:, 1], dx[:, 1] - x[:, 2], dx[:, 2] - u), dim=1)
    scale = torch.stack((targets[:, 0].std(), targets[:, 1].std(), dx[:, 2].std()))
    return Preconditioned(
        model,
        h.mean(dim=0),
        torch.where(sd > 1e-9, sd, torch.ones_like(sd)),  # a constant column: shifted only
        targets.mean(dim=0),
        torch.where(scale > 1e-9, scale, torch.ones_like(scale)),
    )


def _losses(model: JointRevNM | Preconditioned, h, u, x, dx):
    return bidirectional_losses(model, h, x[:, 1], x[:, 2], u, (dx[:, 0], dx[:, 1], dx[:, 2]))


@torch.no_grad()
def _evaluate(model: JointRevNM | Preconditioned, d: dict[str, torch.Tensor], chunk: int = 65536):
    n = len(d["u"])
    ly = lx = 0.0
    for i in range(0, n, chunk):
        y, x = _losses(model, *(d[k][i : i + chunk] for k in ARRAYS))
        w = (min(n, i + chunk) - i) / n
        ly += float(y) * w
        lx += float(x) * w
    return ly, lx


@torch.no_grad()
def _eta(
    model: JointRevNM | Preconditioned, d: dict[str, torch.Tensor], ref: EtaReference
) -> float:
    """eta of the forward model's dx1 (eq 14) on ``d`` (:func:`metrics.prediction_accuracy`)."""
    from revnm_tools.metrics import prediction_accuracy  # noqa: PLC0415 (only when judged)

    t1 = model.terms(d["h"])[0]
    dx1 = (t1 + d["x"][:, 1]).double().numpy() * ref.span + ref.lo
    return prediction_accuracy(dx1, ref.dx1, ref.min_change).eta


def fit_joint(task: JointTask, report: Callable[[str, int, str], None] | None = None) -> JointFit:
    """Train one joint's model (module docstring); ``report(joint, epoch, text)`` after every
    epoch (a progress display)."""
    st = task.settings
    if st.schedule not in SCHEDULES:
        raise ValueError(f"schedule must be one of {SCHEDULES}, got {st.schedule!r}")
    if st.select not in SELECTIONS or (st.select == "eta" and task.eta is None):
        raise ValueError(f"select must be one of {SELECTIONS} ('eta' with a reference)")
    t0 = time.monotonic()
    torch.set_num_threads(st.threads)
    seed = st.seed * 1000 + task.index
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    tr = {k: torch.as_tensor(task.train[k], dtype=torch.float32) for k in ARRAYS}
    va = {k: torch.as_tensor(task.validation[k], dtype=torch.float32) for k in ARRAYS}
    model = JointRevNM(task.features, st.clamp, task.term_columns)
    if st.precondition:
        model = preconditioned(model, tr)
    opt = torch.optim.Adam(model.parameters(), lr=st.lr)
    plateau = (
        torch.optim.lr_scheduler.ReduceLROnPlateau(
            opt, factor=0.5, patience=st.lr_plateau, threshold=0.0
        )
        if st.schedule == "plateau" and st.lr_plateau
        else None
    )
    n = len(tr["u"])
    per_epoch = math.ceil(n / st.batch_size)
    total_steps = st.epochs * per_epoch
    left = None if task.deadline is None else task.deadline - t0
    bounds = [b for b in (task.budget, left) if b is not None]
    budget = max(min(bounds), 1e-3) if bounds else None
    hist: dict[str, list[float]] = {k: [] for k in HISTORY_KEYS}
    if task.eta is not None:
        hist["val_eta"] = []
    lrs: list[float] = []
    best, best_epoch, best_state, stopped = math.inf, 0, None, "epochs"
    step = epoch = 0

    def progress() -> float:
        p = step / total_steps
        if budget is not None:
            p = max(p, (time.monotonic() - t0) / budget)
        return p

    done = False
    while not done:
        model.train()
        order = torch.randperm(n, generator=gen)
        sy = sx = 0.0
        batches = 0
        for i in range(0, n, st.batch_size):
            p = progress()
            if p >= 1.0 and step > 0:  # at least one step: a model to judge and keep
                done = True
                break
            if st.schedule == "cosine":
                for g in opt.param_groups:
                    g["lr"] = st.lr * cosine_factor(p, st.warmup, st.final_lr)
            idx = order[i : i + st.batch_size]
            loss_y, loss_x = _losses(model, *(tr[k][idx] for k in ARRAYS))
            opt.zero_grad(set_to_none=True)
            (loss_y + loss_x).backward()
            opt.step()
            sy += float(loss_y.detach())
            sx += float(loss_x.detach())
            batches += 1
            step += 1
        if batches == 0:  # the budget ran out exactly at an epoch's start
            stopped = "time"
            break
        model.eval()
        vy, vx = _evaluate(model, va)
        for k, v in zip(HISTORY_KEYS, (sy / batches, sx / batches, vy, vx), strict=True):
            hist[k].append(v)
        lrs.append(opt.param_groups[0]["lr"])
        if task.eta is not None:
            hist["val_eta"].append(_eta(model, va, task.eta))
        if plateau is not None:
            plateau.step(vy + vx)
        score = -hist["val_eta"][-1] if st.select == "eta" else vy + vx
        if score < best:
            best, best_epoch = score, epoch
            plain = model.fold() if isinstance(model, Preconditioned) else model
            best_state = {k: v.detach().clone() for k, v in plain.state_dict().items()}
        if report is not None:
            eta = "" if task.eta is None else f" eta {hist['val_eta'][-1]:.4f}"
            report(task.joint, epoch, f"val {vy + vx:.3e}{eta} best {best:.4g}@{best_epoch + 1}")
        epoch += 1
        if done or progress() >= 1.0:
            stopped = "epochs" if step >= total_steps else "time"
            break
        if epoch - 1 - best_epoch >= st.patience:
            stopped = "patience"
            break
    assert best_state is not None
    return JointFit(
        task.joint, best_state, hist, best_epoch, stopped, time.monotonic() - t0, step, lrs
    )


_QUEUE: Any = None


def _init_worker(q: Any) -> None:
    global _QUEUE  # noqa: PLW0603 (the worker process's one progress channel)
    _QUEUE = q


def _report_to_queue(joint: str, epoch: int, text: str) -> None:
    _QUEUE.put((joint, epoch, text))


def _fit_in_worker(task: JointTask) -> JointFit:
    return fit_joint(task, _report_to_queue)


def fit_joints(
    tasks: Sequence[JointTask],
    jobs: int = 1,
    report: Callable[[str, int, str], None] | None = None,
) -> list[JointFit]:
    """:func:`fit_joint` for every task, in ``tasks`` order: with ``jobs`` > 1 that many
    worker processes (spawned: torch's OpenMP state does not survive a fork), each task's
    ``report`` relayed to this process; with 1, one after the other in this process."""
    if jobs <= 1 or len(tasks) <= 1:
        return [fit_joint(t, report) for t in tasks]
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    with ProcessPoolExecutor(
        max_workers=min(jobs, len(tasks)), mp_context=ctx, initializer=_init_worker, initargs=(q,)
    ) as pool:
        futures = [pool.submit(_fit_in_worker, t) for t in tasks]
        while not all(f.done() for f in futures):
            try:
                msg = q.get(timeout=0.2)
            except queue.Empty:
                continue
            if report is not None:
                report(*msg)
        results = [f.result() for f in futures]
    while report is not None:  # the last epochs' lines
        try:
            report(*q.get_nowait())
        except queue.Empty:
            break
    return results
