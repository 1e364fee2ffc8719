"""The reliability campaign's ``model_faults`` item (issue 7): NaN models, corrupt and
mismatched ONNX files at start and at deploy, through real revnm-daemon / revnm-hil processes
and real ONNX files. The fault files are checked first in-process (what makes each one bad,
what the loader makes of it), then the item runs once and every check must pass."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest

from revnm_daemon.model import ModelError, load_model
from revnm_tools import model_faults as mf


def _boom_t(data: bytes, boom_q: float) -> np.ndarray:
    """``boom.T`` of the graph in `data` for a state set whose boom angle is `boom_q` rad."""
    session = ort.InferenceSession(data, providers=["CPUExecutionProvider"])
    feeds = {}
    for i in session.get_inputs():
        feeds[i.name] = np.zeros((1, i.shape[-1]), np.float32)
    feeds["boom.h"][0, 0] = boom_q  # column 0 is boom.x1[k] (nan_model_bytes looks it up)
    return session.run(["boom.T"], feeds)[0]


def _middle_boom_q() -> float:
    """rad: the middle of ``boom.x1[k]``'s trained range, where the loader checks outputs."""
    norm = mf._shipped_metadata()["revnm.normalisation"]["boom.h"]
    return (norm["min"][0] + norm["max"][0]) / 2


def test_nan_models_are_valid_onnx_nan_where_documented() -> None:
    middle = _middle_boom_q()
    assert middle > mf.NAN_BOOM_BELOW  # the partial file passes the loader's check
    for name, below in mf.NAN_FILES.items():
        data = mf.model_file_bytes(name)
        onnx.checker.check_model(onnx.load_from_string(data), full_check=True)
        assert np.all(np.isnan(_boom_t(data, mf.NAN_BOOM_BELOW - 0.05)))
        for q in (middle, mf.NAN_BOOM_BELOW + 0.01):
            t = _boom_t(data, q)
            assert np.all(np.isnan(t)) if below is None else np.all(np.isfinite(t))


def test_the_partial_nan_model_passes_the_loader(tmp_path: Path) -> None:
    file = tmp_path / f"{mf.PARTIAL}.onnx"
    file.write_bytes(mf.model_file_bytes(mf.PARTIAL))
    assert load_model(file, mf.MACHINE).meta["machine_digest"] == mf.MACHINE.digest


@pytest.mark.parametrize("kind", [k for k in mf.START_FILES if k != "form"])
def test_each_bad_file_is_refused_by_the_loader_for_its_reason(tmp_path: Path, kind: str) -> None:
    file = tmp_path / f"{kind}.onnx"
    file.write_bytes(mf.model_file_bytes(kind, seed=1))
    with pytest.raises(ModelError, match=mf.START_FILES[kind]) as info:
        load_model(file, mf.MACHINE)
    assert info.value.path == str(file)


def test_the_form_file_passes_the_loader_and_only_its_form_differs(tmp_path: Path) -> None:
    file = tmp_path / "form.onnx"
    file.write_bytes(mf.model_file_bytes("form"))
    model = load_model(file, mf.MACHINE)  # the hybrid controller is the one that refuses it
    assert model.form == "spectral" and model.joints == mf.MACHINE.joint_names


async def test_model_faults_item(tmp_path: Path) -> None:
    result = await mf.model_faults(tmp_path, 0, seed=0)
    failed = [c for c in result["checks"] if not c["passed"]]
    assert not failed, failed
    assert result["findings"] == []
    nan = result["nan"]
    # nan-boom-low switches between the model and PD at least once a lap (two laps)
    partial = nan[mf.PARTIAL]
    assert partial["fault_runs"] >= 2
    assert partial["supervisor_pd_takes_over"] == partial["fault_runs"]
    assert not nan["hybrid"]["counters"].get("model_fault_ticks")
    start = result["start"]
    assert {k: start[k]["exit_code"] for k in mf.START_FILES} == dict.fromkeys(mf.START_FILES, 2)
    assert start["nan-always"]["names_reason"] and start["form"]["names_file"]
    assert start["hil"]["received"] == 0
    deploy = result["deploy"]
    assert [d["event"] for d in deploy["deploys"].values()] == list(mf.DEPLOY_FILES.values())
    assert deploy["counters"]["model_rejected"] == 4
    assert deploy["counters"]["model_deployed"] == 2
    assert deploy["deploys"]["form"]["log"]["path"] == deploy["deploys"]["good"]["log"]["path"]
    assert deploy["rows"]["kept"]["fault"] == deploy["rows"]["good"]["fault"] == 0
    assert 0 < deploy["rows"]["partial"]["fault"] < deploy["rows"]["partial"]["rows"]
    assert deploy["fault_rows_outside_partial_model"] == 0
    assert deploy["supervisor_pd_takes_over"] == deploy["fault_runs"] > 0
    # every process stopped by the item exited 0
    assert result["checks"][-1]["name"] == "processes ended cleanly"
