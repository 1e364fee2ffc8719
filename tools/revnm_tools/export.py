"""Export trained RevNM joint models to one ONNX file per machine, and deploy it atomically
(issue 5, "Export and deploy"). Workstation only (torch + onnx); the daemon reads the file
with onnxruntime alone (:mod:`revnm_daemon.model`).

Graph layout
------------
One graph, opset 17, IR 8, dynamic batch ``N``, float32 tensors. Per joint ``j`` (``boom``,
``arm``, ...), everything in **physical units** except T and S (the min-max normalisation of
the training set is baked into the constants, so the daemon feeds what it measures):

======================  ======  ===============================================================
name                    shape   meaning
======================  ======  ===============================================================
input  ``j.h``          (N, F)  state set h, columns ``metadata["revnm.inputs"][j]``
input  ``j.dx``         (N, 3)  desired (dx1, dx2, dx3) for the inverse (eq 15)
input  ``j.xu``         (N, 3)  (x2, x3, u) for the forward model (eq 14)
output ``j.inverse``    (N, 3)  eq 15: (x2, x3, u) that produce ``j.dx``; column 2 is u
output ``j.T``          (N, 3)  T1, T2, T3 of h, normalised units (as in the torch model)
output ``j.S``          (N, 1)  S of h (exp(S): the normalised input gain; clamp * atan(MLP))
output ``j.forward``    (N, 3)  eq 14: (dx1, dx2, dx3) predicted for ``j.xu``
======================  ======  ===============================================================

Units of dx follow the training set's ``form`` (``revnm.training``): time derivatives for
``continuous``, one-period differences for ``discrete``. The physical form of T and S, if a
controller needs it: with (lo, span) from ``revnm.normalisation`` (span 1 where min == max),
``dx = lo_dx + span_dx (T + g (in - lo_in) / span_in)``, ``g = (1, 1, exp(S))``,
``in = (x2, x3, u)``, ``lo_in``/``span_in`` the x columns 1, 2 and u.

Every graph input is required by onnxruntime (it also runs every node, asked for or not): a
caller that wants only one joint's inverse binds the other inputs too and asks only for the
outputs it needs; the daemon keeps preallocated, bound buffers for that
(:class:`revnm_daemon.model.RevnmModel`).

Inside, per joint: ``Sub(h, lo_h)`` then the four MLPs (T1, T2, T3 and the MLP of S) fused
into three Gemm nodes (layer 1 concatenated with 1/span_h folded in, F -> 256; layer 2
block-diagonal 256 -> 256; layer 3 block-diagonal, which also emits the affine images of T
that eq 14-15 need in physical units), a Split, Atan, and a handful of element-wise nodes
(17 nodes per joint, 15 kernels once onnxruntime fuses Gemm + Relu). The zero blocks add exact
zeros and the folding is exact algebra evaluated in float64 before rounding to float32, so
the graph matches torch up to float32 rounding (parity below).

Metadata (``metadata_props``, every value JSON)
-----------------------------------------------
``revnm.format_version`` (int, :data:`MODEL_FORMAT_VERSION`), ``revnm.machine`` (name),
``revnm.machine_digest`` (:attr:`revnm.machine.MachineDescription.digest`), ``revnm.joints``
(list, graph order), ``revnm.inputs`` ({joint: feature names of h}), ``revnm.layout``
({joint: {inputs: {name: shape}, outputs: {name: shape}}}), ``revnm.normalisation``
({"<joint>.<h|u|x|dx>": {min, max}}, :meth:`Normaliser.to_dict`), ``revnm.clamp``
({joint: clamp}), ``revnm.training_hash`` (:attr:`TrainingSet.content_hash`),
``revnm.training`` ({form, period, state_set, preprocessing}), ``revnm.created`` (UTC ISO 8601),
``revnm.versions`` ({torch, onnx, revnm}), ``revnm.parity`` ({joint: max error vs torch in
normalised units, relative beyond 1: :data:`PARITY_TOLERANCE`}, present when the export
checked parity) and ``revnm.parity_floor`` ({joint: torch's own float32 error against float64
in the same measure: :func:`float32_floor`}, with it).

The model's own report (issue 12), from the checkpoint's ``report`` (:mod:`revnm_tools.train`)
and the training set: ``revnm.training_set_hash`` (the training set's content hash, the same
value as ``revnm.training_hash``), ``revnm.data_hours`` (h of recordings the set was built
from), ``revnm.eta`` ({joint: eta on the held-out test data}), ``revnm.eta_ceiling`` ({joint:
the predictability reference's eta on the same data and threshold}, when it was computed:
``tools/train.py --ceiling``), ``revnm.eta_min_change`` ({joint: the small-|dx| threshold of
both, rad}). Absent when the checkpoint does not know them. The daemon requires none of them.

Machine: a checkpoint of :mod:`revnm_tools.train` records the description it was trained
for (:mod:`revnm_tools.provenance`); the export labels the model with it, and a
``--machine`` that is another description is refused, naming both.

Checkpoint (``tools/export_onnx.py --checkpoint``)
--------------------------------------------------
:func:`load_checkpoint` reads the checkpoints of :mod:`revnm_tools.train` (``models[joint] =
{features, clamp, state_dict}``, ``meta``, ``normaliser``, ``content_hash``) and, for
in-process use without the trainer, this module's own dict with the keys
``models`` ({joint: JointRevNM state_dict}), ``clamp`` (float or {joint: float}),
``normaliser`` (:meth:`Normaliser.to_dict`), ``training_meta`` (``TrainingSet.meta``: joints,
feature_names, form, period, state_set, preprocessing) and ``training_hash``, optionally
``machine`` (:func:`revnm_tools.provenance.machine_record`) and ``report``;
:func:`save_checkpoint` writes it.
"""

