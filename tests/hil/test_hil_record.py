"""The record file: a plain .npy that numpy reads at any moment, and its JSON sidecar."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from revnm_hil.cab import DROP_REASONS
from revnm_hil.record import Recorder, _header, record_dtype, record_fields

DTYPE = record_dtype(("boom", "arm"), DROP_REASONS)


def row(k: int) -> tuple:
    values = [0] * len(DTYPE.names)
    values[0], values[1] = k, k * 0.05
    return tuple(values)


def test_the_header_keeps_its_size_for_any_row_count() -> None:
    size = len(_header(DTYPE, 0))
    assert size % 64 == 0
    assert len(_header(DTYPE, 10**19 - 1, size)) == size


def test_rows_are_readable_while_writing_and_after_close(tmp_path: Path) -> None:
    path = tmp_path / "run.npy"
    recorder = Recorder(path, DTYPE, chunk=10, metadata={"seed": 3})
    for k in range(25):
        recorder.append(row(k))
    deadline = time.monotonic() + 5.0
    seen: set[int] = set()
    while 20 not in seen and time.monotonic() < deadline:  # the writer thread catches up
        seen.add(len(np.load(path)))
    assert seen <= {0, 10, 20} and 20 in seen  # whole chunks only; the third is in memory
    recorder.close({"exit_reason": "test"})
    rows = np.load(path, mmap_mode="r")
    assert list(rows["k"]) == list(range(25))
    assert rows.dtype == DTYPE
    sidecar = json.loads(path.with_suffix(".json").read_text())
    assert sidecar == {"seed": 3, "rows": 25, "exit_reason": "test"}


def test_every_column_is_a_flat_scalar_with_a_unit_and_a_meaning() -> None:
    fields = record_fields(("boom", "arm"), DROP_REASONS)
    assert all(DTYPE[name].shape == () for name in DTYPE.names)
    assert len({name for name, *_ in fields}) == len(fields)
    assert all(meaning for *_, meaning in fields)
    assert {"q_boom", "u_arm", "true_q_boom", "fault_mask", "dropped_bad_tag"} <= set(DTYPE.names)
