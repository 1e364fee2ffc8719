"""The Table 2 evaluation: eq 33 on synthetic data with known answers, the boom-start rule,
the fair search, and one real closed-loop run (revnm-hil + revnm-daemon on loopback)."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from revnm.config import ConfigError
from revnm_daemon.config import SHIPPED_MODELS
from revnm_tools import evaluation as ev
from revnm_tools import tuning


def test_motion_start_ignores_noise_and_finds_the_first_move() -> None:
    rng = np.random.default_rng(1)
    quantum = ev.default_context().angle_quantum["boom"]
    still = 0.1 + np.round(rng.normal(0.0, 2 * quantum, 60) / quantum) * quantum
    assert ev.motion_start(still, quantum) is None  # 2 quanta of noise never start it
    ramp = np.concatenate([still, 0.1 + 0.002 * np.arange(1, 41)])
    # the first sample beyond 8 quanta (1.4 mrad) from the median start: 0.1 + 0.002 at 60
    assert ev.motion_start(ramp, quantum) == 60
    assert ev.motion_start(np.array([]), quantum) is None


def test_every_path_is_a_valid_task() -> None:
    for name, cfg in ev.PATHS.items():
        task = ev.build_task(cfg)
        assert math.isfinite(task.duration), name
        ref = ev.reference_path(task)
        assert ref.shape[1] == 2 and np.all(np.isfinite(ref))
    with pytest.raises(ConfigError):
        ev.build_task({"kind": "line", "start": [30.0, 0.0], "end": [7.0, 0.0], "duration": 5})


def test_reference_path_of_the_simulation_circle() -> None:
    ref = ev.reference_path(ev.build_task(ev.PATHS["simulation_circle"]))
    radius = np.linalg.norm(ref - np.array([6.80, -2.12]), axis=1)
    np.testing.assert_allclose(radius, 1.0, atol=1e-9)
    assert np.max(np.linalg.norm(np.diff(ref, axis=0), axis=1)) < 0.004  # dense: < 4 mm


def test_search_spends_exactly_the_budget_and_refines() -> None:
    """On a quadratic bowl the search uses the whole budget and ends near the minimum; an
    objective that always fails stops after the Sobol points and returns inf."""
    target = np.array([0.3, 0.7])

    def bowl(points):
        return [{"score": float(np.sum((x - target) ** 2))} for x in points]

    log = tuning.search(bowl, 2, 60, seed=0, base=np.array([0.5, 0.5]))
    assert len(log) == 60 and log[0]["phase"] == "base"
    assert min(e["score"] for e in log) < 0.003
    fails = tuning.search(lambda pts: [{"score": math.inf} for _ in pts], 2, 60, 0, None)
    assert len(fails) == tuning.sobol_points(60) and all(math.isinf(e["score"]) for e in fails)


def test_the_sobol_phase_is_a_quarter_of_the_budget() -> None:
    """A power of two, at most a quarter of the evaluations, 1-32; with a budget in machine
    minutes, a quarter of what it pays for at the starting point's cost."""
    assert [tuning.sobol_points(n) for n in (1, 4, 7, 8, 17, 60, 127, 128, 10**6)] == [
        1, 1, 1, 2, 4, 8, 16, 32, 32,
    ]  # fmt: skip

    def run(points):  # 100 machine s each: 30 minutes pay for 18
        return [{"score": float(np.sum(x**2)), "machine_s": 100.0} for x in points]

    budget = tuning.MachineBudget(30.0)
    log = tuning.search(
        run, 3, 10**6, 0, np.full(3, 0.5), stop=budget, batch=1, evaluations=budget.evaluations
    )
    phases = [e["phase"] for e in log]
    assert phases.count("sobol") == 4 and len(log) == 18  # the rest refined
    assert phases[0] == "base" and all(p.startswith("refine") for p in phases[5:])


def test_parameter_boxes_contain_the_shipped_gains() -> None:
    for kind, params in tuning.BOXES.items():
        section = tuning.controller_section(
            kind, params, tuning.unit_point(params, tuning.BASES[kind])
        )
        for p in params:
            if "." in p.key:
                name, joint = p.key.split(".")
                shipped = tuning.BASES[kind][name]["boom" if joint == "*" else joint]
                tuned = section[name]["boom" if joint == "*" else joint]
            else:  # one number for the controller
                shipped, tuned = tuning.BASES[kind][p.key], section[p.key]
            assert p.low < shipped < p.high or (not p.log and p.low <= shipped <= p.high)
            assert tuned == pytest.approx(shipped, rel=1e-5)


