"""The flow's plan, without running it: what each tuning step starts from."""

from __future__ import annotations

from pathlib import Path

import pytest

from revnm_tools.commissioning_flow import Budgets, Flow


def _flow(tmp_path: Path, controllers: tuple[str, ...]) -> Flow:
    return Flow(
        tmp_path, tmp_path / "machine.yaml", cab="127.0.0.1:1", listen="127.0.0.1:0",
        budgets=Budgets(), controllers=controllers,
    )  # fmt: skip


def test_a_damped_variant_needs_its_kind_tuned_before_it(tmp_path: Path) -> None:
    # it starts from the gains its kind was tuned to on this machine (--start tuned)
    with pytest.raises(ValueError, match="list hybrid before it"):
        _flow(tmp_path, ("pd", "hybrid_damped", "hybrid"))
    assert _flow(tmp_path, ("hybrid", "hybrid_damped")).controllers == ("hybrid", "hybrid_damped")
    with pytest.raises(ValueError, match="list hybrid_damped before it"):  # contour: from damped
        _flow(tmp_path, ("hybrid", "hybrid_contour", "hybrid_damped"))
    chain = ("hybrid", "hybrid_damped", "hybrid_contour")
    assert _flow(tmp_path, chain).controllers == chain
