"""revnm_daemon.graph_cut: an ONNX model cut down to some outputs by its wire format (the
daemon runs the hybrid's T and S from such a cut: issue 13). Checked against the onnx
package's own extractor and checker."""

from __future__ import annotations

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import helper, utils

from revnm_daemon.config import SHIPPED_MODELS
from revnm_daemon.graph_cut import CutError, cut_model
from revnm_daemon.model import session_options

SHIPPED = SHIPPED_MODELS / "excavator-39t.onnx"
TERMS = ["boom.T", "boom.S", "arm.T", "arm.S"]


def _nodes(proto: onnx.ModelProto) -> list[tuple[str, tuple[str, ...], tuple[str, ...]]]:
    return [(n.op_type, tuple(n.input), tuple(n.output)) for n in proto.graph.node]


def test_the_cut_keeps_exactly_the_nodes_the_outputs_need_and_everything_else_as_it_was() -> None:
    data = SHIPPED.read_bytes()
    full = onnx.load_model_from_string(data)
    cut = onnx.load_model_from_string(cut_model(data, TERMS))
    onnx.checker.check_model(cut)
    extracted = utils.Extractor(full).extract_model(["boom.h", "arm.h"], TERMS)
    assert _nodes(cut) == _nodes(extracted)  # the same nodes, in the graph's order
    assert 0 < len(cut.graph.node) < len(full.graph.node)
    assert [o.name for o in cut.graph.output] == TERMS
    assert [i.name for i in cut.graph.input] == ["boom.h", "arm.h"]
    assert {i.name for i in cut.graph.initializer} == {i.name for i in extracted.graph.initializer}
    assert cut.metadata_props == full.metadata_props and cut.opset_import == full.opset_import
    # cut to every output: the model as it was
    everything = [o.name for o in full.graph.output]
    assert onnx.load_model_from_string(cut_model(data, everything)) == full


def test_the_cut_graph_computes_the_full_graphs_outputs() -> None:
    data = SHIPPED.read_bytes()
    sessions = [
        ort.InferenceSession(d, session_options(), providers=["CPUExecutionProvider"])
        for d in (data, cut_model(data, TERMS))
    ]
    rng = np.random.default_rng(4)
    feeds = {i.name: rng.normal(0, 1, (3, i.shape[-1])).astype(np.float32)
             for i in sessions[0].get_inputs()}  # fmt: skip
    full = sessions[0].run(TERMS, feeds)
    cut = sessions[1].run(TERMS, {k: v for k, v in feeds.items() if k.endswith(".h")})
    for a, b in zip(full, cut, strict=True):
        np.testing.assert_array_equal(a, b)


def _tiny(op: str) -> bytes:
    x = helper.make_tensor_value_info("x", onnx.TensorProto.FLOAT, [1])
    y = helper.make_tensor_value_info("y", onnx.TensorProto.FLOAT, [1])
    if op == "If":
        branch = helper.make_graph([helper.make_node("Identity", ["x"], ["z"])], "b", [], [y])
        node = helper.make_node("If", ["c"], ["y"], then_branch=branch, else_branch=branch)
        c = helper.make_tensor_value_info("c", onnx.TensorProto.BOOL, [])
        graph = helper.make_graph([node], "g", [x, c], [y])
    else:
        graph = helper.make_graph([helper.make_node(op, ["x"], ["y"])], "g", [x], [y])
    return helper.make_model(graph).SerializeToString()


def test_what_is_not_cut_is_refused_with_a_reason() -> None:
    relu = onnx.load_model_from_string(cut_model(_tiny("Relu"), ["y"]))
    assert [n.op_type for n in relu.graph.node] == ["Relu"]
    with pytest.raises(CutError, match="control flow"):
        cut_model(_tiny("If"), ["y"])
    with pytest.raises(CutError, match="not in the graph"):
        cut_model(_tiny("Relu"), ["w"])
    with pytest.raises(CutError):
        cut_model(b"\x08\x96", ["y"])  # a truncated varint
    with pytest.raises(CutError, match="no graph"):
        cut_model(b"", ["y"])