from __future__ import annotations

import argparse
import copy
import datetime as _dt
import json
import os
import sys
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import onnxruntime as ort
import torch
from onnx import TensorProto, helper, numpy_helper

from revnm.machine import MachineDescription, load_machine
from revnm.model_format import META_PREFIX, MODEL_FORMAT_VERSION
from revnm_tools.dataset import Normaliser, TrainingSet
from revnm_tools.provenance import check_same_machine, machine_from_record, machine_record
from revnm_tools.revnm_model import HIDDEN, JointRevNM

OPSET = 17
IR_VERSION = 8
PARITY_TOLERANCE = 1e-5
"""Max error torch vs onnxruntime, normalised units, relative to max(1, |value|) (issue 5):
absolute for the outputs of the normalised range, relative beyond it. Both sides compute in
float32, whose rounding grows with the value: the inverse's outputs on the parity's random
inputs reach about 16 (a preconditioned 22 t model: 1.4e-5 absolute there, 2.7e-6 relative),
where an absolute 1e-5 is five float32 ulps. A model whose own float32 rounding is larger
(:func:`float32_floor`: torch in float32 against torch in float64) is held to twice that
instead: two float32 implementations of one function, each within the floor of the exact
value, can differ by up to twice it."""


@dataclass(frozen=True)
class ExportSource:
    """What an export needs besides the machine: the trained models and their training set's
    normaliser, metadata and hash (a :class:`TrainingSet` or a checkpoint provides them);
    ``machine``: the record of the description they were trained for (None: not known, the
    caller's machine is trusted); ``report``: eta, eta_ceiling, eta_min_change, data_hours
    (the trainer's, see the module docstring)."""

    models: Mapping[str, JointRevNM]
    normaliser: Normaliser
    training_meta: Mapping[str, Any]
    training_hash: str
    machine: Mapping[str, Any] | None = None
    report: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def from_training_set(
        cls,
        models: Mapping[str, JointRevNM],
        ts: TrainingSet,
        machine: MachineDescription | None = None,
        report: Mapping[str, Any] | None = None,
    ) -> ExportSource:
        """``machine``: the description ``ts`` is of (recorded: the export then refuses any
        other); None trusts the caller's."""
        record = None if machine is None else machine_record(machine)
        return cls(
            dict(models), ts.normaliser, dict(ts.meta), ts.content_hash, record, dict(report or {})
        )

    @property
    def joints(self) -> tuple[str, ...]:
        return tuple(self.training_meta["joints"])

    def feature_names(self, joint: str) -> tuple[str, ...]:
        return tuple(self.training_meta["feature_names"][joint])


