"""Suite-wide settings that change how fast the tests run, never what they check."""

from __future__ import annotations

import os
import sys

import pytest

# The same for the tools the tests start as processes (train.py's in-process evaluation, the
# export), unless the caller chose a count: read by torch (and numpy's BLAS) when they load.
os.environ.setdefault("OMP_NUM_THREADS", "1")


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item: pytest.Item) -> None:
    """One torch thread for the in-process trainings of the tests. On two cores that the
    suite's own subprocesses and other work share, torch's second OpenMP thread spins while
    descheduled: the 400 Adam steps of test_revnm_model's affine fit took 217 s with two
    threads and 15 s with one on the same busy machine, with bit-identical losses (the
    product's trainers already run single-threaded workers: revnm_tools.fitting). Only
    when a test module has imported torch: the core's tests never load it."""
    torch = sys.modules.get("torch")
    if torch is not None and torch.get_num_threads() != 1:
        torch.set_num_threads(1)
