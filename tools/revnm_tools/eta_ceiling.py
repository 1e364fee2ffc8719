"""How predictable is the next angle change at all from what crosses the wire? (issue 5)

A reference point for the RevNM's eta, not a model to deploy: a generic MLP (no eq 14
structure, no inverse) trained on *every* causal channel the cab sends, long histories
included, to predict the one-period angle change dx1 that the RevNM's forward model predicts,
on the same data, split, targets and small-change rule as :mod:`revnm_tools.train`. What it
cannot predict, no causal model of that data is likely to (it is a bound in practice, not in
theory: a bigger network or more data may do a little better).

Inputs per joint (a :class:`~revnm_tools.dataset.StateSet` built by the same pipeline): both
joints' x1, x2, x3 at k .. k-``lags``, every chamber pressure, the supply pressure and pump
displacement at k, both joints' commands at k-1 .. k-``lags``, and the command u[k].
Network: ``width`` x 3 hidden layers, ReLU; Adam, learning rate halved on a validation
plateau, the best validation epoch kept; each joint in its own single-threaded process.

With recorded telemetry, the channels the recordings lack (no pump on the wire, say) are left
out; :func:`ceiling_like` builds the set with the split of the model's training set (the same
held-out runs or blocks, :meth:`TrainingSet.split_units`) and judges with its threshold.

CLI: ``tools/eta_ceiling.py --telemetry DIR --machine FILE [--commissioning FILE]`` (or, on
the bench, ``--runs 2000 --duration 18 --seed 1 --time-budget 420``) writes
``--out DIR/eta_ceiling.json``. Its split is that of ``tools/train.py`` with the same data
options and the default state set (``tools/train.py --ceiling`` uses the trained set's own).
The threshold: ``--quanta`` times the angle resolution, from the same sources as the
trainer's (:func:`revnm_tools.train.angle_resolution`).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from revnm.machine import MachineDescription
from revnm_tools.dataset import DEFAULT_STATE_SET, Preprocessing, Recording, StateSet, TrainingSet
from revnm_tools.metrics import EtaResult, default_min_change, prediction_accuracy
from revnm_tools.train import add_data_arguments, load_data, machine_training_set, per_joint

__all__ = ["ceiling_like", "ceiling_state_set", "main", "predictability_ceiling"]


def ceiling_state_set(lags: int, pressures: bool = True, pump: bool = True) -> StateSet:
    """Every causal channel, ``lags`` periods of history (module docstring); ``pressures``
    and ``pump`` False leave out channels the recordings do not have."""
    return StateSet(
        own_lags=lags,
        other_lags=lags,
        pressures="all" if pressures else "none",
        pump=pump,
        command_lags=lags,
        other_commands=True,
    )


def _mlp(inputs: int, width: int) -> torch.nn.Sequential:
    layers: list[torch.nn.Module] = []
    for n_in in (inputs, width, width):
        layers += [torch.nn.Linear(n_in, width), torch.nn.ReLU()]
    return torch.nn.Sequential(*layers, torch.nn.Linear(width, 1))


def _xy(ts: TrainingSet, split: str, joint: str) -> tuple[np.ndarray, np.ndarray]:
    """(h with u[k] appended, dx1) in physical units."""
    d = ts.data[split][joint]
    x = np.concatenate([d["h"], d["u"][:, None]], axis=1).astype(np.float64)
    return x, d["dx"][:, :1].astype(np.float64)


@dataclass(frozen=True)
class _CeilingTask:
    """One joint's fit: physical-unit (x, y) per split, the network and its budget (s)."""

    joint: str
    raw: dict[str, tuple[np.ndarray, np.ndarray]]
    seed: int
    width: int
    batch_size: int
    lr: float
    budget: float | None
    epochs: int | None
    threads: int