# --------------------------------------------------------------------------- checkpoints


def save_checkpoint(path: str | Path, source: ExportSource) -> None:
    """Write the documented checkpoint dict (see the module docstring)."""
    torch.save(
        {
            "models": {j: m.state_dict() for j, m in source.models.items()},
            "clamp": {j: float(m.clamp) for j, m in source.models.items()},
            "normaliser": source.normaliser.to_dict(),
            "training_meta": json.loads(json.dumps(dict(source.training_meta))),
            "training_hash": source.training_hash,
            "machine": None if source.machine is None else dict(source.machine),
            "report": json.loads(json.dumps(dict(source.report))),
        },
        path,
    )


def load_checkpoint(path: str | Path) -> ExportSource:
    """Read a checkpoint: the format of :func:`revnm_tools.train.save_checkpoint` (keys
    ``models[joint] = {features, clamp, state_dict}``, ``meta``, ``normaliser``,
    ``content_hash``) or this module's (module docstring). Raises ValueError naming the file
    and the key. Loaded with ``weights_only=True``."""
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(ckpt, dict):
        raise ValueError(f"{path}: not a checkpoint dict")
    trained = "content_hash" in ckpt  # revnm_tools.train's format
    keys = (
        ("models", "meta", "normaliser", "content_hash")
        if trained
        else ("models", "clamp", "normaliser", "training_meta", "training_hash")
    )
    for key in keys:
        if ckpt.get(key) is None:
            raise ValueError(f"{path}: checkpoint lacks key {key!r}")
    meta = ckpt["meta"] if trained else ckpt["training_meta"]
    models: dict[str, JointRevNM] = {}
    for joint in meta["joints"]:
        if joint not in ckpt["models"]:
            raise ValueError(f"{path}: checkpoint has no model for joint {joint!r}")
        entry = ckpt["models"][joint]
        if trained:
            clamp, state = entry["clamp"], entry["state_dict"]
        else:
            c = ckpt["clamp"]
            clamp, state = (c[joint] if isinstance(c, dict) else c), entry
        model = JointRevNM(len(meta["feature_names"][joint]), float(clamp))
        model.load_state_dict(state)
        models[joint] = model.eval()
    digest = ckpt["content_hash"] if trained else ckpt["training_hash"]
    machine = ckpt.get("machine")
    if machine is not None:
        machine_from_record(machine, str(path))  # a damaged record is refused here
    return ExportSource(
        models,
        Normaliser.from_dict(ckpt["normaliser"]),
        meta,
        str(digest),
        machine,
        dict(ckpt.get("report") or {}),
    )


def checkpoint_machine(
    source: ExportSource, machine: MachineDescription | None = None, where: str = "checkpoint"
) -> MachineDescription:
    """The machine to label ``source`` with: the recorded one; ``machine`` (the user's
    ``--machine``) must be that description (:class:`~revnm_tools.provenance.MachineMismatchError`
    otherwise) and is required when nothing is recorded (a checkpoint from before issue 12)."""
    if source.machine is None:
        if machine is None:
            raise ValueError(
                f"{where}: the checkpoint does not record its machine (trained before the "
                f"machine was recorded): pass --machine NAME|FILE"
            )
        return machine
    recorded = machine_from_record(source.machine, where)
    if machine is not None:
        check_same_machine(source.machine, machine, where)
    return recorded


