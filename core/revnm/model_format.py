"""The deployed RevNM model file's contract, shared by the exporter (workstation, torch) and
the daemon's loader (onnxruntime only): one ONNX file per machine whose ``metadata_props``
carry these keys, each prefixed with ``revnm.`` and JSON-encoded. See
``revnm_tools.export`` for the graph layout and ``revnm_daemon.model`` for the checks.
"""

from __future__ import annotations

from typing import Final

import numpy as np

MODEL_FORMAT_VERSION: Final = 1
"""Bumped whenever the graph layout or a metadata key changes meaning."""
META_PREFIX: Final = "revnm."
REQUIRED_METADATA: Final = (
    "format_version",
    "machine",
    "machine_digest",
    "joints",
    "inputs",
    "layout",
    "normalisation",
    "clamp",
    "training_hash",
    "training",
    "created",
    "versions",
)


def min_max_scale(lo: object, hi: object) -> tuple[np.ndarray, np.ndarray]:
    """(lo, span) of a ``revnm.normalisation`` entry, 1-D float64: physical = lo + span * n.

    span = hi - lo, 1 for a constant column (it maps to 0); negative for a reversed range
    (a command whose valve lowers its joint's angle, see ``revnm_tools.dataset``). The one
    rule of the training set's normaliser, the exporter and the hybrid controller.
    """
    lo = np.asarray(lo, np.float64).reshape(-1)
    span = np.asarray(hi, np.float64).reshape(-1) - lo
    return lo, np.where(span != 0, span, 1.0)
