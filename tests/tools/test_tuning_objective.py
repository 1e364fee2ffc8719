"""The tuner's objective with a weight on the path error's 1-3 Hz band (``--band-weight``):
its arithmetic, and that a tuning says which objective it used."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from revnm_tools import tuning


def test_the_band_counts_only_under_a_weight() -> None:
    assert tuning.score_of(0.01, 0.02, 0.004) == pytest.approx(0.03)
    assert tuning.score_of(0.01, 0.02, math.nan) == pytest.approx(0.03)  # unweighted: ignored
    assert tuning.score_of(0.01, 0.02, 0.004, 2.0) == pytest.approx(0.038)
    assert tuning.score_of(0.01, 0.02, math.nan, 1.0) == math.inf  # unmeasured under a weight


def test_the_band_rms_is_the_root_of_the_reports_power_in_metres() -> None:
    metrics = {"path_power_cm2": {"0.2-1 Hz": 9.0, "1-3 Hz": 0.25}}
    assert tuning.band_rms(metrics) == pytest.approx(0.005)  # sqrt(0.25 cm^2) = 0.5 cm


def test_a_tuning_with_a_band_weight_says_so(tmp_path: Path, monkeypatch) -> None:
    """tune() hands the weight to the objective and names it in the file and the log (the
    closed loop replaced by a bowl whose band term the weight adds: the wiring, not a
    machine)."""
    params = tuning.BOXES["hybrid_damped"]
    target = tuning.unit_point(params, tuning.BASES["hybrid_damped"]) + 0.1
    given = {}

    def objective(kind, params, *args, band_weight: float = 0.0, **kwargs):
        given["band_weight"] = band_weight

        def run(points):
            entries = []
            for i, x in enumerate(points):
                path, band = float(np.sum((x - target) ** 2)), 0.001 * (1 + i)
                entries.append({
                    "score": tuning.score_of(path, 0.0, band, band_weight), "path": path,
                    "trajectory": 0.0, "band": band, "n": i,
                    "controller": tuning.controller_section("hybrid", params, x),
                })  # fmt: skip
            return entries

        return run

    monkeypatch.setattr(tuning, "make_objective", objective)
    tuning.tune("hybrid_damped", budget=6, out_dir=tmp_path, work=tmp_path / "w", band_weight=2)
    assert given["band_weight"] == 2
    text = (tmp_path / "hybrid_damped.yaml").read_text()
    assert "--seed 0 --band-weight 2)." in text
    assert (
        "# Objective: RMSE_path + RMSE_trajectory (eq 33, m) + 2 x the path error's 1-3 Hz RMS"
        in text
    )
    tuned = yaml.safe_load(text)["tuning"]
    assert tuned["band_weight"] == 2 and tuned["band_m"] > 0.0
    record = json.loads((tmp_path / "hybrid_damped.json").read_text())
    assert record["band_weight"] == 2 and "2 x the path error's 1-3 Hz RMS" in record["objective"]
    assert all("band" in e for e in record["evaluations"])
    # without the weight nothing about the band appears (the files read as before)
    tuning.tune("hybrid_damped", budget=6, out_dir=tmp_path, work=tmp_path / "w0")
    text = (tmp_path / "hybrid_damped.yaml").read_text()
    assert given["band_weight"] == 0.0 and "band" not in text


@pytest.mark.parametrize("weight", ["-1", "nan", "inf"])
def test_a_band_weight_that_is_not_a_number_at_least_zero_is_refused(weight: str, capsys) -> None:
    with pytest.raises(SystemExit) as exit_:
        tuning.main(["hybrid", f"--band-weight={weight}"])
    assert (
        exit_.value.code == 2 and "--band-weight must be a number >= 0" in capsys.readouterr().err
    )