def _fit_ceiling_joint(task: _CeilingTask) -> tuple[np.ndarray, dict]:
    """(dx1 predicted on the test split in physical units, training record)."""
    torch.set_num_threads(task.threads)
    torch.manual_seed(task.seed)
    gen = torch.Generator().manual_seed(task.seed)
    raw = task.raw
    # standardised on the train split (zero mean, unit variance: a min-max range set by
    # rare extremes squeezes the bulk of dx1 into a sliver and slows learning)
    x_mu, x_sd = raw["train"][0].mean(0), raw["train"][0].std(0) + 1e-12
    y_mu, y_sd = raw["train"][1].mean(0), raw["train"][1].std(0) + 1e-12
    (xtr, ytr), (xva, yva), (xte, _) = (
        (
            torch.as_tensor((x - x_mu) / x_sd, dtype=torch.float32),
            torch.as_tensor((y - y_mu) / y_sd, dtype=torch.float32),
        )
        for x, y in (raw[s] for s in ("train", "validation", "test"))
    )
    net = _mlp(xtr.shape[1], task.width)
    opt = torch.optim.Adam(net.parameters(), task.lr)
    plateau = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=0.5, patience=2)
    best, best_state, done = float("inf"), None, 0
    t0 = time.perf_counter()
    while (task.epochs is None or done < task.epochs) and (
        task.budget is None or time.perf_counter() - t0 < task.budget
    ):
        net.train()
        for idx in torch.randperm(len(xtr), generator=gen).split(task.batch_size):
            loss = torch.mean((net(xtr[idx]) - ytr[idx]) ** 2)
            opt.zero_grad()
            loss.backward()
            opt.step()
        net.eval()
        with torch.no_grad():
            val = float(torch.mean((net(xva) - yva) ** 2))
        plateau.step(val)
        done += 1
        if val < best:
            best, best_state = val, {k: v.clone() for k, v in net.state_dict().items()}
    assert best_state is not None
    net.load_state_dict(best_state)
    with torch.no_grad():
        dx_hat = net(xte).double().numpy()[:, 0] * y_sd[0] + y_mu[0]
    record = {"epochs": done, "best_val_mse": best, "seconds": time.perf_counter() - t0}
    return dx_hat, record


def predictability_ceiling(
    ts: TrainingSet,
    *,
    min_change: float | Mapping[str, float],
    seed: int = 0,
    width: int = 256,
    batch_size: int = 1024,
    lr: float = 1e-3,
    time_budget: float | None = 420.0,
    jobs: int = 2,
    epochs: int | None = None,
) -> dict[str, dict]:
    """Per joint: the generic MLP's test eta (:class:`EtaResult` as a dict) and its training
    record (epochs, best validation MSE in standardised units, seconds). ``min_change``: rad
    per period, one for all joints or per joint. Training stops after ``time_budget`` s of
    wall time (all joints together) or ``epochs`` epochs per joint, whichever comes first
    (None: no such bound; one of them is required: a fixed count is reproducible on a busy
    computer). ``jobs`` > 1 fits the joints in that many spawned single-threaded processes,
    as the RevNM trainer does (:func:`revnm_tools.fitting.fit_joints`), each with its share
    of the wall budget: on a shared 2-core machine two OpenMP threads in one process are
    several times slower per step, and a ceiling starved of epochs would flatter the model's
    gap to it."""
    if time_budget is None and epochs is None:
        raise ValueError("predictability_ceiling needs a time budget or an epoch count")
    min_change = per_joint(min_change, ts.joints)
    jobs = max(1, min(jobs, len(ts.joints)))
    budget = None if time_budget is None else time_budget * jobs / len(ts.joints)
    tasks = [
        _CeilingTask(
            joint=joint,
            raw={s: _xy(ts, s, joint) for s in ("train", "validation", "test")},
            seed=seed * 1000 + j,
            width=width,
            batch_size=batch_size,
            lr=lr,
            budget=budget,
            epochs=epochs,
            threads=1,
        )
        for j, joint in enumerate(ts.joints)
    ]
    if jobs == 1:
        fits = [_fit_ceiling_joint(t) for t in tasks]
    else:
        with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as pool:
            fits = list(pool.map(_fit_ceiling_joint, tasks))
    out: dict[str, dict] = {}
    for task, (predicted, record) in zip(tasks, fits, strict=True):
        dx = task.raw["test"][1][:, 0]
        scale = ts.period if ts.meta["form"] == "continuous" else 1.0
        eta: EtaResult = prediction_accuracy(predicted * scale, dx * scale, min_change[task.joint])
        out[task.joint] = {"eta": eta.to_dict(), **record}
    return out


