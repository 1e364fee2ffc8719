"""tools/analyse_path_error.py on a real evaluation run: its split reproduces eq 33's numbers
of the report, and its parts add up to them."""

from __future__ import annotations

import importlib.util
import json
import math
import shutil
from pathlib import Path

import pytest
import yaml

from revnm_tools import evaluation as ev
from revnm_tools import tuning

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("analyse", ROOT / "tools/analyse_path_error.py")
assert _spec is not None and _spec.loader is not None
tool = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(tool)


@pytest.fixture(scope="module")
def report_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 4 s line with the shipped PD gains, evaluated by revnm-evaluate (real processes)."""
    tmp = tmp_path_factory.mktemp("analyse")
    controller = tmp / "pd.yaml"
    controller.write_text(yaml.safe_dump({"name": "pd", "controller": tuning.BASES["pd"]}))
    ev.PATHS["short_line"] = {"kind": "line", "start": [7.6, -1.6], "end": [6.4, -2.6],
                              "duration": 4.0}  # fmt: skip
    try:
        code = ev.main(["--controllers", str(controller), "--paths", "short_line",
                        "--out", str(tmp / "out")])  # fmt: skip
    finally:
        del ev.PATHS["short_line"]
    assert code == 0
    return tmp / "out" / "report.json"


def test_the_split_reproduces_the_reports_eq_33_and_adds_up(report_file: Path) -> None:
    report = json.loads(report_file.read_text())
    (run,) = report["runs"]
    assert run["ok"] and run["final_state"] == "done"
    folder = tool.run_folder(report_file, run)
    parts = tool.parts(report, run, ev.default_context(), folder)
    m = run["metrics"]
    assert parts.path == pytest.approx(100.0 * m["path"], rel=1e-9)
    assert parts.trajectory == pytest.approx(100.0 * m["trajectory"], rel=1e-9)
    # the first second's share and the rest's RMSE recompose the whole: sum of squares
    rows, first = m["rows"], round(tool.START_S / ev.default_context().machine.sampling_period)
    whole = parts.path_first_s**2 + parts.path_after**2 * (rows - first) / rows
    assert math.sqrt(whole) == pytest.approx(parts.path, rel=1e-9)
    assert 0.0 < parts.trajectory_first_s < parts.trajectory
    assert 0.0 <= parts.slow <= parts.path_after and abs(parts.bias) <= parts.path_after
    # the supply swings with the spools; a moving machine's supply is never flat
    assert 0.0 < parts.supply_1_3_hz < 200.0  # bar


def test_the_table_has_one_row_per_path_and_controller(
    report_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    lines = tool.table(report_file).splitlines()
    assert len(lines) == 3 and lines[2].startswith("| short_line | pd | 1 |")
    assert lines[0].count("|") == lines[2].count("|") == 12
    assert tool.table(report_file, ["hybrid"]).count("\n") == 1  # header only
    # a report moved elsewhere (its runs beside it) reads the same: the report's folders are
    # relative to where the evaluation ran
    moved = tmp_path / "elsewhere"
    shutil.copytree(report_file.parent, moved)
    report = json.loads((moved / "report.json").read_text())
    report["runs"][0]["folder"] = "gone/" + Path(report["runs"][0]["folder"]).name
    (moved / "report.json").write_text(json.dumps(report))
    assert tool.table(moved / "report.json") == "\n".join(lines)
    # a run whose telemetry is missing: exit 2, the report named
    shutil.rmtree(moved / "runs")
    with pytest.raises(SystemExit) as exit_:
        tool.main([str(moved / "report.json")])
    assert exit_.value.code == 2 and "report.json" in capsys.readouterr().err


def test_the_machine_is_the_reports(tmp_path: Path) -> None:
    """A cab's runs are read with the description the report names (the 22 t's kinematics
    for a 22 t run), the shipped one of that name when the file is gone, and the bench's 39 t
    for a report that names none."""
    named = {"machine": {"name": "excavator-22t", "source": str(tmp_path / "gone.yaml")}}
    assert tool.context_of(named).machine.name == "excavator-22t"
    assert tool.context_of({}).machine.name == ev.default_context().machine.name
    assert tool.context_of({"commissioning": str(tmp_path / "gone.yaml")}).commissioning is None