# --------------------------------------------------------------------------- graph


def _layers(model: JointRevNM) -> list[tuple[np.ndarray, np.ndarray]]:
    """The fused (W, b) of the three layers, float64, W as (out, in) (Gemm transB=1):
    layer 1 concatenated, layers 2 and 3 block-diagonal; outputs T1, T2, T3, MLP of S."""
    mlps = (model.t1, model.t2, model.t3, model.s)
    lin = [[m[i] for i in (0, 2, 4)] for m in mlps]

    def w(layer: torch.nn.Linear) -> np.ndarray:
        return layer.weight.detach().double().numpy()

    def b(layer: torch.nn.Linear) -> np.ndarray:
        return layer.bias.detach().double().numpy()

    w1 = np.concatenate([w(ls[0]) for ls in lin])
    w2 = np.zeros((4 * HIDDEN, 4 * HIDDEN))
    w3 = np.zeros((4, 4 * HIDDEN))
    for k, ls in enumerate(lin):
        block = slice(k * HIDDEN, (k + 1) * HIDDEN)
        w2[block, block] = w(ls[1])
        w3[k, block] = w(ls[2])[0]
    return [
        (w1, np.concatenate([b(ls[0]) for ls in lin])),
        (w2, np.concatenate([b(ls[1]) for ls in lin])),
        (w3, np.concatenate([b(ls[2]) for ls in lin])),
    ]


def layout(joint: str, features: int) -> dict[str, dict[str, list[Any]]]:
    """Input and output names and shapes of one joint (the table in the module docstring)."""
    return {
        "inputs": {f"{joint}.h": ["N", features], f"{joint}.dx": ["N", 3], f"{joint}.xu": ["N", 3]},
        "outputs": {
            f"{joint}.inverse": ["N", 3],
            f"{joint}.T": ["N", 3],
            f"{joint}.S": ["N", 1],
            f"{joint}.forward": ["N", 3],
        },
    }


