"""The daemon's model loader (onnxruntime only): validation, the slot, the real-time calls."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from tests.daemon.test_model_floats import random_state_sets, shipped_model

import revnm.model_format as fmt
from revnm.machine import MachineDescription, load_machine
from revnm_daemon.model import (
    ModelError,
    ModelSlot,
    RevnmModel,
    benchmark,
    load_model,
    session_options,
)
from revnm_hil.plant import PlantParams
from revnm_tools import export as ex
from revnm_tools.dataset import Recording, TrainingSet, build_training_set
from revnm_tools.excitation import generate
from revnm_tools.revnm_model import JointRevNM


@pytest.fixture(scope="module")
def machine() -> MachineDescription:
    return load_machine()


@pytest.fixture(scope="module")
def training_set(machine: MachineDescription) -> TrainingSet:
    runs = generate(PlantParams.from_machine(machine), 4, 4.0, seed=2)
    return build_training_set(Recording.from_excitation(runs), seed=0)


def _export(machine: MachineDescription, ts: TrainingSet, out: Path, seed: int) -> Path:
    torch.manual_seed(seed)
    models = {j: JointRevNM(len(ts.feature_names(j))) for j in ts.joints}
    path, _ = ex.export(machine, ex.ExportSource.from_training_set(models, ts), out, samples=500)
    return path


@pytest.fixture(scope="module")
def model_file(
    machine: MachineDescription, training_set: TrainingSet, tmp_path_factory: pytest.TempPathFactory
) -> Path:
    return _export(machine, training_set, tmp_path_factory.mktemp("models"), seed=0)


@pytest.fixture(scope="module")
def model(model_file: Path, machine: MachineDescription) -> RevnmModel:
    return load_model(model_file, machine)


def _edited(src: Path, dst: Path, **changes: object) -> Path:
    proto = onnx.load(src)
    drop = {fmt.META_PREFIX + k for k, v in changes.items() if v is None}
    kept = [p for p in proto.metadata_props if p.key not in drop]
    del proto.metadata_props[:]
    proto.metadata_props.extend(kept)
    ex.set_metadata(proto, {k: v for k, v in changes.items() if v is not None})
    dst.write_bytes(proto.SerializeToString())
    return dst


def test_session_is_single_threaded_sequential_and_optimised() -> None:
    opts = session_options()
    assert opts.intra_op_num_threads == 1 and opts.inter_op_num_threads == 1
    assert opts.execution_mode == ort.ExecutionMode.ORT_SEQUENTIAL
    assert opts.graph_optimization_level == ort.GraphOptimizationLevel.ORT_ENABLE_ALL


def test_daemon_model_module_does_not_import_torch() -> None:
    code = "import sys, revnm_daemon.model; sys.exit('torch' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


def test_calls_match_a_plain_session_run(model: RevnmModel, model_file: Path) -> None:
    sess = ort.InferenceSession(str(model_file), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(0)
    norm = model.meta["normalisation"]

    def sample(name: str) -> np.ndarray:
        lo, hi = np.asarray(norm[name]["min"]), np.asarray(norm[name]["max"])
        return lo + rng.uniform(0, 1, lo.shape) * (hi - lo)

    h = {j: sample(f"{j}.h") for j in model.joints}
    dx = {j: sample(f"{j}.dx") for j in model.joints}
    xu = {j: np.r_[sample(f"{j}.x")[1:3], sample(f"{j}.u")] for j in model.joints}
    feeds = {}
    for j in model.joints:
        feeds[f"{j}.h"] = h[j][None].astype(np.float32)
        feeds[f"{j}.dx"] = dx[j][None].astype(np.float32)
        feeds[f"{j}.xu"] = xu[j][None].astype(np.float32)
    all_inv = model.inverse_all(h, dx)
    for i, j in enumerate(model.joints):
        inv, t, s, fwd = sess.run([f"{j}.inverse", f"{j}.T", f"{j}.S", f"{j}.forward"], feeds)
        u, t1, s1 = model.inverse(j, h[j], dx[j])
        assert u == pytest.approx(float(inv[0, 2]), rel=1e-6, abs=1e-9)
        assert np.allclose(t1, t[0]) and s1 == pytest.approx(float(s[0, 0]))
        assert all_inv[i][0] == pytest.approx(u) and np.allclose(all_inv[i][1], t1)
        got = model.forward(j, h[j], *xu[j])
        assert got.dtype == np.float64 and np.allclose(got, fwd[0], rtol=1e-6)
    # the exactness of eq 14-15 survives in physical units
    u, _, _ = model.inverse("boom", h["boom"], dx["boom"])
    x2, x3 = sess.run(["boom.inverse"], feeds)[0][0, :2]
    back = model.forward("boom", h["boom"], x2, x3, u)
    span = np.asarray(norm["boom.dx"]["max"]) - np.asarray(norm["boom.dx"]["min"])
    assert np.max(np.abs(back - dx["boom"]) / span) <= 1e-4  # float32 physical I/O


def test_load_refuses_unreadable_corrupt_and_truncated_files(
    tmp_path: Path, model_file: Path, machine: MachineDescription
) -> None:
    with pytest.raises(ModelError, match="unreadable") as err:
        load_model(tmp_path / "missing.onnx", machine)
    assert "missing.onnx" in str(err.value)
    corrupt = tmp_path / "corrupt.onnx"
    corrupt.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(ModelError, match="not a valid ONNX model") as err:
        load_model(corrupt, machine)
    assert err.value.path == str(corrupt)
    truncated = tmp_path / "truncated.onnx"
    data = model_file.read_bytes()
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelError, match="not a valid ONNX model"):
        load_model(truncated, machine)


@pytest.mark.parametrize(
    ("changes", "reason"),
    [
        ({"machine_digest": "0" * 64}, "description digest"),
        ({"joints": ["arm", "boom"]}, "joints"),
        ({"format_version": 2}, "format version 2"),
        ({"training_hash": None}, "missing metadata key 'revnm.training_hash'"),
    ],
)
def test_load_refuses_metadata_that_do_not_match(
    tmp_path: Path,
    model_file: Path,
    machine: MachineDescription,
    changes: dict[str, object],
    reason: str,
) -> None:
    bad = _edited(model_file, tmp_path / "bad.onnx", **changes)
    with pytest.raises(ModelError, match=reason) as err:
        load_model(bad, machine)
    assert str(bad) in str(err.value)


def test_load_refuses_a_model_for_another_machine_description(
    model_file: Path, machine: MachineDescription
) -> None:
    other = dataclasses.replace(machine, digest="f" * 64)
    with pytest.raises(ModelError, match="retrain or re-export"):
        load_model(model_file, other)


def test_slot_keeps_the_previous_model_on_a_bad_deploy(
    tmp_path: Path, model_file: Path, machine: MachineDescription, training_set: TrainingSet
) -> None:
    deployed = tmp_path / "excavator-39t.onnx"
    ex.deploy_bytes(model_file.read_bytes(), deployed)
    slot = ModelSlot(machine)
    assert slot.model is None and slot.refresh(deployed)
    assert slot.model is None  # a candidate until the shell's controller took it
    slot.commit()
    first = slot.model
    assert first is not None and not slot.refresh(deployed)  # unchanged: no reload
    # a broken deploy (another machine's model): refused, the first model stays in use
    ex.deploy_bytes(
        _edited(model_file, tmp_path / "x.onnx", machine_digest="0" * 64).read_bytes(), deployed
    )
    assert not slot.refresh(deployed)
    assert slot.model is first and slot.last_error is not None
    assert "digest" in slot.last_error.reason
    ex.deploy_bytes(b"garbage", deployed)
    assert not slot.load(deployed) and slot.model is first
    # a good new model swaps in
    newer = _export(machine, training_set, tmp_path / "new", seed=5)
    ex.deploy_bytes(newer.read_bytes(), deployed)
    assert slot.refresh(deployed) and slot.model is first
    candidate = slot.candidate
    slot.discard()  # the controller refused it: the slot forgets it, the first stays
    assert slot.candidate is None and slot.model is first
    slot.candidate = candidate  # as loaded again
    slot.commit()
    assert slot.model is not first and slot.last_error is None
    h = np.zeros(slot.model.features["boom"])
    assert slot.model.inverse("boom", h, np.zeros(3))[0] != first.inverse("boom", h, np.zeros(3))[0]


def test_benchmark_reports_median_and_p99(model: RevnmModel) -> None:
    result = benchmark(model, calls=200, warmup=20)
    assert set(result) == {
        "tick",
        "terms_all",
        "inverse.boom",
        "inverse.arm",
        "forward.boom",
        "forward.arm",
    }
    for r in result.values():
        assert 0 < r["median_us"] <= r["p99_us"] <= r["max_us"]
    json.dumps(result)


def test_a_slot_built_around_a_loaded_model_does_not_reload_its_unchanged_file(
    model: RevnmModel, model_file: Path, machine: MachineDescription
) -> None:
    # the daemon builds its slot from the model it loaded before READY; the first refresh
    # used to reload that same file and make the controller restart its history mid-motion
    slot = ModelSlot(machine, model)
    assert not slot.refresh(model_file) and slot.model is model


def test_terms_pair_gives_each_row_as_its_own_run_gives_it() -> None:
    """The hybrid runs its two histories in one batch-2 run (terms_pair): each row must be
    exactly what terms_all gives for it alone, or the commands would move."""
    model = shipped_model()
    rng = np.random.default_rng(3)
    for _ in range(50):
        h_a, h_b = random_state_sets(model, rng)
        t_pair, s_pair = (x.copy() for x in model.terms_pair(h_a, h_b))
        for row, h in enumerate((h_a, h_b)):
            t, s = model.terms_all(h)
            np.testing.assert_array_equal(t_pair[row], t)
            np.testing.assert_array_equal(s_pair[row], s)


def test_the_terms_come_from_the_graph_cut_down_to_them_with_the_full_graphs_bits(
    model: RevnmModel,
) -> None:
    """terms_all / terms_pair (the hybrid's tick) run the graph cut down to T and S from h
    (issue 13: the full graph also runs the inverse and forward branches); their values are
    the full graph's, bit for bit, inside and outside the trained range."""
    assert model.terms_graph == "cut" and model.terms_session is not model.session
    assert {i.name for i in model.terms_session.get_inputs()} == {f"{j}.h" for j in model.joints}
    norm = model.meta["normalisation"]
    rng = np.random.default_rng(11)
    dx = [np.zeros(3) for _ in model.joints]
    for _ in range(100):
        h = [
            np.asarray(norm[f"{j}.h"]["min"])
            + rng.uniform(-1.0, 2.0, len(norm[f"{j}.h"]["min"]))
            * (np.asarray(norm[f"{j}.h"]["max"]) - np.asarray(norm[f"{j}.h"]["min"]))
            for j in model.joints
        ]
        full = model.inverse_all(h, dx)  # the full graph
        t, s = model.terms_all(h)
        np.testing.assert_array_equal(t, np.array([t_j for _, t_j, _ in full]))
        np.testing.assert_array_equal(s, np.array([s_j for _, _, s_j in full]))


def test_a_cut_graph_that_disagrees_is_not_used(
    model_file: Path, machine: MachineDescription, training_set: TrainingSet, tmp_path: Path
) -> None:
    """load_model checks the cut graph against the full one; one whose T or S differ in any
    bit (here: another model's) is dropped and the full graph gives the terms."""
    import revnm_daemon.model as model_module  # noqa: PLC0415

    other = _export(machine, training_set, tmp_path, seed=1).read_bytes()
    cut_of = model_module._terms_session
    patched = pytest.MonkeyPatch()
    patched.setattr(model_module, "_terms_session", lambda data, meta: cut_of(other, meta))
    try:
        loaded = load_model(model_file, machine)
    finally:
        patched.undo()
    assert loaded.terms_graph == "full" and loaded.terms_session is loaded.session
    reference = load_model(model_file, machine)
    h = [np.full(loaded.features[j], 0.5) for j in loaded.joints]
    np.testing.assert_array_equal(loaded.terms_all(h)[0], reference.terms_all(h)[0].copy())
