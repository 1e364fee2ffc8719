"""Learning a repeated task's feedforward (revnm_tools.pass_learning): the update law on
synthetic errors, and passes on the bench through real processes (revnm-hil, revnm-daemon)."""

from __future__ import annotations

import json
import subprocess
import sys
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest

from revnm.control.learning import LearnedFeedforward, load_learned
from revnm.machine import load_machine
from revnm_tools.evaluation import PATHS, build_task, default_context, read_telemetry
from revnm_tools.pass_learning import (
    LearningSettings,
    _weight_along,
    check_applied,
    learn,
    pass_error,
)

MACHINE = load_machine()
KP = np.array([20.0, 15.0])
DIRECTION = np.array([1.0, -1.0])
TOOL = Path(__file__).resolve().parents[2] / "tools" / "learn_pass.py"


def empty(duration: float = 4.0) -> LearnedFeedforward:
    return LearnedFeedforward.empty(MACHINE, {"kind": "pd"}, {"kind": "line"}, duration)


def test_a_steady_error_becomes_gain_kp_times_it_on_the_valve_side() -> None:
    t = empty()
    times = t.times
    error = np.tile([0.01, 0.01], (len(times), 1))  # rad: both joints behind their reference
    new = learn(t, times, error, KP, DIRECTION, LearningSettings(gain=0.3))
    np.testing.assert_allclose(new.values[:, 0], 0.3 * 20.0 * 0.01, atol=1e-9)
    np.testing.assert_allclose(new.values[:, 1], -0.3 * 15.0 * 0.01, atol=1e-9)  # arm: -1
    assert new.passes == 1 and new.history[0]["joint_rmse"] == {"boom": 0.01, "arm": 0.01}
    again = learn(new, times, error, KP, DIRECTION, LearningSettings(gain=0.3))
    np.testing.assert_allclose(again.values[:, 0], 2 * 0.06, atol=1e-9)  # it accumulates


def test_the_lead_reads_the_error_that_far_ahead() -> None:
    t = empty()
    times = t.times
    step = np.where(times >= 2.0, 0.01, 0.0)
    error = np.stack([step, np.zeros_like(step)], axis=1)
    new = learn(t, times, error, KP, DIRECTION, LearningSettings(lead=0.3, cutoff=4.0))
    half = times[np.argmax(new.values[:, 0] >= 0.5 * new.values[-1, 0])]
    assert half == pytest.approx(1.7, abs=0.06)  # the step, 0.3 s earlier (zero phase)


def test_the_low_pass_drops_what_does_not_repeat() -> None:
    t = empty()
    times = t.times
    noise = 0.01 * np.sin(2 * np.pi * 6.0 * times)  # 6 Hz: well above the 1 Hz cutoff
    error = np.stack([noise, noise], axis=1)
    new = learn(t, times, error, KP, DIRECTION, LearningSettings(lead=0.0))
    unfiltered = 0.3 * 20.0 * 0.01
    assert np.max(np.abs(new.values[10:-10, 0])) < 0.01 * unfiltered


def test_the_table_stays_within_its_limit() -> None:
    t = empty()
    error = np.tile([1.0, -1.0], (len(t.times), 1))
    new = learn(t, t.times, error, KP, DIRECTION, LearningSettings(limit=0.3))
    assert np.max(np.abs(new.values)) == pytest.approx(0.3)


def test_along_weight_zero_keeps_only_the_error_across_the_path() -> None:
    ctx = default_context()
    q = np.array([[0.1, -1.5], [0.2, -1.2]])
    jac = ctx.kin.tip_jacobian(q)
    pd = np.array([[-0.3, 0.0], [0.0, 0.2]])  # moving along x, then along y
    along = np.linalg.solve(jac, np.array([[1e-3, 0.0], [0.0, 1e-3]])[..., None])[..., 0]
    across = np.linalg.solve(jac, np.array([[0.0, 1e-3], [1e-3, 0.0]])[..., None])[..., 0]
    np.testing.assert_allclose(_weight_along(along, q, pd, ctx, 0.0), 0.0, atol=1e-15)
    np.testing.assert_allclose(_weight_along(across, q, pd, ctx, 0.0), across, atol=1e-15)
    np.testing.assert_allclose(_weight_along(along, q, pd, ctx, 0.5), 0.5 * along, atol=1e-15)
    still = np.zeros((2, 2))  # no direction at rest: the whole error counts
    np.testing.assert_allclose(_weight_along(along, q, still, ctx, 0.0), along, atol=1e-15)