def _joint_nodes(
    joint: str, model: JointRevNM, normaliser: Normaliser
) -> tuple[list[onnx.NodeProto], list[onnx.TensorProto]]:
    """The nodes of one joint; the algebra of eq 14-15 and of the (de-)normalisation is
    folded into the constants so a tick runs few kernels (the module docstring)."""
    nodes: list[onnx.NodeProto] = []
    inits: list[onnx.TensorProto] = []
    j = joint

    def const(name: str, value: np.ndarray, dtype: type = np.float32) -> str:
        full = f"{j}/{name}"
        inits.append(numpy_helper.from_array(np.ascontiguousarray(value, dtype), full))
        return full

    def node(op: str, inputs: list[str], outputs: list[str] | str, **attrs: Any) -> str:
        outs = [outputs] if isinstance(outputs, str) else outputs
        nodes.append(helper.make_node(op, inputs, outs, name=outs[0], **attrs))
        return outs[0]

    h_lo, h_span = normaliser.scale(f"{j}.h")
    dx_lo, dx_span = normaliser.scale(f"{j}.dx")
    x_lo, x_span = normaliser.scale(f"{j}.x")
    u_lo, u_span = normaliser.scale(f"{j}.u")
    in_lo = np.concatenate([x_lo[1:3], u_lo])  # (x2, x3, u)
    in_span = np.concatenate([x_span[1:3], u_span])

    (w1, b1), (w2, b2), (w3, b3) = _layers(model)
    # layer 1 on h - lo: the 1/span of the normalisation folded into the weights
    w1 = w1 / h_span
    # layer 3: besides T (3) and the MLP of S (1), the affine images of T that eq 15 and
    # eq 14 need in physical units (exact algebra, evaluated in float64 here):
    #   z = -(in_span/dx_span) (dx_lo + dx_span T)   (inverse: in = in_lo + ginv (a dx + z))
    #   q = dx_lo + dx_span T                        (forward: dx = q + gain (in - in_lo))
    a = in_span / dx_span
    wt, bt = w3[:3], b3[:3]
    w_q, b_q = dx_span[:, None] * wt, dx_lo + dx_span * bt
    w_z, b_z = -a[:, None] * w_q, -a * b_q
    w3 = np.concatenate([wt, w3[3:4], w_z, w_q])
    b3 = np.concatenate([bt, b3[3:4], b_z, b_q])

    y = node("Sub", [f"{j}.h", const("h_lo", h_lo)], f"{j}/h_c")
    for k, (w, b) in enumerate([(w1, b1), (w2, b2), (w3, b3)], start=1):
        y = node("Gemm", [y, const(f"w{k}", w), const(f"b{k}", b)], f"{j}/gemm{k}", transB=1)
        if k < 3:
            y = node("Relu", [y], f"{j}/relu{k}")
    node(
        "Split",
        [y, const("split", np.array([3, 1, 3, 3]), np.int64)],
        [f"{j}.T", f"{j}/s_mlp", f"{j}/z", f"{j}/q"],
        axis=1,
    )
    s_atan = node("Atan", [f"{j}/s_mlp"], f"{j}/s_atan")
    node("Mul", [s_atan, const("clamp", np.array(model.clamp))], f"{j}.S")
    # inverse (eq 15): in = in_lo + ginv (a dx + z), ginv = (1, 1, exp(-S))
    mask = np.array([[0.0, 0.0, -model.clamp]])
    ginv = node("Exp", [node("Mul", [s_atan, const("mask", mask)], f"{j}/si")], f"{j}/ginv")
    adz = node("Gemm", [f"{j}.dx", const("a", np.diag(a)), f"{j}/z"], f"{j}/adz")
    node("Add", [node("Mul", [ginv, adz], f"{j}/inv_c"), const("in_lo", in_lo)], f"{j}.inverse")
    # forward (eq 14): dx = q + (ratio (in - in_lo)) / ginv, ratio = dx_span / in_span
    ratio = dx_span / in_span
    rxu = node(
        "Gemm",
        [f"{j}.xu", const("ratio", np.diag(ratio)), const("r_lo", -ratio * in_lo)],
        f"{j}/rxu",
    )
    node("Add", [f"{j}/q", node("Div", [rxu, ginv], f"{j}/g_xu")], f"{j}.forward")
    return nodes, inits


def build_model(
    machine: MachineDescription,
    source: ExportSource,
    *,
    created: str | None = None,
) -> onnx.ModelProto:
    """The ONNX model (graph + metadata, no parity entry) of ``source`` for ``machine``."""
    joints = source.joints
    if source.machine is not None:
        check_same_machine(source.machine, machine)
    if tuple(machine.joint_names) != joints:
        raise ValueError(f"machine joints {machine.joint_names} != training joints {joints}")
    nodes: list[onnx.NodeProto] = []
    inits: list[onnx.TensorProto] = []
    inputs, outputs = [], []
    lay = {}
    for joint in joints:
        model = source.models[joint]
        features = len(source.feature_names(joint))
        if model.features != features:
            raise ValueError(f"{joint}: model has {model.features} features, data {features}")
        n, i = _joint_nodes(joint, model, source.normaliser)
        nodes += n
        inits += i
        lay[joint] = layout(joint, features)
        for name, shape in lay[joint]["inputs"].items():
            inputs.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, shape))
        for name, shape in lay[joint]["outputs"].items():
            outputs.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, shape))
    graph = helper.make_graph(nodes, f"revnm-{machine.name}", inputs, outputs, inits)
    proto = helper.make_model(
        graph,
        opset_imports=[helper.make_opsetid("", OPSET)],
        producer_name="revnm_tools.export",
        ir_version=IR_VERSION,
    )
    meta = source.training_meta
    values = {
        "format_version": MODEL_FORMAT_VERSION,
        "machine": machine.name,
        "machine_digest": machine.digest,
        "joints": list(joints),
        "inputs": {j: list(source.feature_names(j)) for j in joints},
        "layout": lay,
        "normalisation": source.normaliser.to_dict(),
        "clamp": {j: float(source.models[j].clamp) for j in joints},
        "training_hash": source.training_hash,
        "training": {k: meta.get(k) for k in ("form", "period", "state_set", "preprocessing")},
        "created": created or _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "versions": {"torch": torch.__version__, "onnx": onnx.__version__, "revnm": _revnm()},
        "training_set_hash": source.training_hash,
    }
    report = dict(source.report)
    hours = report.get("data_hours", meta.get("data_hours"))
    if hours is not None:
        values["data_hours"] = float(hours)
    for key in ("eta", "eta_ceiling", "eta_min_change"):
        if report.get(key) is not None:
            values[key] = {j: float(report[key][j]) for j in joints}
    set_metadata(proto, values)
    onnx.checker.check_model(proto, full_check=True)
    return proto


