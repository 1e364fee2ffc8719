"""The predictability reference of issue 5: every causal channel in, eta of dx1 out."""

from __future__ import annotations

import json

from revnm.machine import load_machine
from revnm_hil.plant import PlantParams
from revnm_tools.dataset import Recording, build_training_set
from revnm_tools.eta_ceiling import ceiling_state_set, main, predictability_ceiling
from revnm_tools.excitation import generate
from revnm_tools.metrics import prediction_accuracy


def test_state_set_reads_every_causal_channel() -> None:
    names = ceiling_state_set(3).names(("boom", "arm"), 0)
    for name in (
        "boom.x3[k-3]",
        "arm.x1[k-3]",
        "arm.p_rod[k]",
        "supply_pressure[k]",
        "displacement[k]",
        "boom.u[k-3]",
        "arm.u[k-1]",
    ):
        assert name in names
    assert not any(n.endswith(".u[k]") for n in names)  # u[k] is the input, not history


def test_ceiling_learns_the_angle_change() -> None:
    params = PlantParams.from_machine(load_machine())
    ts = build_training_set(
        Recording.from_excitation(generate(params, 40, 10.0, seed=3)),
        seed=0,
        form="discrete",
        state_set=ceiling_state_set(4),
    )
    # a fixed number of epochs, not a time budget: the same result on a busy computer
    out = predictability_ceiling(ts, min_change=7e-4, width=64, time_budget=None, epochs=30, jobs=2)
    # the joints' worker processes are single-threaded and seeded: the same fit in-process
    alone = predictability_ceiling(
        ts, min_change=7e-4, width=64, time_budget=None, epochs=30, jobs=1
    )
    assert {j: r["eta"] for j, r in out.items()} == {j: r["eta"] for j, r in alone.items()}
    for joint, r in out.items():
        assert r["epochs"] == 30 and r["best_val_mse"] > 0
        # better than the naive forecast "the next change is the last one"
        d = ts.data["test"][joint]
        x1, run = d["x"][:, 0], d["run"]
        same = run[1:] == run[:-1]
        naive = prediction_accuracy((x1[1:] - x1[:-1])[same], d["dx"][1:, 0][same], 7e-4)
        assert r["eta"]["eta"] > naive.eta, (joint, r["eta"]["eta"], naive.eta)


def test_cli_writes_the_report(tmp_path) -> None:
    main(
        [
            "--runs",
            "8",
            "--duration",
            "6",
            "--time-budget",
            "2",
            "--lags",
            "2",
            "--width",
            "32",
            "--out",
            str(tmp_path),
        ]
    )
    rep = json.loads((tmp_path / "eta_ceiling.json").read_text())
    assert set(rep["joints"]) == {"boom", "arm"} and rep["state_set"]["pressures"] == "all"