def test_a_warm_start_begins_at_the_tuned_file_and_fills_what_it_lacks(tmp_path: Path) -> None:
    assert tuning.starting_point("hybrid", "shipped") == tuning.BASES["hybrid"]
    tuned = dict(tuning.BASES["hybrid"], kp={"boom": 31.0, "arm": 12.0})
    del tuned["preview"]  # a file from before the parameter existed
    (tmp_path / "hybrid.yaml").write_text(yaml.safe_dump({"controller": tuned}))
    start = tuning.starting_point("hybrid", "tuned", tmp_path)
    assert start["kp"] == {"boom": 31.0, "arm": 12.0} and start["preview"] == 0.0
    with pytest.raises(tuning.BenchError, match="no tuned pd configuration"):
        tuning.starting_point("pd", "tuned", tmp_path)


def test_end_to_end_short_line_with_pd(tmp_path: Path) -> None:
    """Real processes: a 4 s line with the shipped PD gains; report files and sane numbers."""
    controller = tmp_path / "pd.yaml"
    controller.write_text(yaml.safe_dump({"name": "pd", "controller": tuning.BASES["pd"]}))
    ev.PATHS["short_line"] = {"kind": "line", "start": [7.6, -1.6], "end": [6.4, -2.6],
                              "duration": 4.0}  # fmt: skip
    out = tmp_path / "out"
    reports = []
    try:
        for _ in range(2):  # the second into the same folder, as a user reruns the demo
            code = ev.main(["--controllers", str(controller), "--paths", "short_line",
                            "--out", str(out)])  # fmt: skip
            assert code == 0
            reports.append(json.loads((out / "report.json").read_text()))
    finally:
        del ev.PATHS["short_line"]
    # the daemon appends to an existing telemetry file: the first run's rows must not be
    # read as part of the second (they were: a "hold" and twice the rows)
    (first,), (run,) = (r["runs"] for r in reports)
    assert abs(run["metrics"]["rows"] - first["metrics"]["rows"]) <= 2, (first, run)
    assert run["metrics"]["holds"] == 0, run
    assert run["metrics"]["path"] == pytest.approx(first["metrics"]["path"], rel=0.1), (first, run)
    assert run["ok"] and run["final_state"] == "done"
    m = run["metrics"]
    assert 0.0 < m["path"] <= m["trajectory"] < 0.5  # m; the nearest point is never farther
    assert m["rows"] > 40 and m["holds"] == 0 and 0.0 <= m["start_delay"] < 3.0
    assert "short_line" in (out / "table.md").read_text()
    for fig in ("joints", "cartesian", "input"):
        assert (out / f"{fig}-short_line.png").stat().st_size > 1000


def test_the_tuned_hybrid_belongs_to_the_shipped_model() -> None:
    """Gains are tuned for one model: retraining the shipped model needs a re-tune
    (tools/tune_gains.py hybrid ... --start tuned), which records the new model's sha256."""
    tuned = yaml.safe_load((ev.TUNED_DIR / "hybrid.yaml").read_text())
    shipped = (SHIPPED_MODELS / "excavator-39t.onnx").read_bytes()
    assert tuned["tuning"]["model_sha256"] == hashlib.sha256(shipped).hexdigest()


def test_an_error_keeps_its_start_and_its_reason_and_a_lost_port_is_rerun() -> None:
    PORT_TAKEN, RunResult, _rerun, error_text = (
        ev.PORT_TAKEN,
        ev.RunResult,
        ev._rerun,
        ev.error_text,
    )
    log = "revnm-daemon did not get ready: " + "{config}" * 500 + f' "error": "{PORT_TAKEN}"'
    text = error_text(RuntimeError(log))
    assert len(text) <= 2000 and text.startswith("RuntimeError: revnm-daemon did not get")
    assert text.endswith(f'"error": "{PORT_TAKEN}"') and " [...] " in text
    assert error_text(ValueError("short")) == "ValueError: short"

    def failed(error: str, startup: bool) -> RunResult:
        return RunResult("c", "p", "none", False, {}, error, Path("."), 1.0, [], None, startup)

    assert _rerun(failed(text, startup=True))
    assert not _rerun(failed(text, startup=False))  # a running daemon's error is its own
    assert not _rerun(failed("RuntimeError: revnm-daemon did not get ready: bad key", True))
    assert _rerun(failed('ended in fault: {"input": "tick_overrun"}', False))
