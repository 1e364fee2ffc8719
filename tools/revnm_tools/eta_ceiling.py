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
plateau, the best validation epoch kept, the time budget split between the joints.

CLI: ``revnm-eta-ceiling --runs 2000 --duration 18 --seed 1 --time-budget 420 --out DIR``
writes ``DIR/eta_ceiling.json``. The excitation data are those of ``tools/train.py`` with
the same ``--runs``, ``--duration`` and ``--seed``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from revnm.machine import load_machine
from revnm_hil.plant import PlantParams
from revnm_tools.dataset import Preprocessing, StateSet, TrainingSet
from revnm_tools.excitation import generate
from revnm_tools.metrics import EtaResult, default_min_change, prediction_accuracy
from revnm_tools.train import excitation_training_set

__all__ = ["ceiling_state_set", "main", "predictability_ceiling"]


def ceiling_state_set(lags: int) -> StateSet:
    """Every causal channel, ``lags`` periods of history (module docstring)."""
    return StateSet(
        own_lags=lags,
        other_lags=lags,
        pressures="all",
        pump=True,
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


def predictability_ceiling(
    ts: TrainingSet,
    *,
    min_change: float,
    seed: int = 0,
    width: int = 256,
    batch_size: int = 1024,
    lr: float = 1e-3,
    time_budget: float = 420.0,
    threads: int = 2,
) -> dict[str, dict]:
    """Per joint: the generic MLP's test eta (:class:`EtaResult` as a dict) and its training
    record (epochs, best validation MSE in standardised units, seconds)."""
    torch.set_num_threads(threads)
    out: dict[str, dict] = {}
    for j, joint in enumerate(ts.joints):
        torch.manual_seed(seed * 1000 + j)
        gen = torch.Generator().manual_seed(seed * 1000 + j)
        raw = {s: _xy(ts, s, joint) for s in ("train", "validation", "test")}
        # standardised on the train split (zero mean, unit variance: a min-max range set by
        # rare extremes squeezes the bulk of dx1 into a sliver and slows learning)
        x_mu, x_sd = raw["train"][0].mean(0), raw["train"][0].std(0) + 1e-12
        y_mu, y_sd = raw["train"][1].mean(0), raw["train"][1].std(0) + 1e-12
        (xtr, ytr), (xva, yva), (xte, _) = (
            (
                torch.as_tensor((x - x_mu) / x_sd, dtype=torch.float32),
                torch.as_tensor((y - y_mu) / y_sd, dtype=torch.float32),
            )
            for x, y in raw.values()
        )
        net = _mlp(xtr.shape[1], width)
        opt = torch.optim.Adam(net.parameters(), lr)
        plateau = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=0.5, patience=2)
        best, best_state, epochs = float("inf"), None, 0
        t0, budget = time.perf_counter(), time_budget / len(ts.joints)
        while time.perf_counter() - t0 < budget:
            net.train()
            for idx in torch.randperm(len(xtr), generator=gen).split(batch_size):
                loss = torch.mean((net(xtr[idx]) - ytr[idx]) ** 2)
                opt.zero_grad()
                loss.backward()
                opt.step()
            net.eval()
            with torch.no_grad():
                val = float(torch.mean((net(xva) - yva) ** 2))
            plateau.step(val)
            epochs += 1
            if val < best:
                best, best_state = val, {k: v.clone() for k, v in net.state_dict().items()}
        assert best_state is not None
        net.load_state_dict(best_state)
        with torch.no_grad():
            dx_hat = net(xte).double().numpy()[:, 0] * y_sd[0] + y_mu[0]
        dx = raw["test"][1][:, 0]
        if ts.meta["form"] == "continuous":
            dx_hat, dx = dx_hat * ts.period, dx * ts.period
        eta: EtaResult = prediction_accuracy(dx_hat, dx, min_change)
        out[joint] = {
            "eta": eta.to_dict(),
            "epochs": epochs,
            "best_val_mse": best,
            "seconds": time.perf_counter() - t0,
        }
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=2000)
    ap.add_argument("--duration", type=float, default=18.0, help="s per run")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--lags", type=int, default=12, help="periods of history per channel")
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--time-budget", type=float, default=420.0, help="s of training, all joints")
    ap.add_argument("--quanta", type=float, default=4.0, help="eta: exclude |dx| < quanta*q")
    ap.add_argument("--out", default="out/model", help="output folder")
    a = ap.parse_args(argv)
    machine = load_machine()
    runs = generate(PlantParams.from_machine(machine), a.runs, a.duration, a.seed)
    state_set = ceiling_state_set(a.lags)
    _, ts = excitation_training_set(
        runs, machine, seed=a.seed, form="discrete", state_set=state_set,
        preprocessing=Preprocessing(),  # the training CLI's default target filter
    )  # fmt: skip
    min_change = default_min_change(machine.plant.sensors.angle_quantum, a.quanta)
    result = predictability_ceiling(
        ts, min_change=min_change, seed=a.seed, width=a.width, time_budget=a.time_budget
    )
    report = {
        "command": " ".join(sys.argv) if argv is None else " ".join(argv),
        "runs": a.runs,
        "duration": a.duration,
        "seed": a.seed,
        "state_set": asdict(state_set),
        "features": len(ts.feature_names(ts.joints[0])) + 1,
        "min_change": min_change,
        "joints": result,
    }
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "eta_ceiling.json").write_text(json.dumps(report, indent=2))
    print(json.dumps({j: round(r["eta"]["eta"], 4) for j, r in result.items()}))


if __name__ == "__main__":
    main()
