"""An ONNX model cut down to some of its outputs, without the ``onnx`` package (issue 13).

onnxruntime runs every node of a graph on every run, whichever outputs are bound: the RevNM
graph's inverse and forward branches cost the hybrid's tick a third of its model run though
it asks only for T and S. :func:`cut_model` keeps the nodes those outputs need (and the
inputs and initializers those nodes read), leaving every byte it keeps as it was.

Why by hand: the daemon's runtime imports onnxruntime and no other model library (its
import test); onnxruntime reads the protobuf itself and offers no graph editing. The ONNX
file is a protobuf ``ModelProto``; this module reads its wire format (tags, varints,
length-delimited fields: https://protobuf.dev/programming-guides/encoding/) only as far as
the few fields it needs (onnx.proto3 field numbers):

* ModelProto: ``graph`` = 7
* GraphProto: ``node`` = 1, ``initializer`` = 5, ``input`` = 11, ``output`` = 12,
  ``value_info`` = 13
* NodeProto: ``input`` = 1, ``output`` = 2, ``op_type`` = 4
* ValueInfoProto, TensorProto: ``name`` = 1 and 8

A graph with control flow (If, Loop, Scan: subgraphs read outer values implicitly) or a
field this reader does not expect is not cut (:class:`CutError`). The caller checks the cut
graph's outputs against the full graph's (:func:`revnm_daemon.model.load_model`).
Not real-time.
"""

from __future__ import annotations

from collections.abc import Iterable

__all__ = ["CutError", "cut_model"]

_MODEL_GRAPH = 7
_GRAPH_NODE, _GRAPH_INITIALIZER, _GRAPH_INPUT, _GRAPH_OUTPUT, _GRAPH_VALUE_INFO = 1, 5, 11, 12, 13
_NODE_INPUT, _NODE_OUTPUT, _NODE_OP_TYPE = 1, 2, 4
_VALUE_INFO_NAME, _TENSOR_NAME = 1, 8
_CONTROL_FLOW = {b"If", b"Loop", b"Scan"}


class CutError(ValueError):
    """A model this module does not cut (the reason in the message)."""


def _varint(data: bytes, at: int) -> tuple[int, int]:
    value, shift = 0, 0
    while True:
        if at >= len(data) or shift > 63:
            raise CutError("truncated or overlong varint")
        byte = data[at]
        at += 1
        value |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return value, at
        shift += 7


def _fields(data: bytes) -> list[tuple[int, bytes, bytes]]:
    """The fields of a message: (field number, the field's bytes with its tag, the payload of
    a length-delimited field, else b"")."""
    out, at = [], 0
    while at < len(data):
        start = at
        tag, at = _varint(data, at)
        number, wire = tag >> 3, tag & 7
        payload = b""
        if wire == 0:
            _, at = _varint(data, at)
        elif wire == 1:
            at += 8
        elif wire == 5:
            at += 4
        elif wire == 2:
            size, at = _varint(data, at)
            payload = data[at : at + size]
            at += size
        else:  # groups (3, 4) are not in ONNX
            raise CutError(f"wire type {wire} in field {number}")
        if at > len(data):
            raise CutError("truncated field")
        out.append((number, data[start:at], payload))
    return out


def _strings(data: bytes, number: int) -> list[bytes]:
    return [payload for n, _, payload in _fields(data) if n == number]


def _name(data: bytes, number: int) -> bytes:
    names = _strings(data, number)
    if len(names) != 1:
        raise CutError("a value or initializer without one name")
    return names[0]


def _encoded_varint(value: int) -> bytes:
    out = bytearray()
    while True:
        low, value = value & 0x7F, value >> 7
        out.append(low | (0x80 if value else 0))
        if not value:
            return bytes(out)


def _length_delimited(number: int, payload: bytes) -> bytes:
    return _encoded_varint((number << 3) | 2) + _encoded_varint(len(payload)) + payload


def cut_model(model: bytes, outputs: Iterable[str]) -> bytes:
    """``model`` (a serialised ONNX ModelProto) with only the nodes ``outputs`` need; the
    graph's outputs become ``outputs``, its inputs and initializers those the kept nodes read.
    Raises :class:`CutError` for a model it does not cut (module docstring)."""
    wanted = {name.encode() for name in outputs}
    top = _fields(model)
    graphs = [payload for n, _, payload in top if n == _MODEL_GRAPH]
    if len(graphs) != 1:
        raise CutError("no graph")
    graph = _fields(graphs[0])
    declared = {_name(p, _VALUE_INFO_NAME) for n, _, p in graph if n == _GRAPH_OUTPUT}
    if not wanted <= declared:
        raise CutError(f"outputs {sorted(wanted - declared)} not in the graph")
    nodes = [payload for n, _, payload in graph if n == _GRAPH_NODE]
    needed, kept = set(wanted), set()
    for i in range(len(nodes) - 1, -1, -1):  # nodes are in topological order: walk back
        fields = _fields(nodes[i])
        if any(p in _CONTROL_FLOW for n, _, p in fields if n == _NODE_OP_TYPE):
            raise CutError("control flow in the graph")
        if needed & {p for n, _, p in fields if n == _NODE_OUTPUT}:
            kept.add(i)
            needed |= {p for n, _, p in fields if n == _NODE_INPUT and p}
    parts, node_index = [], 0
    for number, raw, payload in graph:
        if number == _GRAPH_NODE:
            keep = node_index in kept
            node_index += 1
        elif number == _GRAPH_OUTPUT:
            keep = _name(payload, _VALUE_INFO_NAME) in wanted
        elif number in (_GRAPH_INPUT, _GRAPH_VALUE_INFO):
            keep = _name(payload, _VALUE_INFO_NAME) in needed
        elif number == _GRAPH_INITIALIZER:
            keep = _name(payload, _TENSOR_NAME) in needed
        else:
            keep = True
        if keep:
            parts.append(raw)
    cut_graph = _length_delimited(_MODEL_GRAPH, b"".join(parts))
    return b"".join(cut_graph if n == _MODEL_GRAPH else raw for n, raw, _ in top)
