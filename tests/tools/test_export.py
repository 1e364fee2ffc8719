"""ONNX export (issue 5, "Export and deploy"): graph, metadata, parity, atomic deploy, CLI."""

from __future__ import annotations

import copy
import dataclasses
import json
import os
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

import revnm.model_format as fmt
from revnm.machine import MachineDescription, load_machine
from revnm_hil.plant import PlantParams
from revnm_tools import export as ex
from revnm_tools.dataset import Recording, TrainingSet, build_training_set
from revnm_tools.excitation import generate
from revnm_tools.provenance import MachineMismatchError
from revnm_tools.revnm_model import JointRevNM


@pytest.fixture(scope="module")
def machine() -> MachineDescription:
    return load_machine()


@pytest.fixture(scope="module")
def training_set(machine: MachineDescription) -> TrainingSet:
    runs = generate(PlantParams.from_machine(machine), 4, 4.0, seed=1)
    return build_training_set(Recording.from_excitation(runs), seed=0)


@pytest.fixture(scope="module")
def source(training_set: TrainingSet, machine: MachineDescription) -> ex.ExportSource:
    torch.manual_seed(0)
    models = {
        j: JointRevNM(len(training_set.feature_names(j)), clamp=0.8 if j == "arm" else 1.0)
        for j in training_set.joints
    }
    return ex.ExportSource.from_training_set(models, training_set, machine)


def _other_machine(tmp_path: Path, machine: MachineDescription) -> Path:
    """A description of another machine: the 39 t file with a longer boom, another name."""
    text = Path(machine.source).read_text(encoding="utf-8")
    text = text.replace("name: excavator-39t", "name: other-machine", 1)
    text = text.replace("link_length: 7.2 ", "link_length: 7.4 ", 1)
    path = tmp_path / "other-machine.yaml"
    path.write_text(text, encoding="utf-8")
    assert load_machine(path).digest != machine.digest
    return path


@pytest.fixture(scope="module")
def exported(
    machine: MachineDescription, source: ex.ExportSource, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, dict[str, float]]:
    return ex.export(machine, source, tmp_path_factory.mktemp("models"))


def test_export_passes_the_checker_and_has_the_documented_layout(
    exported: tuple[Path, dict[str, float]], source: ex.ExportSource
) -> None:
    path, _ = exported
    assert path.name == "excavator-39t.onnx"
    proto = onnx.load(path)
    onnx.checker.check_model(proto, full_check=True)
    names_in = {i.name for i in proto.graph.input}
    names_out = {o.name for o in proto.graph.output}
    for j in source.joints:
        lay = ex.layout(j, len(source.feature_names(j)))
        assert set(lay["inputs"]) <= names_in and set(lay["outputs"]) <= names_out
    assert len(names_in) == 3 * len(source.joints)


def test_metadata_carries_machine_layout_normalisation_and_versions(
    exported: tuple[Path, dict[str, float]],
    machine: MachineDescription,
    source: ex.ExportSource,
    training_set: TrainingSet,
) -> None:
    path, errors = exported
    props = {p.key: json.loads(p.value) for p in onnx.load(path).metadata_props}
    for key in (*fmt.REQUIRED_METADATA, "parity"):
        assert fmt.META_PREFIX + key in props, key
    m = {k[len(fmt.META_PREFIX) :]: v for k, v in props.items()}
    assert m["format_version"] == fmt.MODEL_FORMAT_VERSION
    assert m["machine"] == machine.name and m["machine_digest"] == machine.digest
    assert m["joints"] == list(machine.joint_names)
    assert m["inputs"]["boom"] == list(training_set.feature_names("boom"))
    assert m["normalisation"] == training_set.normaliser.to_dict()
    assert m["clamp"] == {"boom": 1.0, "arm": 0.8}
    assert m["training_hash"] == training_set.content_hash
    assert m["training_set_hash"] == training_set.content_hash
    assert m["data_hours"] == pytest.approx(4 * 4.0 / 3600)  # 4 runs of 4 s
    assert "eta" not in m and "eta_ceiling" not in m  # no report: not invented
    assert m["training"]["form"] == training_set.meta["form"]
    assert m["versions"]["torch"] == torch.__version__
    assert m["versions"]["onnx"] == onnx.__version__
    assert m["parity"] == pytest.approx(errors)


