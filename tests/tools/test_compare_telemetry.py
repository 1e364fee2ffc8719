"""tools/compare_telemetry.py: identical runs pass, any changed cell outside the timing
columns fails, trailing done holds of different counts are allowed, nothing found is exit 2."""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location(
    "compare_telemetry", ROOT / "tools/compare_telemetry.py"
)
assert _spec is not None and _spec.loader is not None
tool = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(tool)

HEADER = "t_recv,epoch,tick_us,t,state,mode,u.boom"
ROWS = ["1.0,7,100,0.0,running,drive,0.1", "1.1,7,90,0.05,done,hold,0.0"]


def _run(folder: Path, rows: list[str], epoch: str = "7") -> Path:
    run = folder / "runs/none-grading-hybrid"
    run.mkdir(parents=True)
    lines = [HEADER, *(r.replace(",7,", f",{epoch},", 1) for r in rows)]
    (run / "telemetry-0.csv").write_text("\n".join(lines) + "\n")
    return folder


def test_identical_apart_from_timing_epoch_and_trailing_holds(tmp_path: Path) -> None:
    before = _run(tmp_path / "a", ROWS)
    after = _run(tmp_path / "b", [r.replace(",100,", ",55,") for r in ROWS], epoch="9")
    with (after / "runs/none-grading-hybrid/telemetry-0.csv").open("a") as f:
        f.write("1.2,9,80,0.1,done,hold,0.0\n")  # one more trailing done hold
    assert tool.main([str(before), str(after)]) == 0


def test_a_changed_cell_or_a_missing_run_fails(tmp_path: Path) -> None:
    before = _run(tmp_path / "a", ROWS)
    after = _run(tmp_path / "b", [ROWS[0].replace("0.1", "0.10000000000000002"), ROWS[1]])
    assert tool.main([str(before), str(after)]) == 1
    shutil.rmtree(after / "runs")
    assert tool.main([str(before), str(after)]) == 1
    assert tool.main([str(tmp_path / "nothing"), str(after)]) == 2