def test_settings_are_checked() -> None:
    for bad in ({"gain": 0.0}, {"lead": -0.1}, {"cutoff": 6.0}, {"along_weight": 2.0},
                {"limit": 0.9}):  # fmt: skip
        with pytest.raises(ValueError):
            LearningSettings(**bad)


@pytest.fixture(scope="module")
def bench(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two passes and one test seed of the short stroke on the bench (real processes)."""
    out = tmp_path_factory.mktemp("learning")
    done = subprocess.run(
        [sys.executable, str(TOOL), "bench", "--paths", "short_stroke", "--passes", "2",
         "--test-seeds", "100", "--out", str(out)],
        check=False, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    assert "| short_stroke |" in done.stdout
    return out


def test_bench_passes_drive_the_table_they_learned(bench: Path) -> None:
    report = json.loads((bench / "report.json").read_text())
    (path,) = report["paths"]
    assert [p["final_state"] for p in path["passes"]] == ["done", "done"]
    assert [p["seed"] for p in path["passes"]] == [0, 1]
    for name in ("none", "learned"):
        assert path["test"][name][0]["final_state"] == "done"
        assert 0.0 < path[name]["path"]["mean"] < 0.05  # m: a real figure of a real run
    table = load_learned(bench / "short_stroke" / "tables" / "pass1.json", MACHINE)
    assert table.passes == 1 and np.max(np.abs(table.values)) > 1e-3
    ctx = default_context()
    task = build_task(PATHS["short_stroke"], ctx)
    tel = read_telemetry(bench / "short_stroke" / "pass1" / "telemetry-0.csv")
    check_applied(tel, table, task, ctx)  # what the daemon added is the table
    assert np.max(np.abs(np.asarray(tel["learnedboom"], float)[tel["state"] == "running"])) > 0
    times, error = pass_error(tel, task, ctx)
    assert np.all(np.diff(times) > 0) and error.shape == (len(times), 2)
    learned = load_learned(bench / "short_stroke" / "tables" / "learned.json", MACHINE)
    assert learned.passes == 2 and [h["seed"] for h in learned.history] == [0, 1]


def test_update_learns_one_pass_and_refuses_a_pass_it_did_not_drive(
    bench: Path, tmp_path: Path
) -> None:
    run0, run1 = bench / "short_stroke" / "pass0", bench / "short_stroke" / "pass1"
    table = tmp_path / "short.json"

    def update(run: Path) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, str(TOOL), "update", "--config", str(run / "daemon.yaml"),
             "--telemetry", str(run / "telemetry-0.csv"), "--table", str(table)],
            check=False, capture_output=True, text=True, timeout=120,
        )  # fmt: skip

    first = update(run0)
    assert first.returncode == 0, first.stderr
    assert "pass 0: joint RMSE boom" in first.stdout and "restart the daemon" in first.stdout
    ours = load_learned(table, MACHINE)
    bench_table = load_learned(bench / "short_stroke" / "tables" / "pass1.json", MACHINE)
    np.testing.assert_array_equal(ours.values, bench_table.values)  # the same update
    before = table.read_bytes()
    # pass 1 ran with this table: learning from it again is right ...
    # ... but pass 0's telemetry did not run with it: refused, the table left alone
    again = update(run0)
    assert again.returncode == 2
    assert "has no learned columns" in again.stderr and table.read_bytes() == before
    assert update(run1).returncode == 0


def test_on_a_repeatable_plant_the_passes_converge() -> None:
    """A lagging valve-cylinder (rate = 0.5 x command, a 0.15 s valve lag) under a P
    controller leaves a tracking error that repeats exactly: the table learns it away."""
    t = empty(4.0)
    dt, kp = 0.05, np.array([20.0, 15.0])
    times = np.arange(0.0, 4.0 + 1e-9, dt)
    q_ref = np.stack([0.1 * (1 - np.cos(1.5 * times)), -0.08 * (1 - np.cos(2.0 * times))], 1)

    def drive(table: LearnedFeedforward) -> np.ndarray:
        q, spool, errors = q_ref[0].copy(), np.zeros(2), []
        for k, s in enumerate(times):
            e = q_ref[k] - q
            errors.append(e)
            u = DIRECTION * kp * e + np.array(table.at(float(s)))
            spool += (u - spool) * dt / 0.15
            q = q + DIRECTION * 0.5 * spool * dt
        return np.array(errors)

    rmse = []
    for _ in range(6):
        error = drive(t)
        rmse.append(float(np.sqrt(np.mean(error**2))))
        t = learn(t, times, error, kp, DIRECTION, LearningSettings())
    assert rmse[-1] < 0.3 * rmse[0], rmse
    assert all(b < a for a, b in pairwise(rmse)), rmse  # every pass better