def _revnm() -> str:
    try:
        return version("revnm")
    except Exception:
        return "unknown"


def set_metadata(proto: onnx.ModelProto, values: Mapping[str, Any]) -> None:
    """Set ``revnm.<key>`` metadata_props to the JSON of each value (replacing old ones)."""
    existing = {p.key: p for p in proto.metadata_props}
    for key, value in values.items():
        full = META_PREFIX + key
        text = json.dumps(value, sort_keys=True)
        if full in existing:
            existing[full].value = text
        else:
            proto.metadata_props.append(onnx.StringStringEntryProto(key=full, value=text))


# --------------------------------------------------------------------------- parity


def _parity_inputs(
    source: ExportSource, samples: int, seed: int
) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per joint the normalised (h, dx, xu) of the parity check, float32 uniform in
    [-0.1, 1.1] (one generator, joint by joint: :func:`parity` and :func:`float32_floor` see
    the same inputs)."""
    rng = np.random.default_rng(seed)
    out = {}
    for joint in source.joints:
        features = source.models[joint].features
        hn = rng.uniform(-0.1, 1.1, (samples, features)).astype(np.float32)
        dxn = rng.uniform(-0.1, 1.1, (samples, 3)).astype(np.float32)
        xun = rng.uniform(-0.1, 1.1, (samples, 3)).astype(np.float32)
        out[joint] = (hn, dxn, xun)
    return out


def _torch_outputs(
    model: JointRevNM, hn: np.ndarray, dxn: np.ndarray, xun: np.ndarray
) -> dict[str, np.ndarray]:
    """T, S, inverse and forward of ``model`` on normalised inputs, in the model's dtype."""
    dtype = next(model.parameters()).dtype
    with torch.no_grad():
        h, d, xu = (torch.from_numpy(a).to(dtype) for a in (hn, dxn, xun))
        t1, t2, t3, s = model.terms(h)
        inv = model.inverse(h, d[:, 0], d[:, 1], d[:, 2])
        fwd = model(h, xu[:, 0], xu[:, 1], xu[:, 2])
    return {
        "T": torch.stack([t1, t2, t3], 1).numpy(),
        "S": s[:, None].numpy(),
        "inverse": torch.stack(inv, 1).numpy(),
        "forward": torch.stack(fwd, 1).numpy(),
    }


