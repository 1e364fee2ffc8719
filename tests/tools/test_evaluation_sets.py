"""The evaluation's path sets (tuning / held-out / shipped), the start rule on short and
grading paths, the path error's band powers and the seed-aggregated table: synthetic
telemetry and synthetic sinusoids, no processes."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from revnm.control.derived import derive_defaults
from revnm.control.trajectory import SIMULATION_CIRCLE
from revnm_tools import evaluation as ev
from revnm_tools import path_sets, tuning
from revnm_tools.metrics import band_powers, polyline_distance, polyline_projection

PERIOD = 0.05  # s: the 39 t's sampling period (20 Hz telemetry)


# --- the sets ---------------------------------------------------------------------------------


def test_the_tuner_scores_exactly_the_tuning_set() -> None:
    assert path_sets.PATH_SETS["tuning"] == tuning.OBJECTIVE_PATHS
    held = set(path_sets.PATH_SETS["held_out"])
    assert not held & set(tuning.OBJECTIVE_PATHS)
    assert not held & set(path_sets.PATH_SETS["shipped"])
    assert list(ev.PATHS) == list(path_sets.paths_of("all"))  # every set's path is a bench path
    assert path_sets.set_of("grading") == "held_out" and path_sets.set_of("line") == "shipped"
    assert path_sets.set_of("lift_stroke") == "tuning"


def test_the_tuning_set_starts_joints_from_rest_slowly_and_drives_them_near_their_limits() -> None:
    """The tuning set's strokes are what the circles lack: a joint near its rate limit (the
    lift stroke) and slow joints from rest (the S curve, both joints below half their limits),
    rest to rest; none of them is a held-out path moved or renamed."""
    ctx = ev.default_context()
    limit = derive_defaults(ctx.machine).collection_max_rate
    assert path_sets.TUNING[:2] == path_sets.PAPER_CIRCLES
    fast = ev._peak_joint_rates(ctx, ev.PATHS["lift_stroke"])
    assert max(fast[j] / limit[j] for j in limit) >= 0.95 * path_sets.FAST_RATE_SHARE
    slow = ev._peak_joint_rates(ctx, ev.PATHS["s_curve"])
    assert max(slow[j] / limit[j] for j in limit) < 1 / 2.0
    for name in path_sets.TUNING_SHAPES:
        task = ev.build_task(ev.PATHS[name], ctx)
        for tau in (0.0, task.duration):
            assert np.allclose(task.sample(tau).qd, 0.0), (name, tau)
        mine = ev.reference_path(task, 0.05)
        for other in path_sets.HELD_OUT:
            theirs = ev.reference_path(ev.build_task(ev.PATHS[other], ctx), 0.05)
            assert np.max(polyline_distance(mine, theirs)) > 0.3, (name, other)


def test_select_paths_by_set_and_by_name() -> None:
    assert ev.select_paths(None, None) == list(path_sets.paths_of("all"))
    assert ev.select_paths("held_out", None) == list(path_sets.PATH_SETS["held_out"])
    assert ev.select_paths(None, ["line", "line"]) == ["line"]
    assert ev.select_paths("tuning", ["grading"]) == [*path_sets.PATH_SETS["tuning"], "grading"]


def test_seeds_are_the_benchs(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        ev.main(["--cab", "127.0.0.1:9", "--controllers", "pd", "--seeds", "0", "1"])
    assert exc.value.code == 2 and "--seeds are the bench's" in capsys.readouterr().err


def test_held_out_paths_are_varied_valid_and_inside_the_39t_workspace() -> None:
    ctx = ev.default_context()
    held = {k: ev.PATHS[k] for k in path_sets.PATH_SETS["held_out"]}
    assert len(held) >= 6
    assert {c["kind"] for c in held.values()} == {"line", "circle", "cartesian_spline"}
    durations = {}
    for name, cfg in held.items():
        task = ev.build_task(cfg, ctx)  # the daemon's checks: reach, soft limits
        assert ev._task_margin(ctx, cfg) >= ev.WORKSPACE_MARGIN, name
        durations[name] = task.duration
    assert min(durations.values()) < 3.0  # a short path: the start rule must score it
    g = held["grading"]
    assert g["start"][1] == g["end"][1]  # constant height
    assert 3.0 <= abs(g["end"][0] - g["start"][0]) <= 4.0
    w = held["wall"]
    assert w["start"][0] == w["end"][0]  # vertical
    assert held["large_circle"]["radius"] > 1.0 > held["small_circle"]["radius"]
    assert held["large_circle"]["center"][1] < SIMULATION_CIRCLE["center"][1]  # low
    assert held["dig_pass"] != ev.PATHS["dig"]


def test_the_bench_paths_are_the_workspace_placement_and_the_fast_strokes_near_the_limit() -> None:
    """On the 39 t, the held-out set and the tuning strokes around the paper's simulation
    circle are what placed_paths derives (the fast strokes' durations from the joint rate limits the
    controller side knows); the fastest joint of each fast stroke peaks at FAST_RATE_SHARE of
    its limit (within the 0.05 s rounding of the duration)."""
    ctx = ev.default_context()
    center = tuple(SIMULATION_CIRCLE["center"])
    derived = ev.placed_paths(ctx, center, float(SIMULATION_CIRCLE["radius"]))
    assert derived == {k: ev.PATHS[k] for k in path_sets.PLACED}
    limit = derive_defaults(ctx.machine).collection_max_rate
    for name in ev.BENCH_FAST_DURATIONS:
        peak = ev._peak_joint_rates(ctx, ev.PATHS[name])
        share = max(peak[j] / limit[j] for j in limit)
        assert 0.95 * path_sets.FAST_RATE_SHARE <= share <= path_sets.FAST_RATE_SHARE, (name, peak)
    # the workspace placement on the 39 t (its simulation circle 3 mm off the paper's) agrees
    placed = ev.workspace_paths(ctx)
    for name in path_sets.PLACED:
        a = ev.reference_path(ev.build_task(placed[name], ctx), 0.05)
        b = ev.reference_path(ev.build_task(ev.PATHS[name], ctx), 0.05)
        assert np.max(polyline_distance(a, b)) < 0.02, name


def test_a_placed_path_that_fits_nowhere_is_named_with_its_set() -> None:
    ctx = ev.default_context()
    with pytest.raises(ValueError, match="tuning path lift_stroke"):
        ev.placed_paths(ctx, (30.0, 0.0), 1.0)  # out of reach wherever it shrinks


# --- the start rule ---------------------------------------------------------------------------


def synthetic_run(name: str, lag: float, tail: int = 10) -> tuple[np.ndarray, object]:
    """Telemetry of a run of bench path ``name`` that follows its reference ``lag`` s late,
    quantised like the inclinometers, starting at the task's start (no approach), RUNNING
    until the task ends and ``done`` for ``tail`` rows after."""
    ctx = ev.default_context()
    task = ev.build_task(ev.PATHS[name], ctx)
    quantum = ctx.angle_quantum["boom"]
    n = math.floor(task.duration / PERIOD) + 1
    rows = []
    for k in range(n + tail):
        tau = min(k * PERIOD, task.duration)
        ref = task.sample(tau)
        q = task.sample(min(max(0.0, k * PERIOD - lag), task.duration)).q
        q = np.round(q / quantum) * quantum
        state = "running" if k < n else "done"
        rows.append((k * PERIOD, tau, state, *ref.p, *q, *ref.q))
    dtype = [("t", float), ("tau", float), ("state", "U16"), ("p_refx", float),
             ("p_refy", float), ("qboom", float), ("qarm", float), ("q_refboom", float),
             ("q_refarm", float)]  # fmt: skip
    return np.array(rows, dtype=dtype), task


def test_counting_starts_with_the_earliest_joint_on_a_grading_stroke() -> None:
    """The grading stroke barely moves the boom: counting from the boom's start left out
    0.35 s more than the arm's (1.5 s on the bench); the earliest joint counts."""
    tel, task = synthetic_run("grading", lag=0.2)
    q = np.stack([tel["qboom"], tel["qarm"]], -1)[tel["state"] == "running"]
    quantum = ev.default_context().angle_quantum["boom"]
    boom, arm = (ev.motion_start(q[:, k], quantum) for k in range(2))
    assert arm < boom
    m = ev.evaluate_telemetry(tel, task)
    assert m["start_delay"] == pytest.approx(arm * PERIOD)
    assert m["rows"] == len(q) - arm
    assert m["path"] < 1e-3  # the lagging tip stays on the path ...
    assert m["trajectory"] > 0.02  # ... but 0.2 s behind the reference