def ceiling_like(
    recordings: Sequence[Recording],
    reference: TrainingSet,
    machine: MachineDescription,
    *,
    min_change: float | Mapping[str, float],
    lags: int = 12,
    seed: int = 0,
    width: int = 256,
    time_budget: float = 420.0,
) -> dict:
    """The ceiling on the data of ``reference`` (a model's training set built from
    ``recordings``): its split, form, preprocessing and blocks, every channel all recordings
    carry. {"eta": {joint: eta}, "joints": per joint :func:`predictability_ceiling`,
    "state_set", "features", "units" ({split: number of units}), "test_units" (names),
    "unassigned" (units of the ceiling's set the reference does not have)}."""
    recordings = list(recordings)
    pressures = all(r.pressures is not None for r in recordings)
    pump = all(r.supply_pressure is not None and r.displacement is not None for r in recordings)
    state_set = ceiling_state_set(lags, pressures, pump)
    meta = reference.meta
    ts = machine_training_set(
        recordings,
        machine,
        seed=meta["seed"],
        form=meta["form"],
        state_set=state_set,
        preprocessing=Preprocessing(**meta["preprocessing"]),
        block_seconds=meta["block_seconds"],
        split=reference.split_units(),
    )
    joints = predictability_ceiling(
        ts, min_change=min_change, seed=seed, width=width, time_budget=time_budget
    )
    return {
        "eta": {j: r["eta"]["eta"] for j, r in joints.items()},
        "joints": joints,
        "state_set": asdict(state_set),
        "features": len(ts.feature_names(ts.joints[0])) + 1,
        "units": {s: len(v) for s, v in ts.meta["splits"].items()},
        "test_units": ts.split_units()["test"],
        "unassigned": ts.meta["unassigned"],
    }


def main(argv: list[str] | None = None) -> int:
    """The CLI (module docstring); exit 2 for bad input."""
    ap = argparse.ArgumentParser(prog="eta_ceiling.py", description=__doc__.splitlines()[0])
    add_data_arguments(ap)
    ap.add_argument("--lags", type=int, default=12, help="periods of history per channel")
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--time-budget", type=float, default=420.0, help="s of training, all joints")
    ap.add_argument("--out", default="out/model", help="output folder")
    a = ap.parse_args(argv)
    try:
        data = load_data(a)
        # the model's split: the trainer's default set on the same data (module docstring)
        reference = machine_training_set(
            data.recordings, data.machine, seed=a.seed, form="discrete",
            state_set=DEFAULT_STATE_SET, preprocessing=Preprocessing(),
            block_seconds=None if data.runs is not None else a.block_seconds,
        )  # fmt: skip
    except (ValueError, OSError) as exc:  # ConfigError is a ValueError
        print(f"eta_ceiling.py: error: {exc}", file=sys.stderr)
        return 2
    min_change = {
        j: default_min_change(data.resolution[j], a.quanta) for j in data.machine.joint_names
    }
    result = ceiling_like(
        data.recordings, reference, data.machine, min_change=min_change, lags=a.lags,
        seed=a.seed, width=a.width, time_budget=a.time_budget,
    )  # fmt: skip
    report = {
        "command": " ".join(sys.argv) if argv is None else " ".join(argv),
        "machine": data.machine.name,
        "machine_digest": data.machine.digest,
        "data": data.source,
        "data_hours": reference.meta["data_hours"],
        "seed": a.seed,
        "state_set": result["state_set"],
        "features": result["features"],
        "units": result["units"],
        "test_units": result["test_units"],
        "angle_resolution": data.resolution,
        "angle_resolution_source": data.resolution_source,
        "min_change": min_change,
        "eta": result["eta"],
        "joints": result["joints"],
    }
    if data.runs is not None:
        report["runs"], report["duration"] = a.runs, a.duration
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "eta_ceiling.json").write_text(json.dumps(report, indent=2))
    print(json.dumps({j: round(v, 4) for j, v in result["eta"].items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