def float32_floor(source: ExportSource, samples: int = 10_000, seed: int = 0) -> dict[str, float]:
    """Per joint the error of torch's own float32 evaluation against float64 (a copy of the
    model in double precision), on :func:`parity`'s inputs and in its measure: how well any
    float32 implementation of this model can be expected to compute it. It grows with the
    magnitudes inside the MLPs: the shipped recipe (``scripts/train_default_model.sh``),
    which ran 133 epochs in its 480 s budget on an idle 2-core workstation on 2026-12-18
    against the shipped model's 35-39, gave an arm whose float32 floor is 1.5e-5 and whose
    parity is 1.4e-5, beyond the tolerance; the export had refused it."""
    floors = {}
    for joint, (hn, dxn, xun) in _parity_inputs(source, samples, seed).items():
        model = source.models[joint].eval()
        single = _torch_outputs(model, hn, dxn, xun)
        double = _torch_outputs(copy.deepcopy(model).double(), hn, dxn, xun)
        floors[joint] = max(_scaled_error(single[k], double[k]) for k in single)
    return floors


def parity(
    proto: onnx.ModelProto, source: ExportSource, samples: int = 10_000, seed: int = 0
) -> dict[str, float]:
    """Max error onnxruntime vs torch per joint, in normalised units and relative to
    max(1, |torch's value|) (:data:`PARITY_TOLERANCE`), over ``samples`` random inputs
    (normalised h, dx, x2, x3, u uniform in [-0.1, 1.1], mapped to physical units for the
    graph), across the outputs T, S, inverse (x2, x3, u) and forward dx."""
    sess = ort.InferenceSession(proto.SerializeToString(), providers=["CPUExecutionProvider"])
    norm = source.normaliser
    feeds: dict[str, np.ndarray] = {}
    wanted: dict[str, dict[str, np.ndarray]] = {}
    scales: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}
    for joint, (hn, dxn, xun) in _parity_inputs(source, samples, seed).items():
        model = source.models[joint].eval()
        dx_lo, dx_span = norm.scale(f"{joint}.dx")
        x_lo, x_span = norm.scale(f"{joint}.x")
        u_lo, u_span = norm.scale(f"{joint}.u")
        in_lo, in_span = np.r_[x_lo[1:3], u_lo], np.r_[x_span[1:3], u_span]
        scales[joint] = (dx_lo, dx_span, in_lo, in_span)
        h_lo, h_span = norm.scale(f"{joint}.h")
        feeds[f"{joint}.h"] = (hn * h_span + h_lo).astype(np.float32)
        feeds[f"{joint}.dx"] = (dxn * dx_span + dx_lo).astype(np.float32)
        feeds[f"{joint}.xu"] = (xun * in_span + in_lo).astype(np.float32)
        wanted[joint] = _torch_outputs(model, hn, dxn, xun)
    names = [f"{j}.{k}" for j in source.joints for k in wanted[j]]
    got = dict(zip(names, sess.run(names, feeds), strict=True))
    errors = {}
    for joint in source.joints:
        dx_lo, dx_span, in_lo, in_span = scales[joint]
        back = {
            "T": got[f"{joint}.T"].astype(np.float64),
            "S": got[f"{joint}.S"].astype(np.float64),
            "inverse": (got[f"{joint}.inverse"] - in_lo) / in_span,
            "forward": (got[f"{joint}.forward"] - dx_lo) / dx_span,
        }
        errors[joint] = max(_scaled_error(back[k], wanted[joint][k]) for k in back)
    return errors


def _scaled_error(got: np.ndarray, want: np.ndarray) -> float:
    """max |got - want| / max(1, |want|) (see :data:`PARITY_TOLERANCE`)."""
    want = want.astype(np.float64)
    return float(np.max(np.abs(got - want) / np.maximum(1.0, np.abs(want))))


# --------------------------------------------------------------------------- deploy