def test_a_stroke_shorter_than_3_s_is_scored() -> None:
    """2.35 s of stroke = 48 rows: the old rule (boom start, 40 rows) refused it with "only
    36 rows after the boom started"; now the arm's start and half the task's rows."""
    tel, task = synthetic_run("short_stroke", lag=0.3)
    assert task.duration < 3.0
    assert ev.min_rows(task) == math.floor(task.duration / PERIOD) // 2 < ev.MIN_ROWS
    q = np.stack([tel["qboom"], tel["qarm"]], -1)[tel["state"] == "running"]
    quantum = ev.default_context().angle_quantum["boom"]
    boom, arm = (ev.motion_start(q[:, k], quantum) for k in range(2))
    assert len(q) - boom < ev.MIN_ROWS  # what the old rule counted: refused
    m = ev.evaluate_telemetry(tel, task)
    assert m["rows"] == len(q) - min(boom, arm)
    assert ev.min_rows(task) <= m["rows"] < ev.MIN_ROWS
    # a run cut after a third of the stroke still is refused, with the reason
    running = np.flatnonzero(tel["state"] == "running")
    cut = tel.copy()
    cut["state"][running[len(running) // 3] :] = "done"
    with pytest.raises(ValueError, match=r"rows after the first joint started \(needs 23\)"):
        ev.evaluate_telemetry(cut, task)


def test_a_joint_the_reference_does_not_move_never_starts_counting() -> None:
    """Noise on a joint the task holds still must not start counting early."""
    ctx = ev.default_context()
    n, quantum = 80, ctx.angle_quantum["boom"]
    rng = np.random.default_rng(3)
    q_ref = np.stack([np.full(n, 0.1), -1.5 + 0.01 * np.clip(np.arange(n) - 40, 0, None)], -1)
    q = q_ref.copy()
    q[:, 0] += np.round(rng.normal(0, 3 * quantum, n) / quantum) * quantum  # boom: noise only
    q[5, 0] += 20 * quantum  # one spike on the still boom
    start, moving = ev.counting_start(q, q_ref, ctx)
    assert moving == ["arm"]
    assert start == 41  # the arm's first step beyond 8 quanta (1.4 mrad: 0.01 rad at row 41)


# --- band powers, cross-track ----------------------------------------------------------------


@pytest.mark.parametrize("seconds", [20.0, 2.5])
def test_a_2_hz_sine_puts_its_power_in_the_1_3_hz_band(seconds: float) -> None:
    t = np.arange(0.0, seconds, PERIOD)
    amplitude = 1.7  # cm
    x = 0.4 + amplitude * np.sin(2 * np.pi * 2.0 * t + 0.3)  # an offset is no band power
    p = band_powers(x, 1.0 / PERIOD)
    assert p["1-3 Hz"] == pytest.approx(amplitude**2 / 2, rel=0.03)
    assert p["0.2-1 Hz"] < 0.01 * p["1-3 Hz"]


def test_a_half_hertz_sine_lands_in_the_slow_band_and_powers_add() -> None:
    t = np.arange(0.0, 30.0, PERIOD)
    x = 2.0 * np.sin(2 * np.pi * 0.5 * t) + 0.5 * np.sin(2 * np.pi * 1.6 * t)
    p = band_powers(x, 1.0 / PERIOD)
    assert p["0.2-1 Hz"] == pytest.approx(2.0, rel=0.03)
    assert p["1-3 Hz"] == pytest.approx(0.125, rel=0.03)
    assert all(math.isnan(v) for v in band_powers(x[:5], 20.0).values())


def test_signed_cross_track_and_arc_length() -> None:
    line = np.array([[0.0, 0.0], [1.0, 0.0], [3.0, 0.0]])
    pts = np.array([[0.5, 0.2], [2.0, -0.1], [-1.0, 0.0], [3.0, 0.3]])
    signed, arc = polyline_projection(pts, line)
    np.testing.assert_allclose(signed, [0.2, -0.1, 1.0, 0.3])  # + left of travel (along +x)
    np.testing.assert_allclose(arc, [0.5, 2.0, 0.0, 3.0])
    np.testing.assert_allclose(polyline_distance(pts, line), np.abs(signed))


# --- the table -----------------------------------------------------------------------------


def fake_result(controller: str, path: str, seed: int, value: float, ok: bool = True):
    metrics = {"path": value, "trajectory": 3 * value,
               "path_power_cm2": {"0.2-1 Hz": value * 10, "1-3 Hz": value * 20}}  # fmt: skip
    return ev.RunResult(controller, path, "none", ok, metrics if ok else {}, None if ok else "x",
                        Path("/nonexistent"), 1.0, [0, 0], "done", seed=seed)  # fmt: skip


def test_the_table_splits_the_sets_and_reports_mean_and_spread_over_seeds() -> None:
    specs = [ev.ControllerSpec("pdc", {"kind": "pd_compensated"}),
             ev.ControllerSpec("hyb", {"kind": "hybrid"})]  # fmt: skip
    results = []
    for seed, (h, p) in enumerate([(0.010, 0.020), (0.012, 0.022), (0.014, 0.024)]):
        for path in ("simulation_circle", "grading"):
            results += [fake_result("hyb", path, seed, h), fake_result("pdc", path, seed, p)]
    results.append(fake_result("hyb", "wall", 0, 0.0, ok=False))
    results.append(fake_result("pdc", "wall", 0, 0.02))
    md = ev.table_markdown(results, specs)
    tuning_part, held_part = md.split("**Held-out set")
    assert "**Tuning set" in tuning_part and "simulation_circle" in tuning_part
    assert "grading" not in tuning_part and "simulation_circle" not in held_part
    row = next(line for line in held_part.splitlines() if line.startswith("| grading | Hybrid"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    # path cm mean (min-max), trajectory, powers, ratios of the means 1.2 / 2.2 and 3.6 / 6.6
    assert cells[2:] == ["1.20 (1.00-1.40)", "3.60 (3.00-4.20)", "0.12 (0.1-0.14)",
                         "0.24 (0.2-0.28)", "0.55", "0.55"]  # fmt: skip
    assert "failed [0/1 scored]" in held_part
    # under the table: the largest and mean ratio over the set's paths (wall: no hybrid score)
    assert ("hybrid / PD-comp over 1 of 2 paths: path largest 0.55 (grading), mean 0.55; "
            "trajectory largest 0.55 (grading), mean 0.55") in held_part  # fmt: skip
    agg = {(a["path"], a["controller"]): a for a in ev.aggregate(results)}
    st = agg[("grading", "hyb")]["stats"]["path"]
    assert st["std"] == pytest.approx(np.std([0.010, 0.012, 0.014]))
    assert agg[("grading", "hyb")]["seeds"] == [0, 1, 2]


def test_end_to_end_a_short_stroke_over_two_seeds(tmp_path: Path) -> None:
    """Real processes: the 2.35 s held-out stroke with the shipped PD gains under HIL seeds 0
    and 1: both scored (the old rule refused such runs), the table's spread over the seeds,
    every run in report.json, the straight path's deviation figure."""
    controller = tmp_path / "pd.yaml"
    controller.write_text(yaml.safe_dump({"name": "pd", "controller": tuning.BASES["pd"]}))
    out = tmp_path / "out"
    code = ev.main(["--controllers", str(controller), "--paths", "short_stroke",
                    "--seeds", "0", "1", "--out", str(out)])  # fmt: skip
    report = json.loads((out / "report.json").read_text())
    assert code == 0, report["runs"]
    runs = report["runs"]
    assert [r["seed"] for r in runs] == [0, 1] and all(r["ok"] for r in runs), runs
    assert {Path(r["folder"]).name for r in runs} == {"none-short_stroke-pd-seed0",
                                                      "none-short_stroke-pd-seed1"}  # fmt: skip
    for r in runs:
        m = r["metrics"]
        assert 23 <= m["rows"] <= 48 and r["path_set"] == "held_out"
        assert 0.0 < m["path"] <= m["trajectory"] < 0.5
        assert set(m["path_power_cm2"]) == {"0.2-1 Hz", "1-3 Hz"}
    assert runs[0]["metrics"]["path"] != runs[1]["metrics"]["path"]  # the seeds' noise differs
    (agg,) = report["aggregate"]
    assert agg["seeds"] == [0, 1] and agg["ok"] == 2
    table = (out / "table.md").read_text()
    assert "**Held-out set" in table and "HIL seeds 0, 1: mean (min-max)" in table
    assert (out / "deviation-short_stroke.png").stat().st_size > 1000


def test_the_damped_hybrid_is_compared_with_the_damped_pd_comp() -> None:
    damping = {"pressure_gain": {"boom": 0.1, "arm": 0.0}}
    specs = [ev.ControllerSpec("pdc", {"kind": "pd_compensated"}),
             ev.ControllerSpec("hyb", {"kind": "hybrid"}),
             ev.ControllerSpec("pdc_d", {"kind": "pd_compensated", **damping}),
             ev.ControllerSpec("hyb_d", {"kind": "hybrid", "pressure_gain": 0.0,
                                         "disturbance_gain": 0.2})]  # fmt: skip
    assert [s.damped for s in specs] == [False, False, True, True]
    assert specs[3].label == "Hybrid controller + damping"
    values = {"pdc": 0.020, "hyb": 0.010, "pdc_d": 0.016, "hyb_d": 0.012}
    results = [fake_result(name, "grading", 0, v) for name, v in values.items()]
    md = ev.table_markdown(results, specs)
    rows = [line for line in md.splitlines() if line.startswith("| grading |")]
    assert [r.split("|")[2].strip() for r in rows] == [  # undamped first, Table 2's order
        "Hybrid controller (`hyb`)", "PD with compensation (`pdc`)",
        "Hybrid controller + damping (`hyb_d`)", "PD with compensation + damping (`pdc_d`)",
    ]  # fmt: skip
    ratios = [[c.strip() for c in r.strip(" |").split("|")][-2:] for r in rows]
    assert ratios[0] == ["0.50", "0.50"] and ratios[2] == ["0.75", "0.75"]
    assert "hybrid / PD-comp over 1 of 1 paths: path largest 0.50" in md
    assert "hybrid / PD-comp, both with damping, over 1 of 1 paths: path largest 0.75" in md


def test_the_contour_variants_are_a_third_pair_after_the_damped_one() -> None:
    damping = {"pressure_gain": 0.1}
    contour = {**damping, "contour_gain": {"boom": 0.5, "arm": 0.0}, "contour_ki": 0.0}
    specs = [ev.ControllerSpec("hyb_c", {"kind": "hybrid", **contour}),
             ev.ControllerSpec("pdc_d", {"kind": "pd_compensated", **damping}),
             ev.ControllerSpec("pdc_c", {"kind": "pd_compensated", **contour}),
             ev.ControllerSpec("hyb_d", {"kind": "hybrid", **damping}),
             ev.ControllerSpec("hyb_off", {"kind": "hybrid", "contour_gain": 0.0})]  # fmt: skip
    assert [s.options for s in specs] == [("damping", "contour"), ("damping",),
                                          ("damping", "contour"), ("damping",), ()]  # fmt: skip
    assert specs[0].label == "Hybrid controller + damping + contour"
    values = {"hyb_c": 0.009, "pdc_d": 0.016, "pdc_c": 0.012, "hyb_d": 0.012, "hyb_off": 0.02}
    md = ev.table_markdown([fake_result(n, "grading", 0, v) for n, v in values.items()], specs)
    rows = [line for line in md.splitlines() if line.startswith("| grading |")]
    assert [r.split("|")[2].strip().split("`")[1] for r in rows] == [
        "hyb_off", "hyb_d", "pdc_d", "hyb_c", "pdc_c"]  # fmt: skip
    ratios = [[c.strip() for c in r.split("|")[-3:-1]] for r in rows]
    assert ratios[1] == ["0.75", "0.75"] and ratios[3] == ["0.75", "0.75"]
    assert ratios[0] == ["", ""]  # no PD-comp without options ran: no pair
    assert "hybrid / PD-comp, both with damping and contour, over 1 of 1 paths" in md
