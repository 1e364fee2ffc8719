"""The deployed RevNM model file's contract, shared by the exporter (workstation, torch) and
the daemon's loader (onnxruntime only): one ONNX file per machine whose ``metadata_props``
carry these keys, each prefixed with ``revnm.`` and JSON-encoded. See
``revnm_tools.export`` for the graph layout and ``revnm_daemon.model`` for the checks.
"""

from __future__ import annotations

from typing import Final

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