def test_parity_torch_vs_onnxruntime_on_ten_thousand_inputs(
    exported: tuple[Path, dict[str, float]],
) -> None:
    """Issue 5: max abs error <= 1e-5 in normalised units on 10^4 inputs per joint."""
    _, errors = exported
    assert set(errors) == {"boom", "arm"}
    assert max(errors.values()) <= ex.PARITY_TOLERANCE


def test_graph_in_physical_units_matches_torch_with_the_normaliser(
    exported: tuple[Path, dict[str, float]], source: ex.ExportSource, training_set: TrainingSet
) -> None:
    """Feeding physical data of the training set gives the torch result de-normalised."""
    path, _ = exported
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    norm = training_set.normaliser
    feeds, want = {}, {}
    for j in source.joints:
        d = training_set.data["test"][j]
        n = training_set.normalised("test", j)
        feeds[f"{j}.h"] = d["h"].astype(np.float32)
        feeds[f"{j}.dx"] = d["dx"].astype(np.float32)
        feeds[f"{j}.xu"] = np.c_[d["x"][:, 1:3], d["u"]].astype(np.float32)
        with torch.no_grad():
            h = torch.from_numpy(n["h"]).float()
            dxn = torch.from_numpy(n["dx"]).float()
            u = source.models[j].inverse(h, dxn[:, 0], dxn[:, 1], dxn[:, 2])[2].double().numpy()
        want[j] = norm.inverse(f"{j}.u", u[:, None])[:, 0]
    names = [f"{j}.inverse" for j in source.joints]
    got = dict(zip(names, sess.run(names, feeds), strict=True))
    for j in source.joints:
        lo, hi = norm.ranges[f"{j}.u"]
        scale = float(hi[0] - lo[0])
        assert np.max(np.abs(got[f"{j}.inverse"][:, 2] - want[j])) / scale <= 1e-5


def test_export_refuses_a_machine_with_other_joints(
    machine: MachineDescription, source: ex.ExportSource
) -> None:
    other = dataclasses.replace(machine, joints=machine.joints[::-1])
    with pytest.raises(ValueError, match="joints"):
        ex.build_model(other, source)