def deploy_bytes(data: bytes, target: str | Path) -> Path:
    """Write ``data`` to ``target`` atomically: a temporary file in the same directory,
    fsync, ``os.replace``, fsync of the directory. A reader sees the old file or the new
    one, never part of one; on failure the temporary file is removed and the old file stays."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            # mkstemp makes the file 0600: a model is read by the daemon's own user
            # (systemd DynamicUser), so it gets the usual 0644
            os.fchmod(f.fileno(), 0o644)
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    dir_fd = os.open(target.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)
    return target


def model_path(out_dir: str | Path, machine: MachineDescription) -> Path:
    """Where the model of ``machine`` lives in a model directory: ``<dir>/<machine>.onnx``."""
    return Path(out_dir) / f"{machine.name}.onnx"


def export(
    machine: MachineDescription,
    source: ExportSource,
    out_dir: str | Path,
    *,
    samples: int = 10_000,
    tolerance: float = PARITY_TOLERANCE,
) -> tuple[Path, dict[str, float]]:
    """Build, check (onnx.checker, parity on ``samples`` inputs), and deploy atomically.

    Returns (path, parity errors per joint). Raises ValueError, deploying nothing, when a
    joint's parity error exceeds ``tolerance`` or, where it is larger, twice the model's own
    float32 rounding (:func:`float32_floor`). The metadata records both (``parity``,
    ``parity_floor``).
    """
    proto = build_model(machine, source)
    errors = parity(proto, source, samples)
    floors = float32_floor(source, samples)
    # two float32 evaluations, each within the floor of the exact value, differ by up to 2x it
    allowed = {j: max(tolerance, 2.0 * floors[j]) for j in errors}
    over = {j: e for j, e in errors.items() if not e <= allowed[j]}
    if over:
        raise ValueError(
            "parity torch vs onnxruntime "
            + ", ".join(f"{j} {e:.3g} exceeds {allowed[j]:.3g}" for j, e in over.items())
            + f" (the tolerance {tolerance:g}, or twice torch's own float32 error where larger: "
            + ", ".join(f"{j} {f:.3g}" for j, f in floors.items())
            + ")"
        )
    set_metadata(proto, {"parity": errors, "parity_floor": floors})
    onnx.checker.check_model(proto)
    return deploy_bytes(proto.SerializeToString(), model_path(out_dir, machine)), errors


# --------------------------------------------------------------------------- command line


def main(argv: list[str] | None = None) -> int:
    """``tools/export_onnx.py --checkpoint ckpt.pt --out models/ [--machine NAME|PATH]``:
    export, check, deploy atomically to ``<out>/<machine>.onnx``; prints a JSON summary.
    The machine is the one the checkpoint records; ``--machine`` is only a check (required
    for a checkpoint that records none). Exit 2 for a bad checkpoint or another machine."""
    parser = argparse.ArgumentParser(prog="export_onnx.py", description=main.__doc__)
    parser.add_argument("--checkpoint", required=True, type=Path)
    parser.add_argument("--out", required=True, type=Path, help="model directory")
    parser.add_argument(
        "--machine",
        default=None,
        help="shipped name or YAML path: must be the checkpoint's machine (default: the "
        "machine the checkpoint records)",
    )
    parser.add_argument("--samples", type=int, default=10_000, help="parity inputs per joint")
    args = parser.parse_args(argv)
    try:
        given = None if args.machine is None else load_machine(args.machine)
        source = load_checkpoint(args.checkpoint)
        machine = checkpoint_machine(source, given, str(args.checkpoint))
    except (ValueError, OSError) as exc:  # ConfigError is a ValueError
        print(f"export_onnx.py: error: {exc}", file=sys.stderr)
        return 2
    try:
        path, errors = export(machine, source, args.out, samples=args.samples)
    except ValueError as exc:  # parity: nothing was deployed
        print(f"export_onnx.py: error: {args.checkpoint}: {exc}; nothing deployed", file=sys.stderr)
        return 2
    print(
        json.dumps(
            {
                "model": str(path),
                "machine": machine.name,
                "machine_digest": machine.digest,
                "parity_max_abs": errors,
                "samples": args.samples,
                **{k: source.report[k] for k in ("eta", "eta_ceiling") if k in source.report},
            },
            indent=2,
        )
    )
    return 0
