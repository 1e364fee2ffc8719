"""The refinement's joint moves (parameters that pay only together, moved at once) and its
pattern move (on in a direction while it improves): :func:`revnm_tools.tuning.search`."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from revnm_tools import tuning

DIAGONAL = ("diagonal", np.array([1.0, 1.0, 0.0, 0.0, 0.0, 0.0]))


def valley(points: list[np.ndarray]) -> list[dict[str, float]]:
    """A narrow valley along x0 = x1 down to (0.8, 0.8), four more dimensions a shallow bowl
    around 0.5: one coordinate's step of 1/8 off the valley's floor costs 400 / 64 = 6.25,
    far more than it gains along it, so only a move of x0 and x1 together goes down it."""
    scores = [
        400.0 * (x[0] - x[1]) ** 2 + (x[0] + x[1] - 1.6) ** 2 + 0.01 * np.sum((x[2:] - 0.5) ** 2)
        for x in points
    ]
    return [{"score": float(s)} for s in scores]


def test_a_joint_move_goes_down_a_valley_the_coordinates_cannot() -> None:
    base = np.array([0.3, 0.3, 0.5, 0.5, 0.5, 0.5])
    alone = tuning.search(valley, 6, 30, seed=0, base=base)
    moved = tuning.search(valley, 6, 30, seed=0, base=base, moves=[DIAGONAL])
    assert len(alone) == len(moved) == 30
    start = valley([base])[0]["score"]
    best_alone = min(e["score"] for e in alone)
    best_moved = min(e["score"] for e in moved)
    assert best_alone > 0.5 * start  # the coordinates (and 8 Sobol points) barely move
    assert best_moved < 0.01 * start  # the diagonal reaches the valley's bottom
    best = min(moved, key=lambda e: e["score"])
    assert best["phase"].startswith("refine") and "diagonal" in best["phase"]
    np.testing.assert_allclose(best["x"][:2], [0.8, 0.8], atol=0.07)


def test_the_joint_move_comes_first_in_every_round_and_steps_on_while_it_improves() -> None:
    base = np.array([0.3, 0.3, 0.5, 0.5, 0.5, 0.5])
    log = tuning.search(valley, 6, 20, seed=0, base=base, moves=[DIAGONAL], names="abcdef")
    refined = [e for e in log if e["phase"].startswith("refine")]
    # the first round: the move's two steps first, then on (+1/8 each) while it improved
    assert [e["phase"] for e in refined[:2]] == ["refine step 0.125 diagonal"] * 2
    on = [e for e in refined if e["phase"] == "refine step 0.125 diagonal on"]
    assert [round(e["x"][0], 6) for e in on] == [0.55, 0.675, 0.8, 0.925]  # the last is worse
    assert on[-1]["score"] > on[-2]["score"]
    # then the coordinates, by their names
    after = refined[2 + len(on)]
    assert after["phase"] == "refine step 0.125 a"


def slope(points: list[np.ndarray]) -> list[dict[str, float]]:
    return [{"score": float(1.0 - x[0])} for x in points]  # better all the way to 1


def test_a_pattern_move_on_one_coordinate_stops_at_the_box_edge() -> None:
    log = tuning.search(slope, 1, 12, seed=0, base=np.array([0.0]), pattern="all")
    best = min(log, key=lambda e: e["score"])
    assert best["x"] == [1.0] and math.isclose(best["score"], 0.0)
    assert best["phase"] == "refine step 0.125 x0 on"  # stepped on, clipped to the box's edge
    assert [e["x"] for e in log].count([1.0]) == 1  # and never run again


def test_by_default_only_a_joint_move_is_stepped_on() -> None:
    """``pattern="joint"``: a parameter's step is not followed up; without joint moves the
    refinement is the one-parameter search it was (one step per direction and round)."""
    log = tuning.search(slope, 1, 12, seed=0, base=np.array([0.0]))
    assert not any(e["phase"].endswith(" on") for e in log)
    refined = [e for e in log if e["phase"].startswith("refine")]
    assert [e["phase"] for e in refined[:2]] == ["refine step 0.125 x0"] * 2
    # the round improved: the next one steps again from the new best, as a round of its own
    assert refined[2]["phase"] == "refine step 0.125 x0" and refined[2]["x"] == [1.0]


def test_only_the_boxes_with_the_pressure_feedback_have_the_damping_with_gain_move() -> None:
    for kind, params in tuning.BOXES.items():
        moves = tuning.joint_moves(kind)
        if "pressure_gain.boom" not in {p.key for p in params}:
            assert moves == [], kind
            continue
        assert [m.name for m in moves] == ["damping with gain"], kind
        v = moves[0].vector(params)
        weights = {p.key: w for p, w in zip(params, v, strict=True) if w}
        assert weights == {
            "pressure_gain.boom": 1.0, "pressure_gain.arm": 1.0,
            "kp.boom": pytest.approx(1 / 3), "kp.arm": pytest.approx(1 / 3),
        }, kind  # fmt: skip


def test_one_step_of_the_move_is_the_documented_factors() -> None:
    """One refinement step (1/8) moves the pressure gains x 1.78 and the kp x 1.14: the 39 t's
    grid pair (pressure gain x 3, kp x 1.3) is two steps."""
    params = tuning.BOXES["hybrid_contour"]
    (move,) = tuning.joint_moves("hybrid_contour")
    start = tuning.unit_point(params, tuning.BASES["hybrid_contour"])
    two = tuning.controller_section(
        "hybrid", params, start + 2 * tuning.FIRST_STEP * move.vector(params)
    )
    base = tuning.BASES["hybrid_contour"]
    for joint in ("boom", "arm"):
        gain = two["pressure_gain"][joint] / base["pressure_gain"][joint]
        assert gain == pytest.approx(100**0.25, rel=1e-4)  # 3.16
        assert two["kp"][joint] / base["kp"][joint] == pytest.approx(25 ** (0.25 / 3), rel=1e-4)


def test_a_tuning_records_its_joint_moves(tmp_path: Path, monkeypatch) -> None:
    """tune() hands the box's moves to the search and says so in the file and the log (the
    closed loop replaced by a bowl around the start: this checks the wiring, not a machine)."""
    params = tuning.BOXES["hybrid_damped"]
    target = tuning.unit_point(params, tuning.BASES["hybrid_damped"]) + 0.1

    def objective(kind, params, *args, **kwargs):
        def run(points):
            return [
                {"score": float(np.sum((x - target) ** 2)), "path": 0.0, "trajectory": 0.0,
                 "controller": tuning.controller_section("hybrid", params, x), "n": i}
                for i, x in enumerate(points)
            ]  # fmt: skip

        return run

    monkeypatch.setattr(tuning, "make_objective", objective)
    tuning.tune("hybrid_damped", budget=12, out_dir=tmp_path, work=tmp_path / "work")
    record = json.loads((tmp_path / "hybrid_damped.json").read_text())
    assert record["joint_moves"][0]["name"] == "damping with gain"
    phases = [e["phase"] for e in record["evaluations"]]
    first = phases.index(next(p for p in phases if p.startswith("refine")))
    assert phases[first] == "refine step 0.125 damping with gain"
    assert record["pattern"] == "joint"
    text = (tmp_path / "hybrid_damped.yaml").read_text()
    assert "joint moves first, damping with gain (pressure_gain.boom x1" in text
    assert "pattern moves along the joint moves" in text and "--pattern" not in text
    assert yaml.safe_load(text)["controller"]["kind"] == "hybrid"