@pytest.mark.parametrize("failing", ["fsync", "replace", "fdopen"])
def test_deploy_is_atomic_when_the_write_fails(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, failing: str
) -> None:
    """A failure after part of the data is written, before or at the rename: the old file
    stays whole and no temporary file is left behind."""
    target = tmp_path / "m.onnx"
    ex.deploy_bytes(b"old model", target)
    real_fdopen = os.fdopen

    class HalfWriter:
        def __init__(self, fd: int, mode: str) -> None:
            self.f = real_fdopen(fd, mode)

        def __enter__(self) -> HalfWriter:
            return self

        def __exit__(self, *exc: object) -> None:
            self.f.close()

        def write(self, data: bytes) -> None:
            self.f.write(data[: len(data) // 2])
            self.f.flush()
            raise OSError(28, "No space left on device")

    def broken(*args: object) -> None:
        raise OSError(28, "No space left on device")

    if failing == "fdopen":
        monkeypatch.setattr(ex.os, "fdopen", HalfWriter)
    else:
        monkeypatch.setattr(ex.os, failing, broken)
    with pytest.raises(OSError, match="No space"):
        ex.deploy_bytes(b"new model " * 1000, target)
    assert target.read_bytes() == b"old model"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.onnx"]  # no temporary left


def test_deploy_replaces_the_inode_so_readers_see_whole_files(tmp_path: Path) -> None:
    target = tmp_path / "sub" / "m.onnx"
    ex.deploy_bytes(b"one", target)
    with open(target, "rb") as reader:  # a reader holding the old file keeps reading it whole
        before = os.fstat(reader.fileno()).st_ino
        ex.deploy_bytes(b"two", target)
        assert reader.read() == b"one"
    assert target.read_bytes() == b"two" and os.stat(target).st_ino != before
    # readable by the daemon's user, not only the deployer (mkstemp's 0600 would not be)
    assert os.stat(target).st_mode & 0o777 == 0o644


def test_cli_exports_a_checkpoint(
    tmp_path: Path,
    source: ex.ExportSource,
    machine: MachineDescription,
    capsys: pytest.CaptureFixture[str],
) -> None:
    ckpt = tmp_path / "ckpt.pt"
    ex.save_checkpoint(ckpt, source)
    loaded = ex.load_checkpoint(ckpt)
    assert loaded.training_hash == source.training_hash
    assert loaded.machine == source.machine
    # no --machine: the machine the checkpoint records
    assert (
        ex.main(["--checkpoint", str(ckpt), "--out", str(tmp_path / "models"), "--samples", "500"])
        == 0
    )
    summary = json.loads(capsys.readouterr().out)
    assert Path(summary["model"]).is_file()
    assert summary["machine"] == machine.name and summary["machine_digest"] == machine.digest
    assert max(summary["parity_max_abs"].values()) <= ex.PARITY_TOLERANCE


def test_export_refuses_another_machine_than_the_recorded_one(
    tmp_path: Path,
    source: ex.ExportSource,
    machine: MachineDescription,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """A model trained for one description is never labelled with another (a 22 t model was
    once exported as excavator-39t, the exporter's default)."""
    other = _other_machine(tmp_path, machine)
    ckpt = tmp_path / "ckpt.pt"
    ex.save_checkpoint(ckpt, source)
    out = tmp_path / "models"
    args = ["--checkpoint", str(ckpt), "--out", str(out), "--samples", "100"]
    assert ex.main([*args, "--machine", str(other)]) == 2
    err = capsys.readouterr().err
    assert "excavator-39t" in err and "other-machine" in err and str(ckpt) in err
    assert not out.exists()  # nothing deployed
    with pytest.raises(MachineMismatchError, match="other-machine"):
        ex.build_model(load_machine(other), source)
    # the same description by its path is fine
    assert ex.main([*args, "--machine", machine.source]) == 0
    assert (out / "excavator-39t.onnx").is_file()


def test_checkpoint_without_a_machine_needs_machine(
    tmp_path: Path,
    source: ex.ExportSource,
    machine: MachineDescription,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """A checkpoint from before the machine was recorded: no default machine is assumed."""
    ckpt = tmp_path / "old.pt"
    ex.save_checkpoint(ckpt, dataclasses.replace(source, machine=None))
    args = ["--checkpoint", str(ckpt), "--out", str(tmp_path / "models"), "--samples", "100"]
    assert ex.main(args) == 2
    assert "--machine" in capsys.readouterr().err
    assert ex.main([*args, "--machine", "excavator-39t"]) == 0


def test_a_damaged_machine_record_is_refused(tmp_path: Path, source: ex.ExportSource) -> None:
    record = dict(source.machine, text=source.machine["text"].replace("7.2 ", "7.3 ", 1))
    ckpt = tmp_path / "edited.pt"
    ex.save_checkpoint(ckpt, dataclasses.replace(source, machine=record))
    with pytest.raises(ValueError, match="digest"):
        ex.load_checkpoint(ckpt)


def test_the_report_goes_into_the_metadata(
    tmp_path: Path, source: ex.ExportSource, machine: MachineDescription
) -> None:
    report = {
        "eta": {"boom": 0.81, "arm": 0.77},
        "eta_ceiling": {"boom": 0.9, "arm": 0.88},
        "eta_min_change": {"boom": 7e-4, "arm": 8e-4},
        "data_hours": 2.5,
    }
    proto = ex.build_model(machine, dataclasses.replace(source, report=report))
    m = {p.key: json.loads(p.value) for p in proto.metadata_props}
    for key, value in report.items():
        assert m[fmt.META_PREFIX + key] == value, key
    assert m["revnm.training_set_hash"] == source.training_hash


def test_checkpoint_lacking_a_key_is_refused(tmp_path: Path) -> None:
    ckpt = tmp_path / "bad.pt"
    torch.save({"models": {}}, ckpt)
    with pytest.raises(ValueError, match="clamp"):
        ex.load_checkpoint(ckpt)


def test_checkpoint_in_the_trainers_format_is_read(tmp_path: Path, source: ex.ExportSource) -> None:
    """The layout of revnm_tools.train.save_checkpoint (built here by hand)."""
    ckpt = tmp_path / "trained.pt"
    payload = {
        "version": 1,
        "joints": list(source.joints),
        "models": {
            j: {"features": m.features, "clamp": m.clamp, "state_dict": m.state_dict()}
            for j, m in source.models.items()
        },
        "meta": json.loads(json.dumps(dict(source.training_meta))),
        "normaliser": source.normaliser.to_dict(),
        "content_hash": source.training_hash,
    }
    torch.save(payload, ckpt)
    loaded = ex.load_checkpoint(ckpt)
    assert loaded.training_hash == source.training_hash
    assert loaded.models["arm"].clamp == 0.8
    for j in source.joints:
        for k, v in source.models[j].state_dict().items():
            assert torch.equal(loaded.models[j].state_dict()[k], v)


def test_parity_is_absolute_in_the_normalised_range_and_relative_beyond_it() -> None:
    want = np.array([0.5, 16.0], dtype=np.float32)
    # float32 rounding of an output of 16 (five ulps are 9.5e-6): within the tolerance
    assert ex._scaled_error(np.array([0.5, 16.0 + 1.4e-5]), want) < ex.PARITY_TOLERANCE
    # the same absolute error on an output inside the normalised range: beyond it
    assert ex._scaled_error(np.array([0.5 + 1.4e-5, 16.0]), want) > ex.PARITY_TOLERANCE


def _with_cancelling_unit(source: ex.ExportSource, joint: str, shift: float) -> ex.ExportSource:
    """The same model, but the S network's output is a difference of large terms: one unit of
    its second hidden layer shifted up by ``shift`` (it stays active: ReLU passes it) and the
    output's bias shifted down by what that adds. Exact algebra, so the same function; in
    float32 the output loses the shift's digits."""
    model = copy.deepcopy(source.models[joint])
    with torch.no_grad():
        second, out = model.s[2], model.s[4]
        unit = int(torch.argmax(out.weight[0].abs()))
        second.bias[unit] += shift
        out.bias[0] -= out.weight[0, unit] * shift
    return dataclasses.replace(source, models={**source.models, joint: model})


def test_float32_floor_is_the_models_own_rounding(source: ex.ExportSource) -> None:
    floors = ex.float32_floor(source, samples=2000)
    assert set(floors) == {"boom", "arm"}
    assert all(0.0 < f < ex.PARITY_TOLERANCE for f in floors.values())  # a small model
    assert ex.float32_floor(source, samples=2000) == floors  # the parity's own inputs
    shifted = ex.float32_floor(_with_cancelling_unit(source, "arm", 3.0e4), samples=2000)
    assert shifted["boom"] == floors["boom"]
    assert shifted["arm"] > 10 * ex.PARITY_TOLERANCE


def test_a_model_beyond_the_tolerance_by_its_own_float32_rounding_is_deployed(
    tmp_path: Path, source: ex.ExportSource, machine: MachineDescription
) -> None:
    """A model trained longer than the shipped one (the shipped recipe at 133 epochs: arm
    parity 1.4e-5) computes less exactly in float32 than the tolerance of 1e-5: torch itself
    does. The export holds such a model to twice that floor and records both."""
    rough = _with_cancelling_unit(source, "arm", 3.0e4)
    path, errors = ex.export(machine, rough, tmp_path / "models", samples=2000)
    assert errors["arm"] > ex.PARITY_TOLERANCE  # the tolerance alone would have refused it
    meta = {p.key: json.loads(p.value) for p in onnx.load(path).metadata_props}
    floors = meta[f"{fmt.META_PREFIX}parity_floor"]
    assert errors["arm"] <= 2 * floors["arm"]
    assert meta[f"{fmt.META_PREFIX}parity"] == pytest.approx(errors)


def test_a_graph_that_computes_another_function_is_refused(
    tmp_path: Path,
    source: ex.ExportSource,
    machine: MachineDescription,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """What parity is for: a graph whose T2 is off by 1e-3 (an export bug) is refused by
    the CLI, which names the checkpoint and the joint and deploys nothing, also for a model
    whose float32 floor is large."""
    rough = _with_cancelling_unit(source, "arm", 3.0e3)
    floor = ex.float32_floor(rough, samples=2000)["arm"]
    assert floor > ex.PARITY_TOLERANCE
    wrong = copy.deepcopy(rough.models["arm"])
    with torch.no_grad():
        wrong.t2[4].bias[0] += 1e-3  # T2 off by 1e-3, normalised units
    graph_of = dataclasses.replace(rough, models={**rough.models, "arm": wrong})
    real_build = ex.build_model
    monkeypatch.setattr(ex, "build_model", lambda m, s: real_build(m, graph_of))
    monkeypatch.setattr(ex, "load_checkpoint", lambda p: rough)
    monkeypatch.setattr(ex, "checkpoint_machine", lambda s, given, where: machine)
    out = tmp_path / "models"
    ckpt = tmp_path / "ckpt.pt"
    assert ex.main(["--checkpoint", str(ckpt), "--out", str(out), "--samples", "2000"]) == 2
    err = capsys.readouterr().err
    assert str(ckpt) in err and "arm" in err and "exceeds" in err and "nothing deployed" in err
    assert not (out / f"{machine.name}.onnx").exists()
